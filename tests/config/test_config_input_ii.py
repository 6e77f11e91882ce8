"""Configuration that passed validation before issue 21: quoted numbers (items 5), names that
reach generated shell files (item 10), fields with no effect and vehicles no QAV250-class
airframe can be (item 11)."""

from __future__ import annotations

import math
import os
import shlex
import subprocess

import pytest

from qr01.config import ConfigError, load_config, override


def _toml(tmp_path, text: str):
    p = tmp_path / "my.toml"
    p.write_text(text)
    return p


# ------------------------------------------------------------------ 5. quoted numbers


@pytest.mark.parametrize(
    "text, field",
    [
        ('[body]\ncad_origin_body_m = ["nan", 0, 0]\n', "body.cad_origin_body_m"),
        ('[gear]\nleg_m = "inf"\n', "gear.leg_m"),
        ('[gear]\nleg_m = "-inf"\n', "gear.leg_m"),
        ('[mission]\nrate_hz = "nan"\n', "mission.rate_hz"),
        ('[gear]\nleg_m = "0.1"\n', "gear.leg_m"),
        ('[tof]\nzones_per_side = "5.0"\n', "tof.zones_per_side"),
        ('[flight]\nrate_p_per_s = ["nan", 1, 1]\n', "flight.rate_p_per_s"),
        ('[campaign]\ntrial_timeout_s = "inf"\n', "campaign.trial_timeout_s"),
    ],
)
def test_quoted_numbers_are_refused_naming_the_field(tmp_path, text, field):
    """ "nan" passed the NaN check as a string and became NaN on coercion: 8 tracebacks
    (MuJoCo's mjMINVAL, "cannot convert float NaN to integer")."""
    with pytest.raises(ConfigError) as err:
        load_config(_toml(tmp_path, text))
    line = next(x for x in str(err.value).splitlines() if field in x)
    assert "number" in line


def test_text_fields_still_take_text(cfg):
    assert override(cfg, sim={"gear": "kinematic"}).sim.gear == "kinematic"
    assert override(cfg, camera={"model": "picam 3"}).camera.model == "picam 3"


def test_no_field_of_the_default_is_nan_or_inf(cfg):
    def walk(v):
        if isinstance(v, dict):
            for x in v.values():
                yield from walk(x)
        elif isinstance(v, list | tuple):
            for x in v:
                yield from walk(x)
        elif isinstance(v, float):
            yield v

    assert all(math.isfinite(x) for x in walk(cfg.model_dump()))


# -------------------------------------------------------------- 10. names in shell files


@pytest.mark.parametrize(
    "name",
    [
        "x\nexport PX4_PARAM_COM_ARM_WO_GPS=1",
        "qav$(touch pwned)",
        "a`id`",
        "semi;colon",
        "space name",
        "",
        "-leading-dash",
        "é",
        "x" * 65,
    ],
)
def test_unsafe_vehicle_names_are_refused(tmp_path, name):
    with pytest.raises(ConfigError, match=r"name: must be 1-64 ASCII letters"):
        load_config(_toml(tmp_path, f"name = {json_str(name)}\n"))


def json_str(s: str) -> str:
    import json

    return json.dumps(s)


def test_the_generated_env_file_sources_as_data_only(cfg, tmp_path):
    """Sourcing the airframe's .env in a shell sets PX4_PARAM_* and runs nothing else."""
    from qr01.sim.px4_airframe import write_airframe

    c = cfg.model_copy(update={"name": "qr01_test-1.2+x"})
    script, env = write_airframe(c, tmp_path / "af")
    marker = tmp_path / "ran"
    out = subprocess.run(
        ["sh", "-c", f". {shlex.quote(str(env))}; env"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        env={"PATH": os.environ["PATH"], "MARK": str(marker)},
        check=True,
    )
    assert "PX4_PARAM_MPC_THR_HOVER=" in out.stdout
    assert not marker.exists() and out.stderr == ""
    assert "qr01_test-1.2+x" in script.read_text()


# ------------------------------------------------------- 11. fields that act, plausibility


@pytest.mark.parametrize(
    "section, values, words",
    [
        ("servo", {"max_torque_nm": 1e-9}, "servo.max_torque_nm"),
        ("tof", {"fov_deg": 179.9}, "tof.fov_deg"),
        ("body", {"collision_box_m": [1e30, 0.1, 0.05]}, "body.collision_box_m"),
    ],
)
def test_vehicles_no_qav250_class_airframe_can_be_are_refused(cfg, section, values, words):
    with pytest.raises(ConfigError) as err:
        override(cfg, **{section: values})
    assert words in str(err.value)


def test_the_servo_limit_states_its_reason(cfg):
    with pytest.raises(ConfigError) as err:
        override(cfg, servo={"max_torque_nm": 1e-9})
    text = str(err.value)
    need = 2 * cfg.gear.leg_mass_kg * 9.81 * cfg.gear.leg_m
    assert f"{need:.3g} N m" in text and "legs' weight" in text
    assert override(cfg, servo={"max_torque_nm": need * 1.01}).servo.max_torque_nm > need


@pytest.mark.parametrize("slope_deg", [30.0])
def test_pad_friction_decides_whether_the_vehicle_slides(cfg, slope_deg):
    """Coulomb: on a plane of slope a, a body slides when mu < tan(a). With friction 0.3
    below tan(30 deg) = 0.577 the pads slide; with 1.2 above it they hold. Before, the pads'
    friction was bit-for-bit without effect below the planes' 1.0 (MuJoCo took the larger)."""
    from qr01.sim.stand import run_stand

    assert 0.3 < math.tan(math.radians(slope_deg)) < 1.2
    slippery = run_stand(override(cfg, gear={"pad_friction": 0.3}), slope_deg, 0.0, None, 1.5)
    grippy = run_stand(override(cfg, gear={"pad_friction": 1.2}), slope_deg, 0.0, None, 1.5)
    assert slippery.slide_m > 0.05  # metres in 1.5 s: sliding, not creeping
    assert grippy.slide_m < 0.005


def test_min_motor_speed_is_the_armed_idle(cfg):
    """An armed rotor never turns slower than propulsion.min_motor_speed_rad_s: the mixer's
    floor is k_T * w_min^2 (it had no effect on the in-process simulation)."""
    from qr01.px4like.flight import FlightController, FlightGains
    from qr01.sim.simulator import Simulator, airframe_of
    from qr01.world import thesis_world

    w_min = 600.0
    c = override(cfg, propulsion={"min_motor_speed_rad_s": w_min})
    air = airframe_of(Simulator(c, thesis_world(0)))
    t_idle = c.propulsion.thrust_coeff_n_per_rad2_s2 * w_min**2
    assert air.min_thrust_n == pytest.approx(t_idle, rel=1e-12)
    ctl = FlightController(air, FlightGains.from_config(c.flight))
    for collective, torque in [
        (0.0, (0.0, 0.0, 0.0)),
        (1.0, (0.05, -0.05, 0.02)),
        (0.0, (0.0, 0.0, -1.0)),
    ]:
        assert min(ctl.allocate(collective, torque)) >= t_idle - 1e-12
    default = airframe_of(Simulator(cfg, thesis_world(0)))
    assert default.min_thrust_n == 0.0  # the default (0 rad/s) keeps every run as it was
