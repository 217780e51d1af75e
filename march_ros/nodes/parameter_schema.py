"""Node parameters declared once: a schema per node drives declaration, validation, params files and docs.

Every node lists its parameters as :class:`Parameter` entries of one
:class:`ParameterSchema`. From that table

* :meth:`ParameterSchema.declare` declares them on the node (dynamically typed,
  so a value of the wrong type reaches validation and gets a clear message
  instead of killing the node inside rclpy),
* :meth:`ParameterSchema.validate` / :meth:`ParameterSchema.check` convert and
  check values (type, range, choices, and an optional per-parameter check);
  a ``ValueError`` names the parameter and says what to give,
* :meth:`ParameterSchema.params_file` writes the node's ``--params-file`` YAML
  with every parameter commented (``config/refiner.yaml``,
  ``config/cbf_filter.yaml``),
* :meth:`ParameterSchema.markdown` writes the node's table in docs/nodes.md.

``scripts/generate_parameter_docs.py`` regenerates the files and the tables;
``test/nodes/test_parameter_schema.py`` fails when they are out of date. Checks that
involve several parameters (e.g. a field mapping against the system's axes)
stay with the node. Nothing here imports rclpy; :meth:`ParameterSchema.declare`
imports ``rcl_interfaces`` when it is called.
"""
from __future__ import annotations

import difflib
import math
import textwrap
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterable

__all__ = ["Parameter", "ParameterSchema", "KINDS", "EXECUTOR"]

#: the value kinds a parameter can have
KINDS = ("bool", "int", "float", "str", "float_list", "int_list", "str_list")


def _kind_of(default) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "float"
    if isinstance(default, str):
        return "str"
    if isinstance(default, (list, tuple)) and default:
        return _kind_of(default[0]) + "_list"
    raise TypeError(f"cannot infer the kind of default {default!r}; give kind=")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@dataclass(frozen=True)
class Parameter:
    """One node parameter.

    ``default`` None means "unset" (the parameter is optional; ``kind`` must be
    given). Range limits apply to a number, and to every entry of a list;
    ``length`` is the number of entries a list must have.
    ``check(value)`` (optional) raises ValueError with the text after
    ``parameter <name>:`` for what the generic limits cannot say.
    ``applies`` says when a change takes effect ("at once", "at configure", ...).
    """

    name: str
    default: Any
    description: str
    kind: str = ""
    unit: str = ""
    minimum: float | None = None
    exclusive_minimum: float | None = None
    maximum: float | None = None
    choices: tuple = ()
    nonempty: bool = False
    length: int | None = None
    read_only: bool = False
    example: Any = None
    applies: str = ""
    check: Callable[[Any], None] | None = None

    def __post_init__(self):
        kind = self.kind or _kind_of(self.default)
        if kind not in KINDS:
            raise ValueError(f"Parameter {self.name}: kind must be one of {KINDS}, got {kind!r}")
        object.__setattr__(self, "kind", kind)

    # ------------------------------------------------------------ checks
    def _range(self, label: str, v: float) -> None:
        if self.minimum is not None and v < self.minimum:
            raise ValueError(f"parameter {label}: must be >= {self.minimum:g}, got {v:g}")
        if self.exclusive_minimum is not None and v <= self.exclusive_minimum:
            raise ValueError(f"parameter {label}: must be > {self.exclusive_minimum:g}, got {v:g}")
        if self.maximum is not None and v > self.maximum:
            raise ValueError(f"parameter {label}: must be <= {self.maximum:g}, got {v:g}")

    def _scalar(self, label: str, kind: str, v):
        if kind == "bool":
            if not isinstance(v, bool):
                raise ValueError(f"parameter {label}: must be true or false, got {v!r}")
            return v
        if kind == "str":
            if not isinstance(v, str):
                raise ValueError(f"parameter {label}: must be a string, got {v!r}")
            return v
        if not _is_number(v):
            raise ValueError(f"parameter {label}: must be a number, got {v!r}")
        if not math.isfinite(v):
            raise ValueError(f"parameter {label}: must be finite, got {v}")
        if kind == "int":
            if float(v) != int(v):
                raise ValueError(f"parameter {label}: must be an integer, got {v!r}")
            v = int(v)
        else:
            v = float(v)
        self._range(label, v)
        return v

    def convert(self, value):
        """``value`` converted to this parameter's kind and checked; ValueError names the parameter."""
        if value is None:
            if self.default is None:
                return None
            raise ValueError(f"parameter {self.name}: must be set ({self.hint()})")
        if self.kind.endswith("_list"):
            item = self.kind[:-5]
            if item == "float" and _is_number(value):
                value = [value]
            if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
                raise ValueError(f"parameter {self.name}: must be a list, e.g. {self.hint()}, got {value!r}")
            out = [self._scalar(f"{self.name}[{i}]", item, v) for i, v in enumerate(value)]
            if not out and self.default is None:
                return None
            if not out and self.nonempty:
                raise ValueError(f"parameter {self.name}: must not be empty, e.g. {self.hint()}")
            if self.length is not None and len(out) != self.length:
                raise ValueError(f"parameter {self.name}: needs {self.length} entries, got {len(out)}: {out}")
        else:
            out = self._scalar(self.name, self.kind, value)
            if self.kind == "str":
                if self.nonempty and not out:
                    raise ValueError(f"parameter {self.name}: must not be empty")
                if self.choices and out not in self.choices:
                    close = difflib.get_close_matches(out, list(self.choices), n=1)
                    raise ValueError(f"parameter {self.name}: must be one of {list(self.choices)}, got {out!r}"
                                     + (f" (did you mean {close[0]!r}?)" if close else ""))
            elif self.choices and out not in self.choices:
                raise ValueError(f"parameter {self.name}: must be one of {list(self.choices)}, got {out!r}")
        if self.check is not None:
            try:
                self.check(out)
            except ValueError as exc:
                raise ValueError(f"parameter {self.name}: {exc}") from None
        return out

    # ------------------------------------------------------------ text
    def hint(self) -> str:
        """A short example of a valid value."""
        v = self.example if self.example is not None else self.default
        return _yaml_value(v) if v is not None else f"a {self.kind.replace('_', ' ')}"

    def limits(self) -> str:
        """The generic limits in words (``> 0``, ``one of ...``); '' if none."""
        parts = []
        if self.choices:
            parts.append("one of " + ", ".join(str(c) for c in self.choices))
        if self.exclusive_minimum is not None:
            parts.append(f"> {self.exclusive_minimum:g}")
        if self.minimum is not None:
            parts.append(f">= {self.minimum:g}")
        if self.maximum is not None:
            parts.append(f"<= {self.maximum:g}")
        if self.nonempty:
            parts.append("not empty")
        if self.length is not None:
            parts.append(f"{self.length} entries")
        return ", ".join(parts)


def _yaml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        if v == "" or v.strip() != v or any(c in v for c in ":#{}[],&*!|>'\"%@`") \
                or v.lower() in ("true", "false", "yes", "no", "null", "~", "on", "off"):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        try:
            float(v)
            return '"' + v + '"'
        except ValueError:
            return v
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_yaml_value(x) for x in v) + "]"
    return str(v)


#: the executor of the node's process (in the schema of every node whose executor is a choice; read by
#: :func:`march_ros.nodes.executors.run_node`)
EXECUTOR = Parameter(
    "executor", "single", "rclpy executor that spins the node: single (SingleThreadedExecutor) or multi "
    "(MultiThreadedExecutor, 3 threads)", choices=("single", "multi"), read_only=True,
    applies="at start")


class ParameterSchema:
    """The parameters of one node, in the order they are documented."""

    def __init__(self, node_name: str, parameters: Iterable[Parameter], params_file: str = "", notes: str = "",
                 applies: str = "", retired: dict | None = None):
        """``applies``: when a change takes effect for every parameter that does not say it itself (e.g.
        "at start" for a node that reads its parameters once). ``retired``: name -> what to do instead, for
        parameters the node no longer has; an override of one is a warning, not an error."""
        self.node_name = node_name
        self.parameters = [p if p.applies or not applies else replace(p, applies=applies) for p in parameters]
        self.retired = dict(retired or {})
        self.params_file_path = params_file
        self.notes = notes
        names = [p.name for p in self.parameters]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"{node_name}: parameters declared twice: {sorted(dup)}")
        self._by_name = {p.name: p for p in self.parameters}

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> Parameter:
        return self._by_name[name]

    def __iter__(self):
        return iter(self.parameters)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.parameters]

    def retired_overrides(self, node) -> list[str]:
        """Warnings for the overrides ``node`` received of retired parameters (they are ignored)."""
        overrides = getattr(node, "_parameter_overrides", {}) or {}
        return [f"parameter {name!r} is no longer used and is ignored: {self.retired[name]}"
                for name in sorted(overrides) if name in self.retired]

    def defaults(self) -> dict:
        """name -> default (None = unset)."""
        return {p.name: p.default for p in self.parameters}

    # ------------------------------------------------------------ ROS
    def declare(self, node) -> dict:
        """Declare every parameter on ``node`` (dynamically typed; read-only where the schema says so)
        and return the raw values (name -> value, None = unset)."""
        from rcl_interfaces.msg import ParameterDescriptor

        out = {}
        for p in self.parameters:
            desc = p.description + (f" [{p.unit}]" if p.unit else "")
            lim = p.limits()
            if lim:
                desc += f" ({lim})"
            d = ParameterDescriptor(description=desc, read_only=p.read_only, dynamic_typing=True)
            out[p.name] = node.declare_parameter(p.name, p.default, d).value
        return out

    # ------------------------------------------------------------ values
    def validate(self, values: dict) -> dict:
        """Every parameter converted and checked (missing names take their defaults); ValueError names
        the first bad parameter."""
        return {p.name: p.convert(values.get(p.name, p.default)) for p in self.parameters}

    def check(self, name: str, value) -> str | None:
        """The reason ``value`` is refused for parameter ``name`` (None = accepted; unknown names are
        not this schema's business)."""
        p = self._by_name.get(name)
        if p is None:
            return None
        try:
            p.convert(value)
        except ValueError as exc:
            return str(exc)
        return None

    # ------------------------------------------------------------ text
    def params_file(self) -> str:
        """The node's ``--params-file`` YAML: every parameter with its description as a comment; an unset
        one commented out with an example value."""
        lines = [f"# Parameters of the `{self.node_name}` node, generated from its parameter schema by",
                 "# scripts/generate_parameter_docs.py: edit the schema, not this file."]
        for para in textwrap.dedent(self.notes).strip().split("\n\n") if self.notes else []:
            lines += textwrap.wrap(" ".join(para.split()), 98, initial_indent="# ", subsequent_indent="# ")
        lines += [f"{self.node_name}:", "  ros__parameters:"]
        for i, p in enumerate(self.parameters):
            if i:
                lines.append("")
            text = p.description + "."
            extra = [x for x in (p.unit and f"Unit: {p.unit}.", p.limits() and f"Allowed: {p.limits()}.",
                                 p.applies and f"Applies {p.applies}.",
                                 p.read_only and "Read-only.") if x]
            text = " ".join([text] + extra)
            lines += textwrap.wrap(text, 94, initial_indent="    # ", subsequent_indent="    # ")
            if p.default is None:
                lines.append(f"    # {p.name}: {_yaml_value(p.example) if p.example is not None else ''}".rstrip()
                             + "    # unset by default")
            else:
                lines.append(f"    {p.name}: {_yaml_value(p.default)}")
        return "\n".join(lines) + "\n"

    def markdown(self) -> str:
        """The node's parameter table (Markdown)."""
        rows = ["| parameter | default | unit | allowed | applies | description |", "|---|---|---|---|---|---|"]
        for p in self.parameters:
            default = "unset" if p.default is None else f"`{_yaml_value(p.default)}`"
            desc = p.description + "." + (" Read-only." if p.read_only else "")
            rows.append(f"| `{p.name}` | {default} | {p.unit} | {p.limits()} | {p.applies} | "
                        f"{desc.replace('|', chr(92) + '|')} |")
        return "\n".join(rows) + "\n"
