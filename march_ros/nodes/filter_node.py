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

Parameters: :data:`SCHEMA` (documented in config/cbf_filter.yaml and docs/nodes.md,
both written from it). All are validated in on_configure; an invalid one makes
configure fail with an error naming the parameter and the fix, and the node
stays alive in ``unconfigured`` (fix it with set_parameters + change_state
configure). Runtime changes are checked one parameter at a time and a bad value
is refused with the reason; ``gamma``, ``state_timeout``, ``nominal_timeout``,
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

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from march_ros.filter import FAULT_REASONS, FilterConfig, SafetyFilter
from march_ros.msg import Control, FilterStatus, State
from march_ros.nodes.executors import run_node
from march_ros.nodes.grid_receiver import read_handover
from march_ros.nodes.kernel_slice import KernelSlicePublisher
from march_ros.nodes.parameter_schema import EXECUTOR, Parameter, ParameterSchema
from march_ros.nodes.params import check_node_parameters
from march_ros.nodes.standard_messages import (CONTROL_FIELDS, STATE_FIELDS, UNICYCLE_CONTROL_FIELDS,
                                               UNICYCLE_STATE_FIELDS, control_to_twist, field_problem,
                                               odometry_to_state, twist_to_control)
from march_ros.value_grid import ValueGrid

__all__ = ["FilterNode", "GridReceiver", "main", "SCHEMA", "parse_parameters", "check_mappings"]

TRIGGERS = ("nominal", "state", "timer")
STATE_MESSAGES = ("state", "odometry")
COMMAND_MESSAGES = ("control", "twist", "twist_stamped")


def _json_object(text: str) -> None:
    try:
        params = json.loads(text or "{}")
    except json.JSONDecodeError as exc:
        raise ValueError(f'not valid JSON ({exc}); give an object like {{"mass": 1650.0}}') from None
    if not isinstance(params, dict):
        raise ValueError('must be a JSON object like {"mass": 1650.0}')


def _fields(known):
    def check(value):
        problem = field_problem(value, known)
        if problem:
            raise ValueError(problem)
    return check


_TOPIC = dict(nonempty=True, applies="at configure")
#: the parameters of the ``cbf_filter`` node, in the order of config/cbf_filter.yaml
SCHEMA = ParameterSchema("cbf_filter", [
    Parameter("system", "cruise", "System the filter protects; a grid of another system is refused; empty = "
              "the system of the first grid received", applies="at configure"),
    Parameter("system_params_json", "{}", "Parameters of that system as a JSON object (they give the control "
              "bounds before any grid arrives)", check=_json_object, applies="at configure"),
    Parameter("disturbance_lo", None, "Lower corner of the plant's disturbance box, one entry per disturbance "
              "input; unset (with disturbance_hi) = the box the system declares. A grid refined for a box that "
              "does not contain it is refused", kind="float_list", example=[-0.25], applies="at configure"),
    Parameter("disturbance_hi", None, "Upper corner of the plant's disturbance box (see disturbance_lo)",
              kind="float_list", example=[0.25], applies="at configure"),
    Parameter("gamma", 1.0, "Class-K gain of the CBF constraint gradV.(f + g u) >= -gamma (V - margin)",
              unit="1/s", minimum=0.0, applies="at once"),
    Parameter("R_diag", None, "Diagonal of the QP cost weight, one entry per control; unset = identity",
              kind="float_list", exclusive_minimum=0.0, example=[1.0], applies="at configure"),
    Parameter("state_timeout", 0.5, "A state older than this is stale: the fallback is published (fail-closed)",
              unit="s", exclusive_minimum=0.0, applies="at once"),
    Parameter("nominal_timeout", 0.1, "A nominal command received longer ago than this is stale: the fallback "
              "command is filtered in its place (the stale nominal is never published)", unit="s",
              exclusive_minimum=0.0, applies="at once"),
    Parameter("fallback_command", None, "Blind fallback control (no grid yet, no gradient); unset = the "
              "midpoint of the control bounds", kind="float_list", example=[0.0], applies="at configure"),
    Parameter("fallback_mode", "safest", "safest = the lookahead planner of docs/filter.md (one-step bang-bang "
              "if lookahead_horizon is 0); command = fallback_command", choices=("safest", "command"),
              applies="at configure"),
    Parameter("margin", 0.0, "CBF offset: keep V - margin >= 0 (a negative margin would let the state leave the "
              "certified kernel)", unit="value units", minimum=0.0, applies="at once"),
    Parameter("hold_time", 0.23, "Longest time one command can drive the plant from the state it was computed "
              "from: the plant's command timeout (how long it keeps the last command when no new one comes) plus "
              "its period plus the worst loop latency; the default fits the shipped cruise and quadcopter plants "
              "(command_timeout 0.2 s at 100 Hz). Above 0, every command is checked over that hold on the grid's "
              "model (the sampled-data condition of docs/filter.md); 0 = the continuous-time constraint only. A "
              "hold shorter than the plant's is enough only while the loop never stalls", unit="s", minimum=0.0,
              maximum=1.0, applies="at once"),
    Parameter("predict_state", True, "Carry a state measured state_age > 0 s ago to the present on the grid's "
              "model with the commands this filter published since, before filtering (a state that arrives late "
              "is not what the plant is in now). Where those are not all known (before the first, a command "
              "older than hold_time, nothing published) the measured state is used; false = always the "
              "measured state",
              applies="at configure"),
    Parameter("lookahead_horizon", 0.3, "Horizon of the fallback planner (the best bang-bang sequence by "
              "min(l, V(T))), used when the QP is infeasible or failed or the state is stale or outside; "
              "0 = one-step bang-bang argmax gradV.g u", unit="s", minimum=0.0, applies="at configure"),
    Parameter("lookahead_segments", 3, "Constant pieces of each planned bang-bang sequence", minimum=1,
              maximum=4, applies="at configure"),
    Parameter("lookahead_dt", 0.1, "Largest integration step of the planner's prediction; "
              "lookahead_horizon / lookahead_dt is at most 100 steps (the planner runs on the command path)", unit="s",
              exclusive_minimum=0.0, applies="at configure"),
    Parameter("trigger", "nominal", "Publish on each nominal command, on each state, or on a timer at rate",
              choices=TRIGGERS, applies="at configure"),
    Parameter("rate", 100.0, "Publishing rate when trigger is timer", unit="Hz", exclusive_minimum=0.0,
              applies="at configure"),
    Parameter("value_grid_topic", "value_grid", "Topic of the refined value grid (reliable, transient_local, "
              "depth 1)", **_TOPIC),
    Parameter("state_topic", "state", "march_ros/State input (state_message state)", **_TOPIC),
    Parameter("nominal_topic", "nominal_command", "march_ros/Control nominal input (command_message control)",
              **_TOPIC),
    Parameter("command_topic", "safe_command", "Filtered march_ros/Control output, stamp copied from the state "
              "(command_message control)", **_TOPIC),
    Parameter("status_topic", "filter_status", "march_ros/FilterStatus, one per command", **_TOPIC),
    Parameter("state_message", "state", "State input: state (march_ros/State on state_topic) or odometry "
              "(nav_msgs/Odometry on odom_topic, mapped by state_fields)", choices=STATE_MESSAGES,
              applies="at configure"),
    Parameter("odom_topic", "odom", "nav_msgs/Odometry input (state_message odometry)", **_TOPIC),
    Parameter("state_fields", list(UNICYCLE_STATE_FIELDS), "Odometry field of each state axis (state_message "
              "odometry): " + ", ".join(STATE_FIELDS), check=_fields(STATE_FIELDS), applies="at configure"),
    Parameter("command_message", "control", "Nominal in and command out: control (march_ros/Control on "
              "nominal_topic and command_topic), twist or twist_stamped (geometry_msgs on cmd_vel_in_topic and "
              "cmd_vel_out_topic)", choices=COMMAND_MESSAGES, applies="at configure"),
    Parameter("cmd_vel_in_topic", "cmd_vel_nominal", "Nominal Twist input (command_message twist, "
              "twist_stamped)", **_TOPIC),
    Parameter("cmd_vel_out_topic", "cmd_vel", "Filtered Twist output; fields not in control_fields are 0 "
              "(command_message twist, twist_stamped)", **_TOPIC),
    Parameter("control_fields", list(UNICYCLE_CONTROL_FIELDS), "Twist field of each control entry "
              "(command_message twist, twist_stamped): " + ", ".join(CONTROL_FIELDS),
              check=_fields(CONTROL_FIELDS), applies="at configure"),
    Parameter("kernel_slice_topic", "", "nav_msgs/OccupancyGrid of the kernel slice at the current heading "
              "(latched); empty = not published", applies="at configure"),
    Parameter("kernel_slice_frame", "odom", "header.frame_id of the kernel slice (the frame of the state's x, y)",
              applies="at configure"),
    Parameter("kernel_slice_period", 1.0, "Time between kernel slice messages", unit="s",
              exclusive_minimum=0.0, applies="at configure"),
    Parameter("diagnostics_period", 1.0, "Time between /diagnostics messages (fault counts)", unit="s",
              exclusive_minimum=0.0, applies="at configure"),
    Parameter("grid_file", "", "Optional .npz value-grid file loaded at configure; a published grid replaces it",
              applies="at configure"),
    Parameter("autostart", True, "main() configures and activates the node itself; false = wait for a "
              "lifecycle manager", read_only=True, applies="at start"),
    EXECUTOR,
], params_file="config/cbf_filter.yaml", notes="""
    Use: ros2 run march_ros filter_node --ros-args --params-file config/cbf_filter.yaml

    Every value is the node's default. A bad value makes configure fail with a log naming the parameter
    and the fix (the node stays up, unconfigured); a bad `ros2 param set` is refused with the reason.
    The filter's behaviour on faults is in docs/faults.md.
""", retired={"backend": "the filter always solves its QP with one cached OSQP object per grid (and the exact "
                        "minimiser when an OSQP answer does not verify); delete the line"})


def parse_parameters(values: dict, whole_set: bool = False):
    """Validate raw parameter values -> (FilterConfig, node settings dict). ValueError names the parameter.
    ``whole_set``: also check the field mappings against the system (:func:`check_mappings`)."""
    v = SCHEMA.validate(values)
    s = {key: v[key] for key in (
        "trigger", "rate", "value_grid_topic", "state_topic", "nominal_topic", "command_topic", "status_topic",
        "odom_topic", "cmd_vel_in_topic", "cmd_vel_out_topic", "state_message", "command_message",
        "kernel_slice_topic", "kernel_slice_frame", "kernel_slice_period", "diagnostics_period", "grid_file")}
    s["state_fields"], s["control_fields"] = tuple(v["state_fields"]), tuple(v["control_fields"])  # checked
    cfg = FilterConfig(
        gamma=v["gamma"],
        R_diag=tuple(v["R_diag"]) if v["R_diag"] is not None else None,
        state_timeout=v["state_timeout"],
        nominal_timeout=v["nominal_timeout"],
        fallback_command=tuple(v["fallback_command"]) if v["fallback_command"] is not None else None,
        fallback_mode=v["fallback_mode"],
        margin=v["margin"],
        hold_time=v["hold_time"],
        predict_state=v["predict_state"],
        lookahead_horizon=v["lookahead_horizon"],
        lookahead_segments=v["lookahead_segments"],
        lookahead_dt=v["lookahead_dt"],
        system=v["system"] or None,
        system_params=json.loads(v["system_params_json"] or "{}"),
        disturbance_lo=tuple(v["disturbance_lo"]) if v["disturbance_lo"] is not None else None,
        disturbance_hi=tuple(v["disturbance_hi"]) if v["disturbance_hi"] is not None else None,
    )
    try:
        cfg.validate()
    except ValueError as exc:
        raise ValueError(f"parameter {exc}") from None
    if whole_set:
        check_mappings(cfg, s)
    return cfg, s


def _set_problem(values: dict) -> str | None:
    """Why the whole parameter set ``values`` is refused, or None."""
    try:
        parse_parameters(values, whole_set=True)
    except ValueError as exc:
        return str(exc)
    return None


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

    # its own session: a Ctrl-C to the terminal's process group reaches the filter, which closes the child's
    # stdin; the child ends on that, never on the signal first (an exit before close() counts as a crash)
    return subprocess.Popen([sys.executable, "-m", "march_ros.nodes.grid_receiver",
                             f"cbf_filter_grid_rx_{os.getpid()}", "/"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
                            start_new_session=True)


class GridReceiver:
    """Grids arrive through a child process (:mod:`march_ros.nodes.grid_receiver`): it takes the
    ValueGrid off DDS (which holds the GIL of its own process for the whole deserialisation)
    and hands each one over as files; a thread of this process reads them and calls
    ``callback(value_grid, None)``, or ``callback(None, error_text)`` for a broken message.

    A child that exits while this object is open (killed, crashed) is reaped (killed first if it
    closed its output but does not exit), logged with its exit code and counted (``exits``,
    ``last_exit``); ``spawn`` (when given) starts a new one after ``RESPAWN_DELAY`` seconds, doubled
    after each exit up to ``RESPAWN_DELAY_MAX`` (a grid that crashes every child is not retried
    every second), which subscribes to the same topic again (the latched grid then arrives anew).
    Until then ``down`` is true and the filter keeps its last grid. No child is started once
    :meth:`close` has begun (both take the lock)."""

    RESPAWN_DELAY = 1.0
    RESPAWN_DELAY_MAX = 30.0

    def __init__(self, proc, logger, spawn=None):
        import threading

        self.logger = logger
        self.callback = None
        self.proc = proc
        self.spawn = spawn
        self.topic = None
        self.closing = False
        self.down = False
        self.exits = 0
        self.last_exit = None
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._read, name="grid_rx", daemon=True)
        self.thread.start()

    def _read(self):
        import time

        while True:
            proc = self.proc
            for line in proc.stdout:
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
            try:  # end of its output: reap it (poll() right away can race its exit)
                code = proc.wait(timeout=5)
            except Exception:  # output closed but still running: stop it, so that no second child runs beside it
                proc.kill()
                code = proc.wait()
            if self.closing:
                return
            self.down = True
            self.exits += 1
            self.last_exit = code
            self.logger.error(f"grid receiver exited with {code}: no new grids are received until it restarts "
                              "(the filter keeps its last grid)")
            if self.spawn is None:
                return
            time.sleep(min(self.RESPAWN_DELAY * 2 ** (self.exits - 1), self.RESPAWN_DELAY_MAX))
            with self._lock:  # close() takes the lock too: a child started now is either closed there or here
                if self.closing:
                    return
                try:
                    self.proc = self.spawn()
                except Exception as exc:
                    self.logger.error(f"grid receiver: restart failed ({type(exc).__name__}: {exc}); no new grids")
                    return
                self.down = False
            self.logger.warning(f"grid receiver restarted (restart {self.exits})")
            if self.topic is not None:
                self._send(f"SUB {self.topic}")

    def _send(self, line):
        with self._lock:
            try:
                self.proc.stdin.write(line + "\n")
                self.proc.stdin.flush()
            except (BrokenPipeError, OSError, ValueError):
                if self.down and self.spawn is not None:  # the restarted child subscribes to self.topic itself
                    self.logger.warning("grid receiver is restarting: it subscribes when it is up")
                else:
                    self.logger.error("grid receiver is not running: no new grids are received")

    def subscribe(self, topic, callback):
        self.callback = callback
        self.topic = topic
        self._send(f"SUB {topic}")

    def unsubscribe(self):
        self.callback = None
        self.topic = None
        self._send("UNSUB")

    def close(self):
        with self._lock:
            self.closing = True
            proc = self.proc
        try:
            proc.stdin.close()
            proc.wait(timeout=5)
        except Exception:
            proc.kill()


class FilterNode(LifecycleNode):
    """The ``cbf_filter`` lifecycle node (see module docstring)."""

    def __init__(self, grid_receiver_proc=None, **kwargs):
        """``grid_receiver_proc``: a started grid receiver child (:func:`_spawn_grid_receiver`); None starts one.
        ``kwargs`` go to rclpy's LifecycleNode (e.g. ``parameter_overrides``)."""
        super().__init__("cbf_filter", **kwargs)
        SCHEMA.declare(self)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._cmd_group = MutuallyExclusiveCallbackGroup()    # states, nominals, timers
        # /diagnostics from construction on, with a plain publisher: a failed configure is visible
        self._configure_error = ""
        self._finalized = False     # shut down (lifecycle state finalized): nothing is configured again
        self._diag_faults = 0       # fault total at the last /diagnostics message
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._diag_timer = self.create_timer(SCHEMA["diagnostics_period"].default, self._publish_diagnostics,
                                             callback_group=self._cmd_group)
        self._grid_rx = GridReceiver(grid_receiver_proc if grid_receiver_proc is not None
                                     else _spawn_grid_receiver(), self.get_logger(), spawn=_spawn_grid_receiver)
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
        return {name: self.get_parameter(name).value for name in SCHEMA.names}

    def _on_set_parameters(self, params):
        """Refuse a change that is bad on its own (the schema's check) or that breaks a parameter set that was
        valid before it (e.g. an R_diag of the wrong length for the configured system); a set that was already
        invalid can be fixed one parameter at a time. gamma/state_timeout/nominal_timeout/margin/hold_time apply
        at once, the rest at the next configure (which validates the whole set)."""
        ours = [p for p in params if p.name in SCHEMA]
        for p in ours:
            reason = SCHEMA.check(p.name, p.value)
            if reason:
                self.get_logger().error(f"refused parameter change: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        if ours:
            current = self._values()
            reason = _set_problem(dict(current, **{p.name: p.value for p in ours}))
            if reason and _set_problem(current) is None:
                self.get_logger().error(f"refused parameter change: {reason}")
                return SetParametersResult(successful=False, reason=reason)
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
            problems = check_node_parameters(self, SCHEMA.names + list(SCHEMA.retired))
            if problems:
                raise ValueError("; ".join(problems) + f"; known parameters: {sorted(SCHEMA.names)}")
            for warning in SCHEMA.retired_overrides(self):
                self.get_logger().warning(warning)
            cfg, s = parse_parameters(self._values(), whole_set=True)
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
            f"lookahead={cfg.lookahead_horizon} s/{cfg.lookahead_segments} pieces; "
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
        self._finalized = True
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
        d = flt.filter(x, u_nom, age, nominal_age, now=now_s)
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
            if self._finalized:
                st.level, st.message = DiagnosticStatus.WARN, "shut down (finalized): no commands are published"
            elif self._configure_error:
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
            elif self._grid_rx.down:
                st.level = DiagnosticStatus.WARN
                st.message = (f"grid receiver exited with {self._grid_rx.last_exit}: filtering on the last grid, "
                              "no new grids until it restarts")
            elif recent or flt.episode_open:
                st.level = DiagnosticStatus.WARN
                st.message = (f"{recent} fault(s) in the last period ({faults} in total); open: "
                              f"{', '.join(flt.open_faults) or '-'}")
            else:
                st.level, st.message = DiagnosticStatus.OK, f"filtering ({faults} fault(s) in total, none now)"
            st.values = [KeyValue(key=k, value=str(v)) for k, v in flt.counters().items()]
            st.values.append(KeyValue(key="grid_receiver_exits", value=str(self._grid_rx.exits)))
            st.values.append(KeyValue(key="problem_hash", value=flt.problem_hash))
        arr.status = [st]
        self.pub_diag.publish(arr)


def main(argv: list[str] | None = None) -> int:
    """Run the ``cbf_filter`` node (``ros2 run march_ros filter_node``); returns the exit code."""
    grid_rx_proc = _spawn_grid_receiver()  # first: its start-up overlaps rclpy.init
    try:
        return run_node("cbf_filter", lambda: FilterNode(grid_rx_proc), argv,
                        on_exit=lambda node: node._grid_rx.close())
    finally:
        if grid_rx_proc.poll() is None:  # the node was never built (bad argument): stop the child too
            grid_rx_proc.kill()


if __name__ == "__main__":
    sys.exit(main())
