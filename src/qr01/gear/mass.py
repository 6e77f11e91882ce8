"""Mass properties of the QR01 body (thesis 4.1.2, Table 1, eq 30-36).

Data
----
``data/table1.csv`` ships the 20 rows of the thesis's Table 1 exactly as printed: mass (g),
density (kg/dm^3), inertia tensor about the part's own centre of mass (g mm^2, tensor
elements, i.e. the off-diagonal entries are the *negated* products ``-sum(m x y)``), and the
part's centre of mass (mm) in the CAD frame.

Frames
------
CAD frame
    Table 1's frame, whose origin "was chosen arbitrarily" (thesis). Its axes are
    x = body left, y = body up, z = body forward; the four motors sit at
    x = +-93.4111 mm, y = 1.2357 mm, z = 24.9487 / 175.0513 mm.
Body frame
    FLU (x forward, y left, z up), origin at the centre of the four motors. A CAD vector maps
    to body axes with ``R_BODY_FROM_CAD`` (a proper rotation, det = +1), and a CAD point as
    ``p_body = R_BODY_FROM_CAD @ p_cad + cfg.body.cad_origin_body_m``.

Composition (eq 31-35)
----------------------
``M = sum m_k``, ``c = sum m_k p_k / M`` and, by Huygens-Steiner,
``I_O = sum (I_cm,k + m_k S(p_k)^T S(p_k))`` with ``S`` the skew matrix of eq 33, so that
``S(p)^T S(p) = |p|^2 E - p p^T``. The inertia about the composite centre of mass is
``I_c = I_O - M S(c)^T S(c)``.

Table 1 versus eq 36
--------------------
The 20 rows sum to 542.24 g, while eq 36 states M = 483 g. The first 14 rows of Table 1
(third plate ... arm 4, i.e. without the four arm supports, the Pixhawk and the second plate)
sum to 483.24 g and reproduce every element of eq 36's I_O to the printed 4-5 significant
figures (largest relative error 9e-5), with the products of inertia taken exactly as printed
(flipping their sign moves I_xz by ~29 g mm^2 and no longer rounds to eq 36). Eq 36 was
therefore most likely computed before the last six rows were added. No other subset with a
mass within 1 g of 483 g comes within 4 % of eq 36. See :func:`compare_with_thesis`.

Mass sources (``cfg.body.mass_source``)
---------------------------------------
``"table1"`` (default)
    All 20 rows of Table 1 (542.24 g) composed as above, plus ``cfg.body.added_parts``.
``"thesis"``
    M = 483 g and I_O of eq 36 rotated into body axes. Eq 36 gives no centre of mass; by
    default the CoM of the 14 rows that reproduce eq 36 is used (``thesis_com="eq36_rows"``,
    CAD (0.195, -6.444, 101.462) mm); ``thesis_com="table1"`` uses the CoM of all 20 rows
    instead (CAD (0.200, -5.100, 101.886) mm). The inertia about the CoM follows from eq 36's
    I_O by the parallel-axis theorem with M = 483 g. The added parts are then composed in.

Added parts are solid boxes aligned with the body axes: ``size_m`` is the full side along
body x, y, z, ``position_body_m`` the box centre, and
``I = m/12 diag(b^2 + c^2, a^2 + c^2, a^2 + b^2)``.

Units: SI (kg, m, kg m^2) everywhere in the API unless a name ends in ``_g``, ``_mm`` or
``_gmm2``; 1 g mm^2 = 1e-9 kg m^2.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from qr01.config.schema import AddedPart, VehicleConfig

__all__ = [
    "EQ36_ROWS",
    "R_BODY_FROM_CAD",
    "THESIS_INERTIA_ORIGIN_GMM2",
    "THESIS_MASS_G",
    "MassProperties",
    "Part",
    "ThesisComparison",
    "body_mass_properties",
    "box_inertia",
    "compare_with_thesis",
    "composite",
    "from_origin_inertia",
    "load_table1",
    "parallel_axis_term",
    "part_properties",
    "skew",
    "summary_dict",
    "table1_properties",
    "thesis_properties",
    "transform",
]

G = 1e-3  # kg per g
MM = 1e-3  # m per mm
GMM2 = 1e-9  # kg m^2 per g mm^2

#: Eq 36 total mass (g).
THESIS_MASS_G = 483.0
#: Eq 36 inertia tensor about the CAD origin (g mm^2), CAD axes.
THESIS_INERTIA_ORIGIN_GMM2 = np.array(
    [
        [6557600.0, 3384.0, -8277.0],
        [3384.0, 7622400.0, 190230.0],
        [-8277.0, 190230.0, 1690900.0],
    ]
)
#: Table 1 rows (``name_it``) whose composite reproduces eq 36: the first 14 (483.24 g).
EQ36_ROWS: tuple[str, ...] = (
    "Terza piastra",
    "Ingombro batteria",
    "Supporto Raspberry",
    "Motore 1",
    "Motore 2",
    "Motore 3",
    "Motore 4",
    "Raspberry",
    "Ricevitore RC",
    "Base",
    "Ala 1",
    "Ala 2",
    "Ala 3",
    "Ala 4",
)
#: Rotation taking CAD components to body FLU components: body x = CAD z, body y = CAD x,
#: body z = CAD y. Shape (3, 3).
R_BODY_FROM_CAD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_RESOURCE_PACKAGE = "qr01.gear"
_RESOURCE_FILE = "data/table1.csv"


# --------------------------------------------------------------------------------------------
# Table 1
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Part:
    """One row of Table 1, converted to SI, CAD frame.

    Attributes
    ----------
    name_it, name_en : str
        Part name as printed (Italian) and in English.
    mass_kg : float
        Mass (kg).
    density_kg_dm3 : float or None
        Density as printed (kg/dm^3); ``None`` where the thesis gives none.
    inertia_com_kgm2 : ndarray, shape (3, 3)
        Inertia tensor about the part's own CoM, CAD axes (kg m^2).
    com_m : ndarray, shape (3,)
        Part CoM in the CAD frame (m).
    """

    name_it: str
    name_en: str
    mass_kg: float
    density_kg_dm3: float | None
    inertia_com_kgm2: NDArray[np.float64]
    com_m: NDArray[np.float64]


def load_table1() -> tuple[Part, ...]:
    """Read the 20 parts of Table 1 from the packaged ``data/table1.csv``.

    Returns
    -------
    tuple of Part
        In the thesis's row order, SI units, CAD frame.
    """
    text = resources.files(_RESOURCE_PACKAGE).joinpath(_RESOURCE_FILE).read_text("utf-8")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    parts = []
    for row in csv.DictReader(io.StringIO("\n".join(lines))):
        xx, xy, xz, yy, yz, zz = (float(row[k]) for k in ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz"))
        inertia = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]) * GMM2
        com = np.array([float(row[f"com_{a}_mm"]) for a in "xyz"]) * MM
        dens = row["density_kg_dm3"].strip()
        parts.append(
            Part(
                name_it=row["name_it"],
                name_en=row["name_en"],
                mass_kg=float(row["mass_g"]) * G,
                density_kg_dm3=float(dens) if dens else None,
                inertia_com_kgm2=inertia,
                com_m=com,
            )
        )
    return tuple(parts)


# --------------------------------------------------------------------------------------------
# Mass properties and their algebra
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MassProperties:
    """Mass, centre of mass and inertia of a rigid body in one frame (SI).

    Attributes
    ----------
    mass_kg : float
        Total mass (kg).
    com_m : ndarray, shape (3,)
        Centre of mass in the frame (m).
    inertia_origin_kgm2 : ndarray, shape (3, 3)
        Inertia tensor about the frame origin, frame axes (kg m^2).
    inertia_com_kgm2 : ndarray, shape (3, 3)
        Inertia tensor about the centre of mass, frame axes (kg m^2).
    """

    mass_kg: float
    com_m: NDArray[np.float64]
    inertia_origin_kgm2: NDArray[np.float64]
    inertia_com_kgm2: NDArray[np.float64]

    def to_g_mm(self) -> dict[str, Any]:
        """The same quantities in report units, as JSON-ready lists.

        Returns
        -------
        dict
            ``mass_g`` (float), ``com_mm`` (3 floats), ``inertia_origin_gmm2`` and
            ``inertia_com_gmm2`` (3 x 3 nested lists, g mm^2).
        """
        return {
            "mass_g": float(self.mass_kg / G),
            "com_mm": (self.com_m / MM).tolist(),
            "inertia_origin_gmm2": (self.inertia_origin_kgm2 / GMM2).tolist(),
            "inertia_com_gmm2": (self.inertia_com_kgm2 / GMM2).tolist(),
        }


def skew(p: ArrayLike) -> NDArray[np.float64]:
    """Skew-symmetric matrix S(p) of eq 33, with ``S(p) @ v == cross(p, v)``.

    Parameters
    ----------
    p : array_like, shape (3,)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    x, y, z = np.asarray(p, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def parallel_axis_term(mass: float, p: ArrayLike) -> NDArray[np.float64]:
    """Huygens-Steiner shift ``m S(p)^T S(p) = m (|p|^2 E - p p^T)`` (eq 32).

    Parameters
    ----------
    mass : float
        Mass (any unit; the result carries mass x length^2).
    p : array_like, shape (3,)
        Centre of mass relative to the new reference point.

    Returns
    -------
    ndarray, shape (3, 3)
    """
    s = skew(p)
    return mass * (s.T @ s)


def composite(
    masses: ArrayLike, coms: ArrayLike, inertias_com: ArrayLike | None = None
) -> MassProperties:
    """Compose rigidly joined parts (eq 31-35) in one frame.

    Parameters
    ----------
    masses : array_like, shape (N,)
        Part masses (kg), N >= 1, total > 0.
    coms : array_like, shape (N, 3)
        Part centres of mass in the frame (m).
    inertias_com : array_like, shape (N, 3, 3), optional
        Part inertia tensors about their own CoM, frame axes (kg m^2). ``None``: point masses.

    Returns
    -------
    MassProperties
        In the same frame.
    """
    m = np.asarray(masses, dtype=float).reshape(-1)
    p = np.asarray(coms, dtype=float).reshape(-1, 3)
    if len(m) != len(p) or len(m) == 0:
        raise ValueError(f"need N >= 1 masses and N CoMs, got {len(m)} and {len(p)}")
    total = float(m.sum())
    if total <= 0.0:
        raise ValueError(f"total mass must be > 0, got {total}")
    inertia = (
        np.zeros((3, 3))
        if inertias_com is None
        else np.asarray(inertias_com, dtype=float).reshape(-1, 3, 3).sum(axis=0)
    )
    for mk, pk in zip(m, p, strict=True):
        inertia = inertia + parallel_axis_term(float(mk), pk)
    com = (m[:, None] * p).sum(axis=0) / total
    i_com = inertia - parallel_axis_term(total, com)
    return MassProperties(total, com, _sym(inertia), _sym(i_com))


def from_origin_inertia(
    mass_kg: float, com_m: ArrayLike, inertia_origin_kgm2: ArrayLike
) -> MassProperties:
    """Build :class:`MassProperties` from an inertia about the frame origin.

    Parameters
    ----------
    mass_kg : float
        Total mass (kg).
    com_m : array_like, shape (3,)
        Centre of mass in the frame (m).
    inertia_origin_kgm2 : array_like, shape (3, 3)
        Inertia about the frame origin (kg m^2).
    """
    c = np.asarray(com_m, dtype=float).reshape(3)
    i_o = np.asarray(inertia_origin_kgm2, dtype=float).reshape(3, 3)
    return MassProperties(float(mass_kg), c, _sym(i_o), _sym(i_o - parallel_axis_term(mass_kg, c)))


def transform(props: MassProperties, rotation: ArrayLike, origin_m: ArrayLike) -> MassProperties:
    """Express mass properties in another frame.

    Parameters
    ----------
    props : MassProperties
        In the old frame A.
    rotation : array_like, shape (3, 3)
        Proper rotation R_BA taking A components to B components.
    origin_m : array_like, shape (3,)
        Origin of A expressed in B (m), so ``p_B = R_BA p_A + origin_m``.

    Returns
    -------
    MassProperties
        In frame B; the inertia about the origin is about B's origin.
    """
    r = np.asarray(rotation, dtype=float).reshape(3, 3)
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-12) or np.linalg.det(r) < 0.0:
        raise ValueError("rotation must be a proper orthonormal matrix")
    com = r @ props.com_m + np.asarray(origin_m, dtype=float).reshape(3)
    i_com = _sym(r @ props.inertia_com_kgm2 @ r.T)
    return MassProperties(
        props.mass_kg, com, _sym(i_com + parallel_axis_term(props.mass_kg, com)), i_com
    )


def box_inertia(mass_kg: float, size_m: ArrayLike) -> NDArray[np.float64]:
    """Inertia of a solid homogeneous box about its centre, box axes.

    Parameters
    ----------
    mass_kg : float
        Mass (kg).
    size_m : array_like, shape (3,)
        Full side lengths (a, b, c) along x, y, z (m).

    Returns
    -------
    ndarray, shape (3, 3)
        ``m/12 diag(b^2 + c^2, a^2 + c^2, a^2 + b^2)`` (kg m^2).
    """
    a, b, c = np.asarray(size_m, dtype=float).reshape(3)
    return mass_kg / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])


def _sym(a: NDArray[np.float64]) -> NDArray[np.float64]:
    return 0.5 * (a + a.T)


# --------------------------------------------------------------------------------------------
# Table 1, eq 36 and the body
# --------------------------------------------------------------------------------------------


def part_properties(parts: Sequence[Part]) -> MassProperties:
    """Composite of some Table 1 parts in the CAD frame (SI).

    Parameters
    ----------
    parts : sequence of Part
        At least one part.
    """
    return composite(
        [p.mass_kg for p in parts],
        [p.com_m for p in parts],
        [p.inertia_com_kgm2 for p in parts],
    )


def table1_properties(rows: Sequence[str] | None = None) -> MassProperties:
    """Composite of Table 1 in the CAD frame (eq 31-35), SI.

    Parameters
    ----------
    rows : sequence of str, optional
        ``name_it`` of the rows to include; ``None``: all 20 (542.24 g). Pass
        :data:`EQ36_ROWS` for the 14 rows that reproduce eq 36.

    Returns
    -------
    MassProperties
        CAD frame; use :meth:`MassProperties.to_g_mm` for report units.
    """
    parts = load_table1()
    if rows is not None:
        by_name = {p.name_it: p for p in parts}
        missing = [r for r in rows if r not in by_name]
        if missing:
            raise KeyError(f"not in Table 1: {missing}")
        parts = tuple(by_name[r] for r in rows)
    return part_properties(parts)


ThesisCom = Literal["eq36_rows", "table1"]


def thesis_properties(thesis_com: ThesisCom = "eq36_rows") -> MassProperties:
    """Eq 36 (M = 483 g, I_O) in the CAD frame, SI, with an assumed centre of mass.

    Parameters
    ----------
    thesis_com : {"eq36_rows", "table1"}
        Eq 36 gives no CoM: take the CoM of :data:`EQ36_ROWS` (the 14 rows that reproduce
        eq 36) or of all 20 rows of Table 1.

    Returns
    -------
    MassProperties
        CAD frame; the inertia about the CoM is eq 36's I_O shifted with M = 483 g.
    """
    if thesis_com == "eq36_rows":
        com = table1_properties(EQ36_ROWS).com_m
    elif thesis_com == "table1":
        com = table1_properties().com_m
    else:
        raise ValueError(f"thesis_com must be 'eq36_rows' or 'table1', got {thesis_com!r}")
    return from_origin_inertia(THESIS_MASS_G * G, com, THESIS_INERTIA_ORIGIN_GMM2 * GMM2)


@dataclass(frozen=True)
class ThesisComparison:
    """Discrepancy between a composite of Table 1 and eq 36 (CAD frame, g and g mm^2).

    Attributes
    ----------
    mass_g, thesis_mass_g : float
        Composite mass and eq 36's 483 g.
    mass_diff_g : float
        ``mass_g - thesis_mass_g``.
    mass_rel : float
        ``mass_diff_g / thesis_mass_g``.
    inertia_origin_gmm2 : ndarray, shape (3, 3)
        Composite I_O.
    inertia_diff_gmm2 : ndarray, shape (3, 3)
        ``inertia_origin_gmm2 - THESIS_INERTIA_ORIGIN_GMM2``, element by element.
    inertia_rel : ndarray, shape (3, 3)
        ``inertia_diff_gmm2 / |THESIS_INERTIA_ORIGIN_GMM2|``.
    max_inertia_rel : float
        Largest ``|inertia_rel|``.
    """

    mass_g: float
    thesis_mass_g: float
    mass_diff_g: float
    mass_rel: float
    inertia_origin_gmm2: NDArray[np.float64]
    inertia_diff_gmm2: NDArray[np.float64]
    inertia_rel: NDArray[np.float64]
    max_inertia_rel: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (floats and nested lists)."""
        return {
            "mass_g": self.mass_g,
            "thesis_mass_g": self.thesis_mass_g,
            "mass_diff_g": self.mass_diff_g,
            "mass_rel": self.mass_rel,
            "inertia_origin_gmm2": self.inertia_origin_gmm2.tolist(),
            "inertia_diff_gmm2": self.inertia_diff_gmm2.tolist(),
            "inertia_rel": self.inertia_rel.tolist(),
            "max_inertia_rel": self.max_inertia_rel,
        }


def compare_with_thesis(rows: Sequence[str] | None = None) -> ThesisComparison:
    """Compare a Table 1 composite (CAD frame) with eq 36.

    Parameters
    ----------
    rows : sequence of str, optional
        Rows to compose (``None``: all 20). With all rows the mass is 542.24 g against 483 g
        (+59.24 g, +12.3 %) and I_xx, I_yy are ~11 % high; with :data:`EQ36_ROWS` every
        element agrees to < 1e-4 relative.

    Returns
    -------
    ThesisComparison
    """
    props = table1_properties(rows)
    mass_g = props.mass_kg / G
    i_o = props.inertia_origin_kgm2 / GMM2
    diff = i_o - THESIS_INERTIA_ORIGIN_GMM2
    rel = diff / np.abs(THESIS_INERTIA_ORIGIN_GMM2)
    return ThesisComparison(
        mass_g=float(mass_g),
        thesis_mass_g=THESIS_MASS_G,
        mass_diff_g=float(mass_g - THESIS_MASS_G),
        mass_rel=float((mass_g - THESIS_MASS_G) / THESIS_MASS_G),
        inertia_origin_gmm2=i_o,
        inertia_diff_gmm2=diff,
        inertia_rel=rel,
        max_inertia_rel=float(np.max(np.abs(rel))),
    )


def _added_parts_body(parts: Sequence[AddedPart]) -> list[MassProperties]:
    out = []
    for ap in parts:
        pos = np.asarray(ap.position_body_m, dtype=float)
        i_c = box_inertia(ap.mass_kg, ap.size_m)
        out.append(MassProperties(ap.mass_kg, pos, i_c + parallel_axis_term(ap.mass_kg, pos), i_c))
    return out


def _merge(items: Sequence[MassProperties]) -> MassProperties:
    return composite(
        [it.mass_kg for it in items],
        [it.com_m for it in items],
        [it.inertia_com_kgm2 for it in items],
    )


def body_mass_properties(
    cfg: VehicleConfig, *, thesis_com: ThesisCom = "eq36_rows"
) -> MassProperties:
    """Mass properties of the main body link in body FLU (SI).

    Parameters
    ----------
    cfg : VehicleConfig
        Uses ``cfg.body.mass_source``, ``cfg.body.cad_origin_body_m`` and
        ``cfg.body.added_parts``.
    thesis_com : {"eq36_rows", "table1"}
        CoM assumed for ``mass_source = "thesis"`` (see :func:`thesis_properties`).

    Returns
    -------
    MassProperties
        Body FLU, origin at the motor centre; the inertia about the origin is about that
        centre. Includes the added parts (solid boxes).
    """
    source = cfg.body.mass_source
    if source == "table1":
        cad = table1_properties()
    elif source == "thesis":
        cad = thesis_properties(thesis_com)
    else:  # pragma: no cover - the schema restricts the literal
        raise ValueError(f"unknown mass_source {source!r}")
    base = transform(cad, R_BODY_FROM_CAD, cfg.body.cad_origin_body_m)
    return _merge([base, *_added_parts_body(cfg.body.added_parts)])


def summary_dict(cfg: VehicleConfig | None = None) -> dict[str, Any]:
    """Mass-property summary for the JSON report (g, mm, g mm^2).

    Parameters
    ----------
    cfg : VehicleConfig, optional
        If given, the body-frame properties of :func:`body_mass_properties` are added
        under ``"body"`` (SI, body FLU) together with ``"mass_source"``.

    Returns
    -------
    dict
        ``table1_total_mass_g``, ``thesis_total_mass_g`` (483), ``com_mm`` (3, CAD frame),
        ``inertia_origin_gmm2`` and ``inertia_com_gmm2`` (3 x 3 lists, Table 1, CAD frame),
        ``thesis_inertia_origin_gmm2``, ``comparison`` (all 20 rows vs eq 36) and
        ``eq36_rows`` (the 14-row subset: names, mass, max relative inertia error).
    """
    t1 = table1_properties().to_g_mm()
    sub = compare_with_thesis(EQ36_ROWS)
    out: dict[str, Any] = {
        "table1_total_mass_g": t1["mass_g"],
        "thesis_total_mass_g": THESIS_MASS_G,
        "com_mm": t1["com_mm"],
        "inertia_origin_gmm2": t1["inertia_origin_gmm2"],
        "inertia_com_gmm2": t1["inertia_com_gmm2"],
        "thesis_inertia_origin_gmm2": THESIS_INERTIA_ORIGIN_GMM2.tolist(),
        "comparison": compare_with_thesis().to_dict(),
        "eq36_rows": {
            "names": list(EQ36_ROWS),
            "mass_g": sub.mass_g,
            "max_inertia_rel": sub.max_inertia_rel,
        },
    }
    if cfg is not None:
        body = body_mass_properties(cfg)
        out["mass_source"] = cfg.body.mass_source
        out["body"] = {
            "mass_kg": body.mass_kg,
            "com_m": body.com_m.tolist(),
            "inertia_origin_kgm2": body.inertia_origin_kgm2.tolist(),
            "inertia_com_kgm2": body.inertia_com_kgm2.tolist(),
        }
    return out
