"""Lifecycle node ``cbf_filter``: the fail-closed CBF-QP safety filter over DDS.

Wraps :class:`march_ros.filter.SafetyFilter` (all filtering logic lives there).

Topics (names are parameters):
  * subscribes ``value_grid`` (march_ros/ValueGrid; reliable, transient_local,
    depth 1: a grid published before this node started is still received),
    ``state`` (march_ros/State), ``nominal_command`` (march_ros/Control);
  * publishes ``safe_command`` (march_ros/Control; header.stamp copied from the
    state used, so stamp-to-receipt is the end-to-end latency),
    ``filter_status`` (march_ros/FilterStatus, one per filtered command) and
    ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, every
    ``diagnostics_period`` s, with the fault counters).

Standard messages (for a ground robot, Nav2-style names): with
``state_message: odometry`` the state comes from nav_msgs/Odometry on
``odom_topic`` (``state_fields`` names the field of each state axis, e.g.
``[position.x, position.y, yaw]``, the heading from the quaternion); with
``command_message: twist`` (or ``twist_stamped``) the nominal arrives as
geometry_msgs/Twist (TwistStamped) on ``cmd_vel_in_topic`` and the filtered
command leaves on ``cmd_vel_out_topic`` (``control_fields`` names the Twist
field of each control entry, e.g. ``[linear.x, angular.z]``; the other fields
are 0; a TwistStamped carries the state's stamp and the odometry's
``child_frame_id``). The defaults keep march_ros/State and Control. With
``kernel_slice_topic`` set, the kernel slice of the grid at the current heading
(3-D grids with one periodic axis) is published every ``kernel_slice_period`` s
as nav_msgs/OccupancyGrid (0 = inside the kernel, 100 = outside; latched), in
frame ``kernel_slice_frame``.

Publishing trigger (``trigger``): ``nominal`` = once per nominal command (with
the latest state) and, for a state whose nominal is missing or older than
``nominal_timeout``, once per state; ``state`` = once per state (with the
latest nominal); ``timer`` = at ``rate`` Hz. So with every trigger each state
is answered even when the nominal controller is dead. Missing inputs are faults
like any other: no state yet -> ``stale_state``, no nominal yet -> ``bad_input``,
a nominal received more than ``nominal_timeout`` s ago -> ``stale_nominal`` (the
fallback command is filtered through the QP in its place; the stale nominal is
never published); the fallback is published either way (fail-closed).
FilterStatus.reason is one of ``inactive`` (nominal passed unchanged), ``ok``
(QP changed it) or a fault: ``no_grid``, ``bad_input``, ``stale_state``,
``stale_nominal``, ``state_outside_grid``, ``qp_infeasible``, ``qp_failed``;
``state_age`` is -1 when no state was received.

Parameters (all validated in on_configure; an invalid one makes configure fail
with an error naming the parameter and the fix; the node stays alive in
``unconfigured`` and can be fixed with set_parameters + change_state configure):
system, system_params_json, gamma, R_diag, state_timeout, nominal_timeout, fallback_command,
fallback_mode, margin, hold_time, backend, lookahead_horizon, lookahead_segments,
lookahead_dt, trigger, rate, value_grid_topic, state_topic, nominal_topic,
command_topic, status_topic, state_message, odom_topic, state_fields, command_message,
cmd_vel_in_topic, cmd_vel_out_topic, control_fields, kernel_slice_topic, kernel_slice_frame,
kernel_slice_period, diagnostics_period, grid_file, autostart, executor. Runtime changes are checked one parameter at a time and a
bad value is refused with the reason; ``gamma``, ``state_timeout``, ``nominal_timeout``,
``margin`` and ``hold_time`` apply at once, the others at the next configure.

Nothing that arrives on a topic can crash the node: a broken grid message is
rejected with a logged error and the last good grid stays in use; bad states
or commands give a ``bad_input`` fallback.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from march_ros.filter import FAULT_REASONS, FilterConfig, SafetyFilter
from march_ros.msg import Control, FilterStatus, State
from march_ros.nodes.executors import make_executor
from march_ros.nodes.grid_receiver import read_handover
from march_ros.nodes.kernel_slice import KernelSlicePublisher
from march_ros.nodes.params import check_node_parameters
from march_ros.nodes.standard_messages import (CONTROL_FIELDS, STATE_FIELDS, UNICYCLE_CONTROL_FIELDS,
                                               UNICYCLE_STATE_FIELDS, control_to_twist, odometry_to_state,
                                               parse_fields, twist_to_control)
from march_ros.value_grid import ValueGrid

__all__ = ["FilterNode", "GridReceiver", "main", "PARAMETERS", "parse_parameters", "check_mappings"]

#: name -> (default, description). None = not set (dynamic typing).
PARAMETERS = {
    "system": ("cruise", "system the filter protects (grids of another system are refused)"),
    "system_params_json": ("{}", "parameters of that system as a JSON object (control bounds before a grid)"),
    "gamma": (1.0, "class-K gain of the CBF constraint gradV.(f+gu) >= -gamma (V - margin), 1/s, >= 0"),
    "R_diag": (None, "diagonal of the QP cost weight, one entry > 0 per control; unset = identity"),
    "state_timeout": (0.5, "a state older than this many seconds is stale -> fallback"),
    "nominal_timeout": (0.1, "a nominal command received more than this many seconds ago is stale -> the "
                             "fallback command, filtered (never the stale nominal); > 0"),
    "fallback_command": (None, "blind fallback control (no grid yet / no gradient); unset = bounds midpoint"),
    "fallback_mode": ("safest", "'safest' = bang-bang argmax gradV.g u from the grid, 'command' = fallback_command"),
    "margin": (0.0, "CBF offset: keep V - margin >= 0"),
    "hold_time": (0.03, "longest time one command stays applied (plant period + worst loop latency), seconds, "
                        "0..1; > 0 checks every command over that hold on the grid's model (sampled-data "
                        "condition, docs/filter.md); 0 = continuous-time constraint only"),
    "backend": ("osqp_cached", "QP path: 'osqp_cached' (one OSQP object per grid) or 'qpsolvers'"),
    "lookahead_horizon": (0.6, "seconds predicted by the fallback planner (best bang-bang sequence by "
                               "min(l, V(T))) when the QP is infeasible/failed or the state stale/outside; "
                               "0 = one-step bang-bang argmax gradV.g u"),
    "lookahead_segments": (3, "constant pieces of the fallback planner's bang-bang sequences, 1..4"),
    "lookahead_dt": (0.1, "largest integration step of the fallback planner's prediction, seconds, > 0"),
    "trigger": ("nominal", "publish on each 'nominal' command, each 'state', or on a 'timer' at rate Hz"),
    "rate": (100.0, "publishing rate in Hz when trigger is 'timer'"),
    "value_grid_topic": ("value_grid", "topic of the refined value grid (latched)"),
    "state_topic": ("state", "topic of the measured state"),
    "nominal_topic": ("nominal_command", "topic of the nominal (unsafe) command"),
    "command_topic": ("safe_command", "topic the filtered command is published on"),
    "status_topic": ("filter_status", "topic of the per-command FilterStatus"),
    "state_message": ("state", "state input: 'state' (march_ros/State on state_topic) or 'odometry' "
                               "(nav_msgs/Odometry on odom_topic, mapped by state_fields)"),
    "odom_topic": ("odom", "nav_msgs/Odometry input topic (state_message odometry)"),
    "state_fields": (list(UNICYCLE_STATE_FIELDS), "Odometry field of each state axis (state_message odometry): "
                                                 + ", ".join(STATE_FIELDS)),
    "command_message": ("control", "nominal in / filtered command out: 'control' (march_ros/Control on "
                                   "nominal_topic / command_topic), 'twist' or 'twist_stamped' "
                                   "(geometry_msgs on cmd_vel_in_topic / cmd_vel_out_topic)"),
    "cmd_vel_in_topic": ("cmd_vel_nominal", "nominal Twist input topic (command_message twist*)"),
    "cmd_vel_out_topic": ("cmd_vel", "filtered Twist output topic (command_message twist*)"),
    "control_fields": (list(UNICYCLE_CONTROL_FIELDS), "Twist field of each control entry (command_message "
                                                     "twist*): " + ", ".join(CONTROL_FIELDS)),
    "kernel_slice_topic": ("", "nav_msgs/OccupancyGrid of the kernel slice at the current heading, latched "
                               "('' = not published)"),
    "kernel_slice_frame": ("odom", "header.frame_id of the kernel slice (the frame of the state's x, y)"),
    "kernel_slice_period": (1.0, "seconds between kernel slice messages (> 0)"),
    "diagnostics_period": (1.0, "seconds between /diagnostics messages"),
    "grid_file": ("", "optional .npz value-grid file loaded at configure (a published grid replaces it)"),
    "autostart": (True, "configure and activate right after start"),
    "executor": ("single", "'single' (SingleThreadedExecutor), 'multi' (MultiThreadedExecutor) or 'events' "
                           "(rclpy.experimental.EventsExecutor) for the command path; grids always arrive on "
                           "a participant and thread of their own"),
}
TRIGGERS = ("nominal", "state", "timer")
STATE_MESSAGES = ("state", "odometry")
COMMAND_MESSAGES = ("control", "twist", "twist_stamped")


def _num(name, value, lo=None, lo_open=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"parameter {name}: must be a finite number, got {value!r}")
    value = float(value)
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ValueError(f"parameter {name}: must be {'>' if lo_open else '>='} {lo}, got {value}")
    return value


def _int(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or float(value) != int(value):
        raise ValueError(f"parameter {name}: must be an integer, got {value!r}")
    return int(value)


def _str(name, value, choices=None):
    if not isinstance(value, str):
        raise ValueError(f"parameter {name}: must be a string, got {value!r}")
    if choices is not None and value not in choices:
        raise ValueError(f"parameter {name}: must be one of {list(choices)}, got {value!r}")
    return value


def _vec(name, value):
    if value is None:
        return None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name}: must be a list of numbers, e.g. [0.0], got {value!r}") from None
    if not out:
        return None
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"parameter {name}: entries must be finite, got {list(out)}")
    return out


def parse_parameters(values: dict):
    """Validate raw parameter values -> (FilterConfig, node settings dict). ValueError names the parameter."""

    s = {}
    s["trigger"] = _str("trigger", values["trigger"], TRIGGERS)
    s["rate"] = _num("rate", values["rate"], 0.0, lo_open=True)
    for key in ("value_grid_topic", "state_topic", "nominal_topic", "command_topic", "status_topic",
                "odom_topic", "cmd_vel_in_topic", "cmd_vel_out_topic"):
        s[key] = _str(key, values[key])
        if not s[key]:
            raise ValueError(f"parameter {key}: must not be empty")
    s["state_message"] = _str("state_message", values["state_message"], STATE_MESSAGES)
    s["command_message"] = _str("command_message", values["command_message"], COMMAND_MESSAGES)
    s["state_fields"] = parse_fields(values["state_fields"], "state_fields", STATE_FIELDS)
    s["control_fields"] = parse_fields(values["control_fields"], "control_fields", CONTROL_FIELDS)
    s["kernel_slice_topic"] = _str("kernel_slice_topic", values["kernel_slice_topic"])
    s["kernel_slice_frame"] = _str("kernel_slice_frame", values["kernel_slice_frame"])
    s["kernel_slice_period"] = _num("kernel_slice_period", values["kernel_slice_period"], 0.0, lo_open=True)
    s["diagnostics_period"] = _num("diagnostics_period", values["diagnostics_period"], 0.0, lo_open=True)
    s["grid_file"] = _str("grid_file", values["grid_file"])
    system = _str("system", values["system"])
    try:
        params = json.loads(_str("system_params_json", values["system_params_json"]) or "{}")
    except json.JSONDecodeError as exc:
        raise ValueError(f"parameter system_params_json: not valid JSON ({exc}); "
                         'give an object like {"mass": 1650.0}') from None
    if not isinstance(params, dict):
        raise ValueError("parameter system_params_json: must be a JSON object like {\"mass\": 1650.0}")
    cfg = FilterConfig(
        gamma=_num("gamma", values["gamma"], 0.0),
        R_diag=_vec("R_diag", values["R_diag"]),
        state_timeout=_num("state_timeout", values["state_timeout"], 0.0, lo_open=True),
        nominal_timeout=_num("nominal_timeout", values["nominal_timeout"], 0.0, lo_open=True),
        fallback_command=_vec("fallback_command", values["fallback_command"]),
        fallback_mode=_str("fallback_mode", values["fallback_mode"]),
        margin=_num("margin", values["margin"]),
        hold_time=_num("hold_time", values["hold_time"], 0.0),
        backend=_str("backend", values["backend"]),
        lookahead_horizon=_num("lookahead_horizon", values["lookahead_horizon"], 0.0),
        lookahead_segments=_int("lookahead_segments", values["lookahead_segments"]),
        lookahead_dt=_num("lookahead_dt", values["lookahead_dt"], 0.0, lo_open=True),
        system=system or None,
        system_params=params,
    )
    try:
        cfg.validate()
    except ValueError as exc:
        raise ValueError(f"parameter {exc}") from None
    return cfg, s


def check_mappings(cfg, s) -> None:
    """The field mappings have one field per state axis / control entry of the system (ValueError names
    the parameter); checked at configure, where the whole parameter set is known."""
    if not cfg.system:
        return
    from march_ros.systems import make_system

    try:
        dyn = make_system(cfg.system, cfg.system_params)
    except Exception:  # a bad system is reported where the filter builds it
        return
    if s["state_message"] == "odometry" and len(s["state_fields"]) != dyn.state_dim:
        raise ValueError(f"parameter state_fields: system {cfg.system} has {dyn.state_dim} state axes "
                         f"{list(dyn.axis_names)}, got {len(s['state_fields'])} fields {list(s['state_fields'])}")
    if s["command_message"] != "control" and len(s["control_fields"]) != dyn.control_dim:
        raise ValueError(f"parameter control_fields: system {cfg.system} has {dyn.control_dim} controls, got "
                         f"{len(s['control_fields'])} fields {list(s['control_fields'])}")


def _spawn_grid_receiver():
    """Start the grid receiver child first, so its start-up overlaps this process' imports."""
    import subprocess

    return subprocess.Popen([sys.executable, "-m", "march_ros.nodes.grid_receiver",
                             f"cbf_filter_grid_rx_{os.getpid()}", "/"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)


class GridReceiver:
    """Grids arrive through a child process (:mod:`march_ros.nodes.grid_receiver`): it takes the
    ValueGrid off DDS (which holds the GIL of its own process for the whole deserialisation)
    and hands each one over as files; a thread of this process reads them and calls
    ``callback(value_grid, None)``, or ``callback(None, error_text)`` for a broken message."""

    def __init__(self, proc, logger):
        import threading

        self.logger = logger
        self.callback = None
        self.proc = proc
        self.thread = threading.Thread(target=self._read, name="grid_rx", daemon=True)
        self.thread.start()

    def _read(self):
        for line in self.proc.stdout:
            kind, _, arg = line.rstrip("\n").partition(" ")
            cb = self.callback
            if kind == "GRID":
                err = None
                try:
                    vg = read_handover(arg)
                except Exception as exc:
                    vg, err = None, f"ValueGrid: hand-over files unreadable ({type(exc).__name__}: {exc})"
                if cb is not None:
                    cb(vg, err)
            elif kind == "ERROR" and cb is not None:
                cb(None, arg)
        if self.proc.poll() is not None and self.proc.returncode not in (0, None, -2, -15):
            self.logger.error(f"grid receiver exited with {self.proc.returncode}: no new grids are received")

    def _send(self, line):
        try:
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            self.logger.error("grid receiver is not running: no new grids are received")

    def subscribe(self, topic, callback):
        self.callback = callback
        self._send(f"SUB {topic}")

    def unsubscribe(self):
        self.callback = None
        self._send("UNSUB")

    def close(self):
        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=5)
        except Exception:
            self.proc.kill()

class FilterNode(LifecycleNode):
    """The ``cbf_filter`` lifecycle node (see module docstring)."""

    def __init__(self, grid_receiver_proc=None):
        """``grid_receiver_proc``: a started grid receiver child (:func:`_spawn_grid_receiver`); None starts one."""
        super().__init__("cbf_filter")
        for name, (default, desc) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=desc, dynamic_typing=True))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._cmd_group = MutuallyExclusiveCallbackGroup()    # states, nominals, timers
        # /diagnostics from construction on, with a plain publisher: a failed configure is visible
        self._configure_error = ""
        self._diag_faults = 0       # fault total at the last /diagnostics message
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._diag_timer = self.create_timer(PARAMETERS["diagnostics_period"][0], self._publish_diagnostics,
                                             callback_group=self._cmd_group)
        self._grid_rx = GridReceiver(grid_receiver_proc if grid_receiver_proc is not None
                                     else _spawn_grid_receiver(), self.get_logger())
        self.filter: SafetyFilter | None = None
        self.settings: dict = {}
        self._entities = []
        self._loop_timers = []      # the rate timer (rclpy's Node keeps its own self._timers)
        self._active = False
        self._state = None          # (x list, stamp msg, stamp seconds)
        self._nominal = None        # (list of floats, receipt time in seconds of the node clock)
        self._child_frame = ""      # child_frame_id of the last odometry (frame of a TwistStamped out)
        self._slice_pub = None
        self.get_logger().info("cbf_filter created (unconfigured)")

    # ---------------------------------------------------- parameters
    def _values(self) -> dict:
        return {name: self.get_parameter(name).value for name in PARAMETERS}

    def _on_set_parameters(self, params):
        """Check each changed parameter on its own (against the defaults of the others, so two bad
        values can be fixed one at a time); gamma/state_timeout/nominal_timeout/margin/hold_time apply at once, the rest at
        the next configure (which validates the whole set)."""
        for p in params:
            if p.name not in PARAMETERS:
                continue
            values = {k: d for k, (d, _) in PARAMETERS.items()}
            values[p.name] = p.value
            try:
                parse_parameters(values)
            except ValueError as exc:
                self.get_logger().error(f"refused parameter change: {exc}")
                return SetParametersResult(successful=False, reason=str(exc))
        if self.filter is not None:
            for p in params:
                if p.name in ("gamma", "state_timeout", "nominal_timeout", "margin", "hold_time"):
                    setattr(self.filter.config, p.name, float(p.value))
        return SetParametersResult(successful=True)

    # ---------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """unconfigured -> inactive: validate parameters, build the SafetyFilter, optionally load
        ``grid_file``, create subscriptions (the latched grid arrives already while inactive) and
        the lifecycle publishers. Any invalid parameter: log the error, return FAILURE (stays
        unconfigured, alive)."""
        try:
            problems = check_node_parameters(self, PARAMETERS)
            if problems:
                raise ValueError("; ".join(problems) + f"; known parameters: {sorted(PARAMETERS)}")
            cfg, s = parse_parameters(self._values())
            check_mappings(cfg, s)
            flt = SafetyFilter(cfg)
            if s["grid_file"]:
                try:
                    summary = flt.set_grid(ValueGrid.load(s["grid_file"]))
                except (OSError, ValueError) as exc:
                    raise ValueError(f"parameter grid_file: {exc}") from None
                self.get_logger().info(f"loaded grid file {s['grid_file']}: {summary}")
        except ValueError as exc:
            self._configure_error = str(exc)
            self.get_logger().error(f"configure failed: {exc}. Fix it (-p / params file, or "
                                    f"set_parameters) and trigger configure of /{self.get_name()} again")
            self._publish_diagnostics()
            return TransitionCallbackReturn.FAILURE
        self._configure_error = ""
        if self._diag_timer.timer_period_ns != int(s["diagnostics_period"] * 1e9):
            self.destroy_timer(self._diag_timer)
            self._diag_timer = self.create_timer(s["diagnostics_period"], self._publish_diagnostics,
                                                 callback_group=self._cmd_group)
        self.filter, self.settings = flt, s
        self._state = None
        self._nominal = None
        cmd_type = {"control": Control, "twist": Twist, "twist_stamped": TwistStamped}[s["command_message"]]
        cmd_topic = s["command_topic"] if s["command_message"] == "control" else s["cmd_vel_out_topic"]
        self._cmd_type = cmd_type
        self.pub_cmd = self.create_lifecycle_publisher(cmd_type, cmd_topic, 10)
        self.pub_status = self.create_lifecycle_publisher(FilterStatus, s["status_topic"], 10)
        # grids arrive on a participant and thread of their own (see GridReceiver): a large
        # grid is received, decoded and validated off the command path
        self._grid_rx.subscribe(self.resolve_topic_name(s["value_grid_topic"]), self._on_grid)
        if s["state_message"] == "odometry":
            state_sub = self.create_subscription(Odometry, s["odom_topic"], self._on_odom, 10,
                                                 callback_group=self._cmd_group)
        else:
            state_sub = self.create_subscription(State, s["state_topic"], self._on_state, 10,
                                                 callback_group=self._cmd_group)
        if s["command_message"] == "control":
            nominal_sub = self.create_subscription(Control, s["nominal_topic"], self._on_nominal, 10,
                                                   callback_group=self._cmd_group)
        else:
            nominal_sub = self.create_subscription(cmd_type, s["cmd_vel_in_topic"], self._on_twist, 10,
                                                   callback_group=self._cmd_group)
        self._entities = [state_sub, nominal_sub]
        if s["kernel_slice_topic"]:
            self._slice_pub = KernelSlicePublisher(self, s["kernel_slice_topic"], s["kernel_slice_frame"],
                                                   min_heading_change=0.0)
        self.get_logger().info(
            f"configured: system={cfg.system} gamma={cfg.gamma} margin={cfg.margin} hold_time={cfg.hold_time} "
            f"state_timeout={cfg.state_timeout} trigger={s['trigger']} fallback={flt.blind_fallback.tolist()} mode={cfg.fallback_mode} "
            f"backend={cfg.backend} lookahead={cfg.lookahead_horizon} s/{cfg.lookahead_segments} pieces; "
            f"state={self._in_desc(s)} commands={self._cmd_desc(s)}")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """inactive -> active: enable the publishers, start the diagnostics (and rate) timers;
        from now on every trigger publishes a command (the fallback if there is no grid yet)."""
        ret = super().on_activate(state)
        self._active = True
        if self.settings["trigger"] == "timer":
            self._loop_timers.append(self.create_timer(1.0 / self.settings["rate"], self._step,
                                                  callback_group=self._cmd_group))
        if self._slice_pub is not None:
            self._loop_timers.append(self.create_timer(self.settings["kernel_slice_period"],
                                                       self._publish_slice, callback_group=self._cmd_group))
        self.get_logger().info(f"activated: filtering {self._cmd_desc(self.settings)}")
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """active -> inactive: stop publishing (timers cancelled); grid and counters are kept."""
        self._active = False
        self._destroy_timers()
        self.get_logger().info("deactivated: no commands are published")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """inactive -> unconfigured: drop subscriptions, publishers, the filter and its grid."""
        self._teardown()
        self.get_logger().info("cleaned up")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """any -> finalized: stop publishing and release everything."""
        self._active = False
        self._teardown()
        self.get_logger().info("shut down")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Error in a transition: stop publishing, release everything, go to unconfigured."""
        self._active = False
        self._teardown()
        self.get_logger().error("error during a transition; cleaned up to unconfigured")
        return TransitionCallbackReturn.SUCCESS

    @staticmethod
    def _in_desc(s):
        if s["state_message"] == "odometry":
            return f"nav_msgs/Odometry on {s['odom_topic']} as {list(s['state_fields'])}"
        return f"march_ros/State on {s['state_topic']}"

    @staticmethod
    def _cmd_desc(s):
        if s["command_message"] == "control":
            return f"{s['nominal_topic']} -> {s['command_topic']} (march_ros/Control)"
        kind = "TwistStamped" if s["command_message"] == "twist_stamped" else "Twist"
        return (f"{s['cmd_vel_in_topic']} -> {s['cmd_vel_out_topic']} (geometry_msgs/{kind} as "
                f"{list(s['control_fields'])})")

    def _destroy_timers(self):
        for t in self._loop_timers:
            self.destroy_timer(t)
        self._loop_timers = []

    def _teardown(self):
        self._destroy_timers()
        self._grid_rx.unsubscribe()
        for sub in self._entities:
            self.destroy_subscription(sub)
        self._entities = []
        for name in ("pub_cmd", "pub_status"):
            pub = getattr(self, name, None)
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
                setattr(self, name, None)
        if self._slice_pub is not None:
            self.destroy_publisher(self._slice_pub.pub)
            self._slice_pub = None
        self.filter = None

    # ---------------------------------------------------- callbacks
    def _on_grid(self, vg, error):
        """A grid from the receiver (its thread, never the command path): validate, swap in."""
        flt = self.filter
        if flt is None:
            return
        old = flt.problem_hash or "none"
        if vg is None:  # the message did not decode (error names the field)
            flt.grid_rejections += 1
            self.get_logger().error(f"rejected ValueGrid message: {error}; keeping the last good grid "
                                    f"(problem_hash {old})")
            return
        try:
            # the receiver recomputed the certificate from the values (off this process's GIL)
            verdict = vg.meta.pop("receiver_certificate", None)
            summary = flt.set_grid(vg, verified=verdict)
        except ValueError as exc:
            self.get_logger().error(f"rejected ValueGrid message: {exc}; keeping the last good grid "
                                    f"(problem_hash {old})")
            return
        if isinstance(verdict, dict) and "evaluated" in verdict:
            summary += (f" (certificate recomputed: {verdict['evaluated']} of {verdict.get('checked_cells')} "
                        "cells evaluated, the rest unchanged since the last grid certified)")
        self.get_logger().info(f"accepted ValueGrid: {summary}")

    def _on_state(self, msg):
        self._take_state(list(msg.x), msg.header.stamp)

    def _on_odom(self, msg):
        try:
            x = odometry_to_state(msg, self.settings["state_fields"])
        except (ValueError, AttributeError):  # e.g. a zero quaternion: a bad_input fault
            x = [math.nan] * len(self.settings["state_fields"])
        self._child_frame = msg.child_frame_id
        self._take_state(x, msg.header.stamp)

    def _on_twist(self, msg):
        self._take_nominal(twist_to_control(msg, self.settings["control_fields"]))

    def _take_state(self, x, st):
        self._state = (x, st, st.sec + 1e-9 * st.nanosec)
        trigger = self.settings.get("trigger")
        if trigger == "state":
            self._step()
        elif trigger == "nominal" and self.filter is not None:
            # the filter always answers: a state whose nominal is missing or older than
            # nominal_timeout gets the fallback now instead of waiting for a nominal that may never come
            nom = self._nominal
            now_s = self.get_clock().now().nanoseconds * 1e-9
            if nom is None or now_s - nom[1] > self.filter.config.nominal_timeout:
                self._step()

    def _on_nominal(self, msg):
        self._take_nominal(list(msg.u))

    def _take_nominal(self, u):
        self._nominal = (u, self.get_clock().now().nanoseconds * 1e-9)
        if self.settings.get("trigger") == "nominal":
            self._step()

    def _step(self):
        flt = self.filter
        if not self._active or flt is None:
            return
        try:
            self._step_inner(flt)
        except Exception as exc:  # never let a bad message kill the node
            self.get_logger().error(f"filter step failed: {type(exc).__name__}: {exc}",
                                    throttle_duration_sec=5.0)

    def _step_inner(self, flt):
        now = self.get_clock().now()
        now_s = now.nanoseconds * 1e-9
        st = self._state
        if st is None:
            x, stamp, age = None, now.to_msg(), math.inf
        else:
            x, stamp, age = st[0], st[1], now_s - st[2]
        nom = self._nominal
        u_nom, nominal_age = (None, math.inf) if nom is None else (nom[0], now_s - nom[1])
        d = flt.filter(x, u_nom, age, nominal_age)
        u_out = [float(v) for v in d.u_safe]
        if self._cmd_type is Control:
            cmd = Control()
            cmd.header.stamp = stamp
            cmd.u = u_out
        else:
            cmd = control_to_twist(u_out, self._cmd_type(), self.settings["control_fields"])
            if self._cmd_type is TwistStamped:
                cmd.header.stamp = stamp
                cmd.header.frame_id = self._child_frame
        # an unchecked blind fallback (no grid / no usable state) is published only when the user
        # configured fallback_command; else nothing is, and the plant's watchdog acts
        withheld = not d.checked and flt.config.fallback_command is None
        if not withheld:
            self.pub_cmd.publish(cmd)
        s = FilterStatus()
        s.header.stamp = now.to_msg()
        s.intervened = bool(d.intervened)
        s.fallback = bool(d.fallback)
        s.reason = d.reason
        s.value = float(d.value)
        s.constraint_slack = float(d.constraint_slack)
        s.qp_status = d.qp_status
        s.compute_time = float(d.compute_time)
        s.u_nominal = [float(v) for v in d.u_nominal]
        s.u_safe = [] if withheld else u_out
        s.interventions = flt.interventions
        s.fallbacks = flt.fallbacks
        s.fault_names = list(FAULT_REASONS) + ["grid_rejected"]
        s.fault_counts = [int(flt.fault_counts[r]) for r in FAULT_REASONS] + [int(flt.grid_rejections)]
        s.problem_hash = flt.problem_hash
        s.state_age = float(age) if math.isfinite(age) else -1.0
        self.pub_status.publish(s)
        if d.log:  # after publishing: logging can never delay or block the command
            text = d.log
            if withheld:
                text = text.replace("publishing fallback", "NOT publishing the blind fallback (no "
                                    "fallback_command configured: the plant's watchdog acts)")
            if d.log_level == "warn":
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)

    def _publish_slice(self):
        """The kernel slice at the current heading (3-D grid, one periodic axis; off the hot path)."""
        flt, st, pub = self.filter, self._state, self._slice_pub
        act = getattr(flt, "_active", None) if flt is not None else None
        if pub is None or act is None or st is None:
            return
        g = act.vg.grid
        per = [d for d in range(g.ndim) if g.periodic[d]]
        if g.ndim != 3 or len(per) != 1 or len(st[0]) != 3 or not math.isfinite(st[0][per[0]]):
            return
        plane = tuple(d for d in range(3) if d != per[0])
        try:
            pub.publish(act.vg, float(st[0][per[0]]), heading_axis=per[0], plane_axes=plane)
        except ValueError as exc:
            self.get_logger().warning(f"kernel slice not published: {exc}", throttle_duration_sec=30.0)

    def _publish_diagnostics(self):
        """ERROR: configure failed (the message says what to fix) or no grid; WARN: a fault in the
        last period or a fault episode still open; OK otherwise (it returns to OK when faults clear).
        Published in every lifecycle state."""
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        st = DiagnosticStatus()
        st.name = "march_ros: cbf_filter"
        flt = self.filter
        if flt is None:
            st.hardware_id = str(self.get_parameter("system").value)
            if self._configure_error:
                st.level = DiagnosticStatus.ERROR
                st.message = (f"configure failed: {self._configure_error}; fix it and configure again "
                              "(no commands are published)")
            else:
                st.level, st.message = DiagnosticStatus.WARN, "unconfigured: no commands are published"
        else:
            st.hardware_id = flt.config.system or ""
            faults = sum(flt.fault_counts.values()) + flt.grid_rejections
            recent = faults - self._diag_faults
            self._diag_faults = faults
            if not self._active:
                st.level, st.message = DiagnosticStatus.WARN, "inactive: no commands are published"
            elif not flt.has_grid:
                st.level = DiagnosticStatus.ERROR
                st.message = ("no value grid: publishing fallback_command" if flt.config.fallback_command
                              is not None else "no value grid: no command is published (the plant's "
                              "watchdog acts)")
            elif recent or flt.episode_open:
                st.level = DiagnosticStatus.WARN
                st.message = (f"{recent} fault(s) in the last period ({faults} in total); open: "
                              f"{', '.join(flt.open_faults) or '-'}")
            else:
                st.level, st.message = DiagnosticStatus.OK, f"filtering ({faults} fault(s) in total, none now)"
            st.values = [KeyValue(key=k, value=str(v)) for k, v in flt.counters().items()]
            st.values.append(KeyValue(key="problem_hash", value=flt.problem_hash))
        arr.status = [st]
        self.pub_diag.publish(arr)


def main(argv: list[str] | None = None) -> int:
    """Run the ``cbf_filter`` node (``ros2 run march_ros filter_node``); returns the exit code."""
    grid_rx_proc = _spawn_grid_receiver()  # first: its start-up overlaps rclpy.init
    rclpy.init(args=sys.argv if argv is None else argv)
    node = FilterNode(grid_rx_proc)
    if node.get_parameter("autostart").value is True:
        if node.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            node.trigger_activate()
        else:
            node.get_logger().error("autostart: configure failed (see above); staying unconfigured. Fix the "
                                    "parameter and call /cbf_filter/change_state configure")
    executor = make_executor(node.get_parameter("executor").value, node)
    executor.add_node(node)
    print(f"FILTER_NODE_READY {time.time():.3f}", flush=True)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            executor.shutdown()
        except Exception:
            pass
        node._grid_rx.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
