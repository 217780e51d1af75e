"""Start the cruise closed loop as separate node processes, all on loopback DDS.

Processes (each ``python -m <module> --ros-args ...``, own process group, log file):

1. grid publisher (``grid_source``): the lifecycle refiner node
   ``march_ros.nodes.refiner_node`` (default) or the small
   ``march_ros.nodes.grid_server``; both publish the refined grid latched on
   ``value_grid``;
2. ``march_ros.nodes.filter_node`` (``cbf_filter``): nominal_command + state -> safe_command;
3. ``march_ros.nodes.nominal_controller``: state -> nominal_command (aggressive, unsafe);
4. ``march_ros.nodes.cruise_plant``: safe_command -> state (or nominal_command
   directly when ``use_filter=False``: the loop without the filter).

Start order: grid publisher and filter first; once the filter logs that it
accepted the grid, the nominal controller and then the plant (with
``wait_for_command:=true``, so the simulation starts when the loop is
connected). Every child gets the loopback environment
(:func:`march_ros.ros_env.loopback_env`: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST,
its own ROS_DOMAIN_ID, ROS_LOG_DIR, the Fast DDS loopback profile) and the same
parameters launch/closed_loop.launch.py gives (:func:`node_parameters`).

Systems (``LoopConfig.system``): ``cruise`` (the default, everything above) or
``quadcopter`` (:meth:`LoopConfig.for_system`): the grid publisher refines
config/quadcopter_neural.yaml on ``grid_shape`` (default 21x17x31x17, a few
seconds), the filter runs with ``system:=quadcopter``, and
``march_ros.nodes.quadcopter_nominal`` / ``march_ros.nodes.quadcopter_plant``
replace the cruise nominal controller and plant (child names
``quadcopter_nominal`` / ``quadcopter_plant``; :attr:`ClosedLoop.plant_name`).

No rclpy in this module.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from .filter.safety_filter import hold_time_for
from .ros_env import loopback_env, source_root

__all__ = ["LoopConfig", "ClosedLoop", "ChildProcess", "node_parameters", "grid_publisher_module",
           "REFINER_MODULE", "GRID_SERVER_MODULE"]

REFINER_MODULE = "march_ros.nodes.refiner_node"
GRID_SERVER_MODULE = "march_ros.nodes.grid_server"
FILTER_MODULE = "march_ros.nodes.filter_node"
NOMINAL_MODULE = "march_ros.nodes.nominal_controller"
PLANT_MODULE = "march_ros.nodes.cruise_plant"
QUAD_NOMINAL_MODULE = "march_ros.nodes.quadcopter_nominal"
QUAD_PLANT_MODULE = "march_ros.nodes.quadcopter_plant"
#: per system: (nominal child name, nominal module, plant child name, plant module)
SYSTEM_NODES = {
    "cruise": ("nominal_controller", NOMINAL_MODULE, "cruise_plant", PLANT_MODULE),
    "quadcopter": ("quadcopter_nominal", QUAD_NOMINAL_MODULE, "quadcopter_plant", QUAD_PLANT_MODULE),
}
#: LoopConfig defaults that differ for the quadcopter (see LoopConfig.for_system)
QUADCOPTER_DEFAULTS = {"initial_state": (5.0, 0.0, 0.0, 0.0), "fallback_command": (12.2625, 12.2625),
                       "config_file": "config/quadcopter_neural.yaml", "grid_shape": (21, 17, 31, 17),
                       "duration": 10.0}


@dataclass
class LoopConfig:
    """Parameters of one closed-loop run (same meaning as the node parameters)."""

    rate: float = 100.0                 # plant rate (Hz), dt = 1/rate
    duration: float = 20.0              # simulated seconds
    initial_state: tuple = (0.0, 50.0)  # (v, r)
    use_filter: bool = True             # False: nominal_command goes straight to the plant
    gamma: float = 1.0
    state_timeout: float = 0.5
    hold_time: float | None = None      # filter's sampled-data hold (s); None = hold_time_for(command_timeout,
                                        # rate): the longest one command can drive the plant
    fallback_command: tuple = ()        # blind fallback; () = unset: the filter publishes no unchecked
                                        # command (no grid / no state) and the plant's watchdog acts
    trigger: str = "nominal"
    command_timeout: float = 0.2
    config_file: str = "config/cruise.yaml"
    grid_source: str = "refiner"        # refiner | grid_server
    grid_cache_dir: str = ""            # where grids are cached ('' = <log_dir>/grids)
    nominal_phase: float = 0.0
    nominal_period: float = 4.0
    extra_filter_args: tuple = ()       # more "-p name:=value" for the filter
    trajectory_file: str = ""           # plant CSV ('' = <log_dir>/trajectory.csv)
    executor: str = "single"            # single | multi (nominal, plant)
    filter_executor: str = "single"     # single | multi (grids always arrive off the command path)
    system: str = "cruise"              # cruise | quadcopter (which nominal/plant nodes, filter system)
    grid_shape: tuple = ()              # grid override for the grid publisher (() = the config's)

    @classmethod
    def for_system(cls, system: str, **overrides) -> "LoopConfig":
        """A LoopConfig with the defaults of ``system`` (``cruise`` or ``quadcopter``), then ``overrides``."""
        if system not in SYSTEM_NODES:
            raise ValueError(f"system: unknown {system!r}; choose one of {sorted(SYSTEM_NODES)}")
        base = dict(QUADCOPTER_DEFAULTS) if system == "quadcopter" else {}
        base.update(overrides)
        return cls(system=system, **base)

    def validate(self) -> None:
        if self.system not in SYSTEM_NODES:
            raise ValueError(f"system: unknown {self.system!r}; choose one of {sorted(SYSTEM_NODES)}")
        n = {"cruise": 2, "quadcopter": 4}[self.system]
        if len(self.initial_state) != n:
            raise ValueError(f"initial_state: system {self.system!r} needs {n} entries, got "
                             f"{list(self.initial_state)}")
        if self.grid_shape and (not all(int(v) == v and v >= 2 for v in self.grid_shape)):
            raise ValueError(f"grid_shape: need integers >= 2, got {list(self.grid_shape)}")
        grid_publisher_module(self.grid_source)
        if self.hold_time is None and self.filter_hold_time() > 1.0:
            raise ValueError(f"command_timeout: the filter checks each command over the plant's whole hold, "
                             f"command_timeout + 3 periods = {self.filter_hold_time():g} s, "
                             f"more than its 1 s limit; give command_timeout <= {1.0 - 3.0 / self.rate:g} s or "
                             "hold_time")

    def filter_hold_time(self) -> float:
        """The filter's ``hold_time``: the one given, else :func:`~march_ros.filter.hold_time_for` of the
        plant's ``command_timeout`` and ``rate``."""
        return hold_time_for(self.command_timeout, self.rate) if self.hold_time is None else float(self.hold_time)


def _p(name, value) -> list:
    if isinstance(value, bool):
        v = "true" if value else "false"
    elif isinstance(value, (list, tuple)) and value and all(isinstance(x, int) for x in value):
        v = "[" + ", ".join(str(int(x)) for x in value) + "]"
    elif isinstance(value, (list, tuple)):
        v = "[" + ", ".join(repr(float(x)) for x in value) + "]"
    else:
        v = str(value)
    return ["-p", f"{name}:={v}"]


def node_parameters(cfg: LoopConfig, config_file: str, cache_dir: str, trajectory_file: str) -> dict:
    """Parameter dicts per node (the launch file gives the same for cruise)."""
    system = getattr(cfg, "system", "cruise")
    shape = [int(v) for v in getattr(cfg, "grid_shape", ()) or ()]
    nominal_name, _, plant_name, _ = SYSTEM_NODES[system]
    out = {
        "grid_server": {"config": config_file, "grid_file": os.path.join(cache_dir, f"{system}_grid.npz"),
                        "topic": "value_grid"},
        "refiner": {"config_file": config_file, "output_dir": cache_dir, "publish_topic": "value_grid",
                    "autostart": True, "refine_on_startup": True},
        "cbf_filter": {"system": system, "gamma": cfg.gamma, "state_timeout": cfg.state_timeout,
                       "hold_time": cfg.filter_hold_time(),
                       "trigger": cfg.trigger, "executor": getattr(cfg, "filter_executor", "single")},
        "nominal_controller": {"phase": cfg.nominal_phase, "period": cfg.nominal_period,
                               "executor": cfg.executor},
        "cruise_plant": {"rate": cfg.rate, "duration": cfg.duration, "initial_state": list(cfg.initial_state),
                         "command_topic": "safe_command" if cfg.use_filter else "nominal_command",
                         "command_timeout": cfg.command_timeout, "wait_for_command": True,
                         "log_file": trajectory_file, "executor": cfg.executor},
    }
    if cfg.fallback_command:
        out["cbf_filter"]["fallback_command"] = list(cfg.fallback_command)
    if shape:
        out["grid_server"]["grid_shape"] = shape
        out["refiner"]["grid_shape"] = shape
    if system != "cruise":
        out[nominal_name] = out.pop("nominal_controller")
        out[plant_name] = out.pop("cruise_plant")
    return out


def _args(params: dict) -> list:
    out = []
    for k, v in params.items():
        out += _p(k, v)
    return out


GRID_SOURCES = {"refiner": REFINER_MODULE, "grid_server": GRID_SERVER_MODULE}


def grid_publisher_module(choice: str = "refiner") -> str:
    """The module of the grid publisher ``choice`` (``refiner`` or ``grid_server``); ValueError names the field."""
    if choice not in GRID_SOURCES:
        raise ValueError(f"LoopConfig.grid_source: must be one of {sorted(GRID_SOURCES)}, got {choice!r}")
    return GRID_SOURCES[choice]


class ChildProcess:
    """``python -m module [--ros-args ...]`` in its own process group, output to a log file."""

    def __init__(self, name: str, module: str, ros_args: list, env: dict, log_dir: Path):
        self.name, self.module = name, module
        self.log_path = Path(log_dir) / f"{name}.log"
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")
        self.cmd = [sys.executable, "-m", module, "--ros-args", *ros_args]
        cwd = str(source_root() or os.getcwd())
        self.popen = subprocess.Popen(self.cmd, env=env, cwd=cwd, stdin=subprocess.DEVNULL, stdout=self._log,
                                      stderr=subprocess.STDOUT, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        rx = re.compile(pattern, re.M)
        deadline = time.monotonic() + timeout
        while True:
            m = rx.search(self.log_text())
            if m:
                return m
            if not self.alive():
                raise RuntimeError(f"{self.name} exited ({self.popen.returncode}) before /{pattern}/:\n"
                                   f"{self.log_text()[-3000:]}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.name}: no /{pattern}/ within {timeout:.0f} s:\n{self.log_text()[-3000:]}")
            time.sleep(0.05)

    def wait_for_or_none(self, pattern: str, timeout: float) -> re.Match | None:
        """Like :meth:`wait_for` but returns None on timeout or exit (no exception)."""
        try:
            return self.wait_for(pattern, timeout)
        except (TimeoutError, RuntimeError):
            return None

    def stop(self, timeout: float = 10.0) -> int:
        if self.alive():
            try:
                self.popen.send_signal(signal.SIGINT)
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(self.popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.popen.wait(timeout=10)
        if not self._log.closed:
            self._log.close()
        return self.popen.returncode


class ClosedLoop:
    """The closed loop of :class:`LoopConfig`; use as a context manager or call start()/stop().

    Args:
        cfg: the run's settings.
        log_dir: folder of the node logs, trajectory and ROS logs (default: a temp dir).
        domain_id: ROS_DOMAIN_ID of every child (default: from the environment, else from the pid).
        env: base environment (default os.environ); the loopback variables are always set on top.
    """

    def __init__(self, cfg: LoopConfig | None = None, log_dir: str | None = None, domain_id: int | None = None,
                 env: dict | None = None):
        self.cfg = cfg or LoopConfig()
        self.log_dir = Path(log_dir or tempfile.mkdtemp(prefix="march_ros_loop_"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        base = dict(os.environ if env is None else env)
        if domain_id is None and base.get("ROS_DOMAIN_ID"):
            domain_id = int(base["ROS_DOMAIN_ID"])
        self.env = loopback_env(domain_id=domain_id, log_dir=str(self.log_dir / "ros_log"), base=base)
        self.env["PYTHONUNBUFFERED"] = "1"
        self.children: list[ChildProcess] = []
        self.grid_module = ""
        self.cfg.validate()
        self.nominal_name, self.nominal_module, self.plant_name, self.plant_module = \
            SYSTEM_NODES[self.cfg.system]

    # --------------------------------------------------------------------
    def start(self, timeout: float = 60.0) -> "ClosedLoop":
        cfg = self.cfg
        # shipped configs resolve from the source tree or the installed package (share/march_ros),
        # so the loop starts from any directory; a missing file is named with where it was looked for
        from .config_files import resolve_config

        try:
            config_file = resolve_config(cfg.config_file)
        except FileNotFoundError as exc:
            raise RuntimeError(f"LoopConfig.config_file: {exc}") from None
        cache = cfg.grid_cache_dir or str(self.log_dir / "grids")
        os.makedirs(cache, exist_ok=True)
        traj = cfg.trajectory_file or str(self.log_dir / "trajectory.csv")
        self.trajectory_file = traj
        params = node_parameters(cfg, config_file, cache, traj)
        try:
            self.grid_module = grid_publisher_module(cfg.grid_source)
            gp = "refiner" if self.grid_module == REFINER_MODULE else "grid_server"
            self._spawn(gp, self.grid_module, _args(params[gp]))
            flt = None
            if cfg.use_filter:
                flt = self._spawn("cbf_filter", FILTER_MODULE,
                                  _args(params["cbf_filter"]) + list(cfg.extra_filter_args))
                self._await(flt, r"accepted ValueGrid", timeout)
            self._await(self._spawn(self.nominal_name, self.nominal_module, _args(params[self.nominal_name])),
                        rf"{self.nominal_name} ready", timeout)
            self._await(self._spawn(self.plant_name, self.plant_module, _args(params[self.plant_name])),
                        rf"{self.plant_name}: x0=", timeout)
        except (RuntimeError, TimeoutError) as exc:
            report = self.node_errors()
            self.stop()
            if report:
                raise type(exc)(f"{exc}\n--- what the nodes said ---\n{report}") from None
            raise
        except BaseException:
            self.stop()
            raise
        return self

    def _await(self, child: ChildProcess, pattern: str, timeout: float) -> re.Match:
        """``child.wait_for(pattern)``, but give up at once when any node of the loop exits or fails its
        configure (a lifecycle node stays alive then: waiting for the pattern would only time out)."""
        deadline = time.monotonic() + timeout
        while True:
            m = child.wait_for_or_none(pattern, 0.25)
            if m:
                return m
            if not child.alive():
                return child.wait_for(pattern, 0.0)  # raises with the exit code and the log
            for c in self.children:
                if not c.alive():
                    raise RuntimeError(f"{c.name} exited ({c.popen.returncode}) while waiting for {child.name}")
                if "configure failed" in c.log_text():
                    raise RuntimeError(f"{c.name}: configure failed (the loop cannot start)")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{child.name}: no /{pattern}/ within {timeout:.0f} s:\n"
                                   f"{child.log_text()[-3000:]}")

    #: log lines that say why a node failed (rclpy ERROR/FATAL, a traceback's last line, our exit messages)
    _ERROR_LINE = re.compile(r"^(?:\[(?:ERROR|FATAL)\].*|\w*(?:Error|Exception): .*|.*: error: .*)$", re.M)

    def node_errors(self, per_node: int = 3) -> str:
        """The failing nodes' own words: each child's last ``per_node`` error lines (rclpy ERROR/FATAL,
        exceptions, argument errors) and its exit code if it exited; "" when no node reported anything."""
        out = []
        for c in self.children:
            lines = self._ERROR_LINE.findall(c.log_text())[-per_node:]
            code = c.popen.poll()
            if lines or (code not in (None, 0)):
                head = f"{c.name}" + (f" (exited with code {code})" if code is not None else " (running)")
                out.append(head + ":" + "".join(f"\n  {ln.strip()[:400]}" for ln in lines))
        return "\n".join(out)

    def _spawn(self, name: str, module: str, ros_args: list) -> ChildProcess:
        child = ChildProcess(name, module, ros_args, self.env, self.log_dir)
        self.children.append(child)
        return child

    def child(self, name: str) -> ChildProcess:
        for c in self.children:
            if c.name == name:
                return c
        raise KeyError(name)

    def wait_done(self, timeout: float | None = None) -> dict:
        """Wait for the plant's PLANT_SUMMARY (duration reached) and return it as a dict."""
        if timeout is None:
            timeout = self.cfg.duration * 2.0 + 30.0
        m = self.child(self.plant_name).wait_for(r"^PLANT_SUMMARY (\{.*\})$", timeout)
        return json.loads(m.group(1))

    def filter_status_counts(self) -> dict:
        """Counts parsed from the filter log (accepted grids, FAIL-CLOSED lines per reason)."""
        try:
            text = self.child("cbf_filter").log_text()
        except KeyError:
            return {}
        out = {"accepted_grids": text.count("accepted ValueGrid")}
        for reason in re.findall(r"FAIL-CLOSED (\w+):", text):
            out[reason] = out.get(reason, 0) + 1
        return out

    def stop(self) -> dict:
        codes = {}
        for c in reversed(self.children):
            codes[c.name] = c.stop()
        return codes

    def __enter__(self) -> "ClosedLoop":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
