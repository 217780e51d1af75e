"""Parameter checks shared by the nodes: unknown names, params-file sections, declaring a schema.

* :func:`declare_checked` declares a node's
  :class:`~march_ros.nodes.parameter_schema.ParameterSchema` and returns the validated values.
* :func:`unknown_parameters` lists the overrides given to a node (``-p`` or a
  params file section for it) that it does not declare, with close matches:
  ``gama`` -> "did you mean 'gamma'".
* :func:`params_file_problems` names a ``--params-file`` with no section for
  this node (e.g. a misspelled node key ``cbf_fliter:``).

:func:`check_node_parameters` combines the last two; every node calls it after
declaring its parameters. rclpy is not imported here (the node is passed in).
"""
from __future__ import annotations

import difflib
import sys

__all__ = ["unknown_parameters", "params_file_problems", "check_node_parameters", "declare_checked"]

#: parameters rclpy itself may receive; never reported as unknown
_RCLPY_OWN = {"use_sim_time", "start_type_description_service", "start_parameter_event_publisher"}


def unknown_parameters(node, known) -> list[str]:
    """Messages for overrides of this node that it does not declare (with the closest known names)."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    known = set(known) | set(node._parameters) if hasattr(node, "_parameters") else set(known)
    out = []
    for name in sorted(overrides):
        if name in known or name in _RCLPY_OWN or name.startswith("qos_overrides."):
            continue
        close = difflib.get_close_matches(name, sorted(known), n=1)
        out.append(f"unknown parameter {name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    return out


def _params_files(argv) -> list[str]:
    files, in_ros = [], False
    argv = list(argv)
    for i, a in enumerate(argv):
        if a == "--ros-args":
            in_ros = True
        elif a == "--" and in_ros:
            in_ros = False
        elif in_ros and a == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def params_file_problems(node, argv=None) -> list[str]:
    """Messages for each ``--params-file`` that has no section for this node."""
    import yaml

    name = node.get_name()
    fqn = node.get_fully_qualified_name()
    ns = node.get_namespace().rstrip("/")
    accepted = {"/**", "**", name, "/" + name, fqn, fqn.lstrip("/"), f"/**/{name}", f"**/{name}"}
    if ns:
        accepted |= {f"{ns}/**", f"{ns.lstrip('/')}/**"}
    out = []
    for path in _params_files(sys.argv if argv is None else argv):
        try:
            with open(path) as fh:
                doc = yaml.safe_load(fh) or {}
        except (OSError, yaml.YAMLError) as exc:
            out.append(f"params file {path}: cannot be read ({exc})")
            continue
        keys = [str(k) for k in doc] if isinstance(doc, dict) else []
        if not any(k in accepted for k in keys):
            close = difflib.get_close_matches(name, [k.lstrip("/") for k in keys], n=1)
            out.append(f"params file {path}: no section for node {fqn!r} (sections: {keys})"
                       + (f"; did you mean {name!r} instead of {close[0]!r}?" if close else ""))
    return out


def check_node_parameters(node, known, argv=None) -> list[str]:
    """All parameter-name problems of ``node`` (unknown overrides, params files without its section)."""
    return unknown_parameters(node, known) + params_file_problems(node, argv)


def declare_checked(node, schema, argv=None) -> dict:
    """Declare ``schema`` (a :class:`~march_ros.nodes.parameter_schema.ParameterSchema`) on ``node`` and return
    the validated values; ValueError names a bad value, an override the node does not declare or a params file
    without the node's section."""
    values = schema.validate(schema.declare(node))
    problems = check_node_parameters(node, schema.names + list(schema.retired), argv)
    if problems:
        raise ValueError("; ".join(problems))
    for warning in schema.retired_overrides(node):
        node.get_logger().warning(warning)
    if schema.parameters and all(p.applies == "at start" for p in schema):
        node.add_on_set_parameters_callback(lambda params: _refuse_at_start(node, params))
    return values


def _refuse_at_start(node, params):
    """A node that reads its parameters once refuses runtime changes (instead of accepting and ignoring them)."""
    from rcl_interfaces.msg import SetParametersResult

    names = [p.name for p in params]
    reason = (f"parameters {names} apply at start only: restart {node.get_name()} with -p <name>:=<value> "
              "(or a params file)")
    node.get_logger().warning(f"refused parameter change: {reason}")
    return SetParametersResult(successful=False, reason=reason)
