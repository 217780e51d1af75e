"""The layers of docs/architecture.md, checked against the imports of every module of march_ros/.

engine (no ROS) <- models (plants, nominal controllers) <- filter <- ros (nodes) <- apps (CLI, launcher,
demo). A module may import its own layer and the layers below it; rclpy and the generated interfaces
(march_ros.msg/srv/action) only from ros and apps. Imports inside functions count too.
"""
from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parent.parent / "march_ros"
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
