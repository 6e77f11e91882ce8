"""Onboard: PX4 over MAVLink, the VL53L5CX and the servo, behind the same ports as the simulator."""
