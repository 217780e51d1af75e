"""The layers of docs/architecture.md, checked against the imports of every module of march_ros/.

engine (no ROS) <- models (plants, nominal controllers) <- filter <- ros (nodes) <- apps (CLI, launcher,
demo). A module may import its own layer and the layers below it; rclpy and the generated interfaces
(march_ros.msg/srv/action) only from ros and apps. Imports inside functions count too. No import cycles:
neither between modules nor between the subpackages (march_ros.neural, march_ros.solvers, ...) taken whole.
"""
from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / "march_ros"
ORDER = ["engine", "models", "filter", "ros", "apps"]
TOP_LEVEL = {"plants": "models", "nominal_controllers": "models", "filter": "filter", "nodes": "ros",
             "ros_env": "ros", "cli": "apps", "launcher": "apps", "demo": "apps", "demo_unicycle": "apps",
             "plotting": "apps", "msg": "interfaces", "srv": "interfaces", "action": "interfaces"}


def _layer(module: str) -> str:
    parts = module.split(".")
    return "package" if len(parts) == 1 else TOP_LEVEL.get(parts[1], "engine")


def _imports() -> dict[str, set[str]]:
    out = {}
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(PKG.parent).with_suffix("").parts
        mod = ".".join(rel[:-1] if rel[-1] == "__init__" else rel)
        pkg = mod if f.name == "__init__.py" else mod.rsplit(".", 1)[0]
        names = set()
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                    names.add(".".join(base + ([node.module] if node.module else [])))
                else:
                    names.add(node.module or "")
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
        out[mod] = {n for n in names if n.split(".")[0] in ("march_ros", "rclpy")}
    return out


def _violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, names in graph.items():
        lm = _layer(mod)
        if lm == "package":
            continue
        for name in sorted(names):
            if name.split(".")[0] == "rclpy" or _layer(name) == "interfaces":
                if lm not in ("ros", "apps"):
                    bad.append(f"{mod} -> {name} (ROS outside the ros/apps layers)")
                continue
            ln = _layer(name)
            if ln != "package" and ORDER.index(ln) > ORDER.index(lm):
                bad.append(f"{mod} ({lm}) -> {name} ({ln})")
    return bad


def test_every_import_goes_down_the_layers():
    graph = _imports()
    assert len(graph) > 50 and "march_ros.filter.safety_filter" in graph  # the walk found the package
    assert "march_ros.plants.cruise" in graph["march_ros.filter.simulate"]  # and reads function-level imports
    bad = _violations(graph)
    assert not bad, "\n".join(bad)


def test_the_check_reports_upward_and_ros_imports():
    graph = {"march_ros.grid": {"march_ros.filter.safety_filter", "rclpy.node", "march_ros.dynamics"},
             "march_ros.filter.simulate": {"march_ros.nodes.cruise_plant", "march_ros.plants.cruise"},
             "march_ros.plants.cruise": {"march_ros.msg"},
             "march_ros.nodes.filter_node": {"rclpy", "march_ros.filter", "march_ros.msg"}}
    assert _violations(graph) == [
        "march_ros.grid (engine) -> march_ros.filter.safety_filter (filter)",
        "march_ros.grid -> rclpy.node (ROS outside the ros/apps layers)",
        "march_ros.filter.simulate (filter) -> march_ros.nodes.cruise_plant (ros)",
        "march_ros.plants.cruise -> march_ros.msg (ROS outside the ros/apps layers)"]


def _cycle(edges: dict[str, set[str]]) -> list[str]:
    """One import cycle of ``edges`` as a path ``[a, b, ..., a]``, or [] when there is none."""
    state, path = {}, []

    def visit(node):
        state[node] = "open"
        path.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == "open":
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = "done"
        return []

    for node in sorted(edges):
        if node not in state and (found := visit(node)):
            return found
    return []


def _unit_edges(graph: dict[str, set[str]], whole_subpackages: bool) -> dict[str, set[str]]:
    """The imports between modules of march_ros, or (``whole_subpackages``) between its top-level modules and
    subpackages, each subpackage one node."""
    subpackages = {m for m in graph if m.count(".") == 1 and (PKG / m.split(".")[1]).is_dir()}

    def unit(name):
        head = ".".join(name.split(".")[:2])
        return head if whole_subpackages and head in subpackages else name

    edges: dict[str, set[str]] = {}
    for mod, names in graph.items():
        for name in names:
            if name in graph and unit(name) != unit(mod) and name != "march_ros":
                edges.setdefault(unit(mod), set()).add(unit(name))
    return edges


def test_no_import_cycles():
    graph = _imports()
    assert "march_ros.neural.source" in graph["march_ros.problem"]  # the walk sees the edge a cycle would need
    for whole in (False, True):
        cycle = _cycle(_unit_edges(graph, whole))
        assert not cycle, " -> ".join(cycle)


def test_the_cycle_check_finds_cycles_through_subpackages():
    graph = {"march_ros.problem": {"march_ros.neural.source"}, "march_ros.neural.source": {"march_ros.grid"},
             "march_ros.neural.cli": {"march_ros.problem"}, "march_ros.neural": set(), "march_ros.grid": set()}
    assert _cycle(_unit_edges(graph, whole_subpackages=False)) == []
    assert _cycle(_unit_edges(graph, whole_subpackages=True)) == [
        "march_ros.neural", "march_ros.problem", "march_ros.neural"]
