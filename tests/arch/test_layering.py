"""The package's layering, read from the source with an AST scan (not a grep).

What each folder may import is written in docs/architecture.md; this test keeps it true.
Imports under ``if TYPE_CHECKING:`` are annotations only and do not count.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST, module: str, is_pkg: bool) -> set[str]:
    """qr01 modules imported at run time anywhere in the file (module level or in functions)."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "qr01")
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module
                base = module.split(".")
                base = base if is_pkg else base[:-1]
                base = base[: len(base) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            if name.split(".")[0] == "qr01":
                found.add(name)
                found.update(f"{name}.{a.name}" for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def _graph() -> dict[str, set[str]]:
    files = {
        _module_name(p): p for p in SRC.joinpath("qr01").rglob("*.py") if "egg-info" not in str(p)
    }
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        raw = _imports(tree, mod, path.name == "__init__.py")
        graph[mod] = {r for r in raw if r in files and r != mod}  # names that are modules
    return graph


GRAPH = _graph()


def _layer(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_the_scan_sees_the_package():
    # not vacuous: the graph has the modules and edges the rules are about
    assert {"qr01.geometry", "qr01.ports", "qr01.control.node", "qr01.cli.main"} <= set(GRAPH)
    assert "qr01.control.leg_controller" in GRAPH["qr01.control.node"]
    assert "qr01.geometry" in GRAPH["qr01.ports"]


def test_geometry_and_ports_import_only_geometry():
    assert GRAPH["qr01.geometry"] == set()
    assert GRAPH["qr01.files"] == set()
    assert GRAPH["qr01.px4"] == set()
    assert GRAPH["qr01.ports"] <= {"qr01.geometry"}


@pytest.mark.parametrize(
    "layer, allowed",
    [("config", {"gear", "files"}), ("localization", {"geometry", "files"}), ("world", set())],
)
def test_low_layers_import_only_what_the_table_allows(layer, allowed):
    """docs/architecture.md's rows for config/, localization/ and world.py."""
    used = {_layer(d) for m, deps in GRAPH.items() if _layer(m) == layer for d in deps}
    assert used - {layer} <= allowed, sorted(used - {layer} - allowed)


@pytest.mark.parametrize(
    "layer, forbidden",
    [
        ("control", {"sim", "hw", "log", "campaign", "cli", "design", "px4like"}),
        ("px4like", {"sim", "hw", "log", "campaign", "cli", "design", "control", "perception"}),
        ("perception", {"sim", "hw", "log", "campaign", "cli", "control", "design"}),
        ("gear", {"sim", "hw", "log", "campaign", "cli", "control", "perception", "design"}),
        ("world", {"sim", "hw", "log", "campaign", "cli", "control", "perception"}),
        ("log", {"sim", "hw", "campaign", "cli"}),
        ("hw", {"sim", "campaign", "cli", "design"}),
        ("sim", {"campaign", "cli", "design"}),
        ("campaign", {"cli", "hw", "design"}),
        ("localization", {"sim", "hw", "log", "campaign", "cli", "control", "design"}),
        ("design", {"sim", "hw", "log", "campaign", "cli", "control"}),
        ("loads", {"hw", "campaign", "cli", "design"}),
        ("calibration", {"sim", "hw", "log", "campaign", "cli", "control", "design"}),
    ],
)
def test_layers_do_not_reach_up(layer, forbidden):
    bad = {
        (m, d)
        for m, deps in GRAPH.items()
        if _layer(m) == layer
        for d in deps
        if _layer(d) in forbidden
    }
    assert not bad, sorted(bad)


def test_nothing_imports_cli_but_cli():
    bad = {(m, d) for m, deps in GRAPH.items() for d in deps if _layer(d) == "cli"}
    assert all(_layer(m) == "cli" for m, _ in bad), sorted(bad)


def test_no_import_cycles():
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def strongconnect(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH.get(v, ()):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            strongconnect(v)
    assert not cycles, cycles


# ------------------------------------------------------------------------------ one world


def _calls(path: Path) -> list[tuple[str, str, int]]:
    """(receiver's last name, method, line) of every ``a.b.method(...)`` call in a file; the
    receiver is ``""`` when it is not a plain name or attribute."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            recv = node.func.value
            name = recv.id if isinstance(recv, ast.Name) else getattr(recv, "attr", "")
            found.append((name, node.func.attr, node.lineno))
    return found


def _sources() -> dict[str, Path]:
    return {_module_name(p): p for p in SRC.joinpath("qr01").rglob("*.py")}


# what only the world does to the simulator: step it, set its rotors, judge it, cast its ToF
WORLD_ONLY = {"step", "set_rotor_thrusts", "observe_sim", "read_tof"}


def test_only_the_world_steps_mujoco():
    """run, serve, the PX4 bridge and stand are adapters around qr01.sim.sim_world.SimWorld:
    none steps MuJoCo, sets the rotors, casts the ToF or judges a landing itself."""
    bad = []
    seen_in_world = set()
    for mod, path in _sources().items():
        for recv, method, line in _calls(path):
            if method in ("mj_step", "mj_step1", "mj_step2") and mod != "qr01.sim.simulator":
                bad.append(f"{mod}:{line} {recv}.{method}")
            on_sim = recv in ("sim", "_sim") or method == "observe_sim"  # the judge's
            if on_sim and method in WORLD_ONLY:
                if mod == "qr01.sim.sim_world":
                    seen_in_world.add(method)
                else:
                    bad.append(f"{mod}:{line} {recv}.{method}")
    assert seen_in_world == WORLD_ONLY  # the scan sees the calls where they belong
    assert not bad, bad


def _reads_mission_state(path: Path) -> list[int]:
    """Lines where ``<anything>.mission.s`` is read."""
    return [
        node.lineno
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.Attribute)
        and node.attr == "s"
        and isinstance(node.value, ast.Attribute)
        and node.value.attr == "mission"
    ]


def test_nothing_outside_control_reads_the_missions_internals():
    """Observers and loops read the MissionStatus (NodeOutput.status, LandingNode.status)
    and LandingNode.attempts, never the mission's state."""
    inside = {m: _reads_mission_state(p) for m, p in _sources().items() if _layer(m) == "control"}
    assert any(inside.values())  # the scan sees the reads where they belong (the node)
    bad = {
        m: lines
        for m, p in _sources().items()
        if _layer(m) != "control" and (lines := _reads_mission_state(p))
    }
    assert not bad, bad


SENSOR_MODELS = {"ImuModel", "BaroModel", "GpsModel", "MagModel", "TrajectoryImu"}


def _constructs(path: Path) -> list[tuple[str, int]]:
    """(class name, line) of every call of a bare name: ``ImuModel(...)``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [
        (node.func.id, node.lineno)
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
    ]


def test_the_sensor_models_are_built_once_in_the_worlds_suite():
    """The in-process estimator and the PX4 bridge each built IMU, baro, GPS and magnetometer
    with their own seeds and rates; now only sim.sensor_suite does, and both read its
    readings through SimWorld.sense()."""
    built: dict[str, set[str]] = {}
    for mod, path in _sources().items():
        for name, _line in _constructs(path):
            if name in SENSOR_MODELS:
                built.setdefault(mod, set()).add(name)
    assert built == {"qr01.sim.sensor_suite": SENSOR_MODELS}, built
