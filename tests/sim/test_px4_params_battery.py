"""The parameter table behind the stand-in's PARAM_* answers, and its 3S battery."""

from __future__ import annotations

import math

import pytest

from qr01.sim import px4_params as pp
from qr01.sim.battery import Battery


@pytest.fixture
def px4_build_params():
    """PX4's parameters.json beside the QR01_PX4_BIN build (skip without one)."""
    import json
    import os
    from pathlib import Path

    b = os.environ.get("QR01_PX4_BIN")
    path = Path(b).resolve().parents[1] / "parameters.json" if b else None
    if path is None or not path.is_file():
        pytest.skip("needs QR01_PX4_BIN (a PX4 SITL build with its parameters.json)")
    return json.loads(path.read_text())


def test_every_parameter_is_a_px4_name_backed_by_the_config(cfg):
    assert len({p.name for p in pp.PARAMS}) == len(pp.PARAMS)
    for p in pp.PARAMS:
        assert len(p.name) <= 16 and p.name.isupper()
        v = pp.get_value(cfg, p, {"hover_thrust": 0.25})
        assert isinstance(v, int if p.type == "INT32" else float)
        assert pp.decode(p, pp.encode(p, v)) == pytest.approx(v)


def test_a_set_is_validated_by_the_config(cfg):
    vel = pp.BY_NAME["MPC_XY_VEL_MAX"]
    assert pp.with_value(cfg, vel, 2.0).flight.vel_xy_max_mps == 2.0
    for bad in (-1.0, math.nan, math.inf, 1e9):
        assert pp.with_value(cfg, vel, bad) is None
    pitch = pp.BY_NAME["MC_PITCH_P"]
    assert pp.with_value(cfg, pitch, 5.0).flight.att_p_per_s[1] == 5.0
    obl = pp.BY_NAME["COM_OBL_RC_ACT"]
    assert pp.with_value(cfg, obl, 5).autopilot.offboard_loss_action == "hold"
    assert pp.with_value(cfg, obl, 6) is None  # Terminate: not flown by the stand-in
    assert pp.with_value(cfg, pp.BY_NAME["NAV_DLL_ACT"], 2) is None  # read-only


def test_3s_pack_from_full_to_empty():
    b = Battery(capacity_mah=1500.0)
    assert b.voltage_v == pytest.approx(12.6, abs=0.02)
    b.step(6.0, 1.0)  # hovering: about 10 A
    assert 9.0 < b.current_a < 11.0 and b.voltage_v < 12.6
    for _ in range(700):
        b.step(6.0, 1.0)
    assert b.remaining == 0.0 and b.voltage_v == pytest.approx(9.6)
    b.step(math.nan, 1.0)
    assert math.isfinite(b.voltage_v)


def test_the_table_is_the_schemas_and_its_ranges_are_the_configs(cfg):
    """PARAMS is generated from the schema's ``px4(...)`` annotations: each parameter's range
    is exactly what a PARAM_SET may reach (the bound itself where the field's bound is
    closed, never beyond), and docs/onboard.md lists the same names."""
    from pathlib import Path

    names = [p.name for p in pp.params_from_schema()]
    assert names == [p.name for p in pp.PARAMS[: len(names)]]
    assert {p.name for p in pp.FIXED}.isdisjoint(names)
    for p in pp.PARAMS:
        if p.read_only or p.type != "REAL32":
            continue
        assert math.isfinite(p.minimum)
        if math.isfinite(p.maximum):
            assert pp.with_value(cfg, p, p.maximum * 1.001 + 1e-3) is None, p.name
        assert pp.with_value(cfg, p, p.minimum - 1e-3) is None, p.name
    doc = (Path(__file__).parents[2] / "docs" / "onboard.md").read_text()
    table = doc[doc.index("| PX4 parameter |") :].split("\n\n")[0]
    documented = {w.strip("`,*") for w in table.replace("|", " ").split() if w.isupper()}
    documented |= {f"MPC_XY_VEL{s}" for s in ("_I_ACC", "_D_ACC")} | {
        f"MPC_Z_VEL{s}" for s in ("_I_ACC", "_D_ACC")
    }  # the table abbreviates these two rows as "_I_ACC, _D_ACC"
    served = {p.name for p in pp.PARAMS}
    assert served - documented == set() and documented & served == served


def test_qr01_config_prints_the_generated_table(capsys):
    from qr01.cli import main

    assert main(["config", "--px4-params"]) == 0
    out = capsys.readouterr().out
    for p in pp.PARAMS:
        assert p.name in out
    assert "flight.att_p_per_s[1]" in out and "LNDMC_TRIG_TIME" not in out


def test_every_served_name_is_a_parameter_of_the_px4_tested(px4_build_params):
    """Against PX4's own parameter metadata (``parameters.json`` of the build in
    QR01_PX4_BIN): every name QR01 serves or sets exists in that PX4 with the same type."""
    px4 = {p["name"]: p for p in px4_build_params["parameters"]}
    for p in pp.PARAMS:
        assert p.name in px4, f"{p.name} is not a parameter of this PX4"
        assert px4[p.name]["type"] == {"REAL32": "Float", "INT32": "Int32"}[p.type], p.name
