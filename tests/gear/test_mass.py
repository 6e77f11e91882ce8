"""Tests of qr01.gear.mass (thesis Table 1, eq 30-36)."""

from __future__ import annotations

import csv
import io
import json
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qr01.config import load_config, override
from qr01.gear import mass

GMM2 = 1e-9


def _raw_rows() -> list[dict[str, str]]:
    """Table 1 read independently of the module's loader."""
    text = resources.files("qr01.gear").joinpath("data/table1.csv").read_text("utf-8")
    body = "\n".join(ln for ln in text.splitlines() if not ln.startswith("#"))
    return list(csv.DictReader(io.StringIO(body)))


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def t1() -> mass.MassProperties:
    return mass.table1_properties()


def test_table1_has_20_rows_summing_to_542_24_g() -> None:
    rows = _raw_rows()
    assert len(rows) == 20
    assert sum(float(r["mass_g"]) for r in rows) == pytest.approx(542.24, abs=1e-9)
    parts = mass.load_table1()
    assert len(parts) == 20
    assert sum(p.mass_kg for p in parts) == pytest.approx(0.54224, abs=1e-12)


def test_table1_spot_values_as_printed() -> None:
    # Two rows typed by hand from the thesis, against the shipped csv.
    rows = {r["name_it"]: r for r in _raw_rows()}
    pix = rows["Pixhawk"]
    assert [float(pix[k]) for k in ("mass_g", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")] == [
        37.2,
        8808.1026,
        -20.5268,
        2.9668,
        12465.8292,
        -110.1511,
        5251.1747,
    ]
    assert [float(pix[f"com_{a}_mm"]) for a in "xyz"] == [0.3831, 14.5708, 108.5679]
    plate = rows["Seconda piastra"]
    assert plate["density_kg_dm3"] == ""
    assert float(plate["Izz"]) == 3630.5131
    assert mass.load_table1()[-1].density_kg_dm3 is None


def test_com_matches_independent_weighted_mean(t1: mass.MassProperties) -> None:
    rows = _raw_rows()
    m = np.array([float(r["mass_g"]) for r in rows])
    p = np.array([[float(r[f"com_{a}_mm"]) for a in "xyz"] for r in rows])
    expected_mm = np.average(p, axis=0, weights=m)
    np.testing.assert_allclose(t1.com_m * 1e3, expected_mm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(t1.to_g_mm()["com_mm"], [0.19975, -5.09989, 101.88563], atol=1e-5)


def test_inertia_origin_matches_elementwise_steiner(t1: mass.MassProperties) -> None:
    rows = _raw_rows()
    expected = np.zeros((3, 3))
    for r in rows:
        m = float(r["mass_g"])
        x, y, z = (float(r[f"com_{a}_mm"]) for a in "xyz")
        xx, xy, xz, yy, yz, zz = (float(r[k]) for k in ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz"))
        expected += [
            [xx + m * (y * y + z * z), xy - m * x * y, xz - m * x * z],
            [xy - m * x * y, yy + m * (x * x + z * z), yz - m * y * z],
            [xz - m * x * z, yz - m * y * z, zz + m * (x * x + y * y)],
        ]
    np.testing.assert_allclose(t1.inertia_origin_kgm2 / GMM2, expected, rtol=1e-12, atol=1e-6)


def _assert_physical(i: np.ndarray) -> None:
    np.testing.assert_allclose(i, i.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(i) > 0.0)
    d = np.diag(i)
    tol = 1e-9 * d.max()
    assert d[0] + d[1] >= d[2] - tol
    assert d[0] + d[2] >= d[1] - tol
    assert d[1] + d[2] >= d[0] - tol


def test_tensors_symmetric_positive_definite_triangle(t1: mass.MassProperties, cfg) -> None:
    for part in mass.load_table1():
        _assert_physical(part.inertia_com_kgm2)
    props = [t1, mass.thesis_properties(), mass.body_mass_properties(cfg)]
    props.append(mass.body_mass_properties(override(cfg, body={"mass_source": "thesis"})))
    for p in props:
        _assert_physical(p.inertia_com_kgm2)
        _assert_physical(p.inertia_origin_kgm2)


def test_parallel_axis_consistency(t1: mass.MassProperties, cfg) -> None:
    for p in (t1, mass.thesis_properties(), mass.body_mass_properties(cfg)):
        s = mass.skew(p.com_m)
        np.testing.assert_allclose(
            p.inertia_origin_kgm2 - p.inertia_com_kgm2,
            p.mass_kg * s.T @ s,
            rtol=1e-12,
            atol=1e-15,
        )
    # the CoM tensor is the smallest about any point: shifting it anywhere adds m S^T S >= 0
    assert np.trace(t1.inertia_com_kgm2) < np.trace(t1.inertia_origin_kgm2)


def test_skew_is_cross_product() -> None:
    p, v = np.array([1.0, -2.0, 3.0]), np.array([0.5, 4.0, -1.0])
    np.testing.assert_allclose(mass.skew(p) @ v, np.cross(p, v))


def test_body_frame_rotation_and_origin(t1: mass.MassProperties, cfg) -> None:
    r = mass.R_BODY_FROM_CAD
    assert np.linalg.det(r) == pytest.approx(1.0)
    # CAD x = body left, y = up, z = forward
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(r @ [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    body = mass.transform(t1, r, cfg.body.cad_origin_body_m)
    np.testing.assert_allclose(
        np.linalg.eigvalsh(body.inertia_com_kgm2),
        np.linalg.eigvalsh(t1.inertia_com_kgm2),
        rtol=1e-12,
    )
    # motor centre of Table 1 lands on the body origin
    motors = [p.com_m for p in mass.load_table1() if p.name_it.startswith("Motore")]
    centre = r @ np.mean(motors, axis=0) + np.asarray(cfg.body.cad_origin_body_m)
    np.testing.assert_allclose(centre, 0.0, atol=1e-9)
    # CAD forward (z) becomes body x
    assert body.com_m[0] == pytest.approx(t1.com_m[2] + cfg.body.cad_origin_body_m[0])


def test_box_inertia_closed_form(cfg) -> None:
    part = cfg.body.added_parts[0]
    a, b, c = part.size_m
    m = part.mass_kg
    expected = np.diag([m * (b**2 + c**2), m * (a**2 + c**2), m * (a**2 + b**2)]) / 12.0
    np.testing.assert_allclose(mass.box_inertia(m, part.size_m), expected, rtol=1e-15)
    # a cube: I = m s^2 / 6 on each axis
    np.testing.assert_allclose(mass.box_inertia(6.0, [1.0, 1.0, 1.0]), np.eye(3))


def test_body_includes_added_parts(t1: mass.MassProperties, cfg) -> None:
    added = cfg.body.added_parts
    assert len(added) > 0
    body = mass.body_mass_properties(cfg)
    m_added = sum(p.mass_kg for p in added)
    assert body.mass_kg == pytest.approx(t1.mass_kg + m_added, abs=1e-12)
    base = mass.transform(t1, mass.R_BODY_FROM_CAD, cfg.body.cad_origin_body_m)
    com = base.mass_kg * base.com_m
    i_o = base.inertia_origin_kgm2.copy()
    for p in added:
        x, y, z = p.position_body_m
        com = com + p.mass_kg * np.array(p.position_body_m)
        i_o += mass.box_inertia(p.mass_kg, p.size_m) + p.mass_kg * np.array(
            [
                [y * y + z * z, -x * y, -x * z],
                [-x * y, x * x + z * z, -y * z],
                [-x * z, -y * z, x * x + y * y],
            ]
        )
    np.testing.assert_allclose(body.com_m, com / body.mass_kg, atol=1e-12)
    np.testing.assert_allclose(body.inertia_origin_kgm2, i_o, rtol=1e-12, atol=1e-15)


def test_thesis_mass_source(cfg) -> None:
    cfg_t = override(cfg, body={"mass_source": "thesis"})
    body = mass.body_mass_properties(cfg_t)
    m_added = sum(p.mass_kg for p in cfg.body.added_parts)
    assert body.mass_kg == pytest.approx(0.483 + m_added, abs=1e-12)
    th = mass.thesis_properties()
    np.testing.assert_array_equal(th.inertia_origin_kgm2 / GMM2, mass.THESIS_INERTIA_ORIGIN_GMM2)
    np.testing.assert_allclose(th.com_m, mass.table1_properties(mass.EQ36_ROWS).com_m)
    np.testing.assert_allclose(
        mass.thesis_properties("table1").com_m, mass.table1_properties().com_m
    )
    with pytest.raises(ValueError):
        mass.thesis_properties("nope")  # type: ignore[arg-type]


def test_compare_with_thesis_reports_discrepancy() -> None:
    c = mass.compare_with_thesis()
    assert c.mass_g == pytest.approx(542.24)
    assert c.thesis_mass_g == 483.0
    assert c.mass_diff_g == pytest.approx(59.24)
    assert c.mass_rel == pytest.approx(59.24 / 483.0)
    assert c.max_inertia_rel > 0.05
    np.testing.assert_allclose(
        c.inertia_diff_gmm2, c.inertia_origin_gmm2 - mass.THESIS_INERTIA_ORIGIN_GMM2
    )
    assert c.inertia_rel[0, 0] == pytest.approx((7298750.278 - 6557600) / 6557600, rel=1e-6)


def test_first_14_rows_reproduce_eq36_to_print_precision() -> None:
    c = mass.compare_with_thesis(mass.EQ36_ROWS)
    assert c.mass_g == pytest.approx(483.24)
    assert c.max_inertia_rel < 1e-4
    # each element rounds to the printed value (4-5 significant figures)
    half_unit = np.array([[50, 0.5, 0.5], [0.5, 50, 5], [0.5, 5, 50]])
    assert np.all(np.abs(c.inertia_diff_gmm2) <= half_unit)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(0.001, 1.0),
            st.floats(-0.5, 0.5),
            st.floats(-0.5, 0.5),
            st.floats(-0.5, 0.5),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_composite_of_point_masses_equals_direct_sum(pts: list[tuple[float, ...]]) -> None:
    m = np.array([p[0] for p in pts])
    r = np.array([p[1:] for p in pts])
    props = mass.composite(m, r)
    i_o = np.zeros((3, 3))
    for mk, (x, y, z) in zip(m, r, strict=True):
        i_o += mk * np.array(
            [
                [y * y + z * z, -x * y, -x * z],
                [-x * y, x * x + z * z, -y * z],
                [-x * z, -y * z, x * x + y * y],
            ]
        )
    c = (m[:, None] * r).sum(0) / m.sum()
    d = r - c
    i_c = sum(mk * (dk @ dk * np.eye(3) - np.outer(dk, dk)) for mk, dk in zip(m, d, strict=True))
    assert props.mass_kg == pytest.approx(m.sum())
    np.testing.assert_allclose(props.com_m, c, atol=1e-12)
    np.testing.assert_allclose(props.inertia_origin_kgm2, i_o, atol=1e-12)
    np.testing.assert_allclose(props.inertia_com_kgm2, i_c, atol=1e-10)


def test_summary_dict_is_json_ready(cfg) -> None:
    s = json.loads(json.dumps(mass.summary_dict(cfg)))
    assert s["table1_total_mass_g"] == pytest.approx(542.24)
    assert s["thesis_total_mass_g"] == 483.0
    assert len(s["com_mm"]) == 3
    assert np.shape(s["inertia_origin_gmm2"]) == (3, 3)
    assert np.shape(s["inertia_com_gmm2"]) == (3, 3)
    assert s["inertia_origin_gmm2"][0][0] == pytest.approx(7298750.28, abs=0.01)
    assert s["eq36_rows"]["mass_g"] == pytest.approx(483.24)
    assert s["mass_source"] == "table1"
    assert s["body"]["mass_kg"] == pytest.approx(0.54224 + 0.070)
