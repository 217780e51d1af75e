"""Lifecycle node ``refiner``: refine a CBF on a grid (HJ Boundary March) and publish it.

Run: ``python -m march_ros.nodes.refiner_node --ros-args -p config_file:=config/cruise.yaml``
(or ``--params-file config/refiner.yaml``; every parameter is documented there).

Interfaces (node name ``refiner``; ``~`` = ``/refiner``):

* publishes ``value_grid`` (parameter ``publish_topic``), ``march_ros/msg/ValueGrid``,
  latched: reliable, transient_local, keep_last depth 1. Only grids that
  refined successfully (stop reason converged/no_leaks, kernel not empty,
  certificate passed) are ever published; a failed refinement leaves the last
  good grid as the latched one. ``header.stamp`` is the time the grid was
  computed (kept when it is reloaded from the cache).
* service ``~/refine`` (``march_ros/srv/Refine``): re-refine with overrides
  (empty / 0 fields keep the node's value; ``force`` recomputes even when the
  result is cached). Answers ``BUSY`` at once while another refinement runs.
* topic ``~/obstacles`` (std_msgs/String, a JSON object): run-time obstacles of a
  problem with ``nominal.type: obstacles``. ``{"add": [obstacle, ...]}``,
  ``{"remove": [name, ...]}`` or ``{"replace": [obstacle, ...]}``, each obstacle
  as in the problem file (``{name, circle: {center, radius}}`` or ``{name, box:
  {lo, hi}}``). Changes are applied one after another in a worker thread. An
  addition refines warm-started from the served grid (``V0 = min(V_current,
  l_new)``, the march on the changed region); a removal or replacement
  refines from the failure margin (or reloads a cached result). The served grid
  stays published until the new one is certified; a change whose refinement
  fails is dropped (logged) and the obstacles stay as they were. A malformed
  message is logged with the reason and ignored.
* service ``~/obstacles`` (``march_ros/srv/Obstacles``): the same change as
  ``change_json``, answered once it is applied (in order with the topic's), with
  the Refine codes (``INVALID_REQUEST`` for a malformed change or an unknown
  name), the new grid's hash and the obstacle names in force.
* action ``~/refine`` (``march_ros/action/Refine``): the same with feedback
  (at most 10 Hz, plus the first iteration) and cancel (result ``CANCELED``).
  **Busy policy:** a goal sent while a refinement runs is *rejected* (the
  client sees ``accepted == False``); a goal that was accepted but lost the
  race for the solver ends aborted with error_code ``BUSY``. Invalid goals are
  accepted and end aborted with ``INVALID_REQUEST`` and a message naming the field.

Result codes (service and action): OK, BUSY, INVALID_REQUEST, NO_VALID_CBF
(empty kernel or failed certificate), CANCELED, FAILED (did not converge,
could not write the file, unexpected exception). Every successful refinement
is written atomically to ``<output_dir>/<problem_hash>.npz`` and then published.

Parameters (changes are validated; a bad value is rejected with the reason):
``config_file``, ``system``, ``grid_shape``, ``nominal_type``, ``scheme``,
``solver``, ``eps``, ``tol`` define the problem and take effect at the next
refinement (configure, service or action); ``output_dir`` and
``refine_on_startup`` at the next configure; ``publish_topic`` is read-only;
``autostart`` (configure + activate from ``main()``) only matters at start.
A value that passes the per-parameter check but does not fit the problem
(e.g. ``grid_shape`` with the wrong number of axes) makes ``configure`` fail
with a log naming the parameter and the fix; the node stays up (unconfigured)
and can be configured again after ``ros2 param set``.
"""
from __future__ import annotations

import math
import os
import queue
import sys
import threading
import time
import traceback

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from std_msgs.msg import String

from march_ros.action import Refine as RefineAction
from march_ros.finite_differences import SCHEMES
from march_ros.msg import ValueGrid as ValueGridMsg
from march_ros.nodes.qos import LATCHED_QOS
from march_ros.nodes.conversions import value_grid_to_msg
from march_ros.nodes.executors import run_node
from march_ros.nodes.parameter_schema import Parameter, ParameterSchema
from march_ros.nodes.params import check_node_parameters
from march_ros.problem import NOMINAL_TYPES, RefineProblem
from march_ros.refinement_job import (BUSY, CANCELED, CODE_NAMES, FAILED, INVALID_REQUEST, NO_VALID_CBF, OK,
                                      Outcome, RefinementJob, obstacle_warm_start)
from march_ros.refinement_request import (MAX_GRID_CELLS, RequestError, changed_obstacles, parse_obstacle_change,
                                          problem_for_request, problem_from_settings)
from march_ros.config_files import find_config
from march_ros.solvers import SOLVERS
from march_ros.srv import Obstacles as ObstaclesSrv
from march_ros.srv import Refine as RefineSrv
from march_ros.systems import BUILTIN_SYSTEMS
from march_ros.value_grid import ValueGrid

__all__ = ["RefinerNode", "main", "SCHEMA", "default_config_file", "default_output_dir",
           "MAX_GRID_CELLS"]

NODE_NAME = "refiner"
#: Minimum time between two action feedback messages (10 Hz).
FEEDBACK_PERIOD = 0.1

_SRV_CODES = (RefineSrv.Response.OK, RefineSrv.Response.BUSY, RefineSrv.Response.INVALID_REQUEST,
              RefineSrv.Response.NO_VALID_CBF, RefineSrv.Response.CANCELED, RefineSrv.Response.FAILED)
if _SRV_CODES != (OK, BUSY, INVALID_REQUEST, NO_VALID_CBF, CANCELED, FAILED):  # the job's codes are the srv's
    raise ImportError(f"march_ros/srv/Refine codes {_SRV_CODES} differ from march_ros.refinement_job's")


def default_config_file() -> str:
    """The package's ``config/cruise.yaml`` (:func:`march_ros.config_files.find_config`)."""
    found = find_config("cruise.yaml")
    return str(found) if found is not None else "config/cruise.yaml"


def default_output_dir(user_log_dir: str | None = None) -> str:
    """``<ROS_LOG_DIR>/march_ros/grids`` if the user set ROS_LOG_DIR, else ``~/.march_ros/grids``."""
    if user_log_dir:
        return os.path.join(user_log_dir, "march_ros", "grids")
    return os.path.join(os.path.expanduser("~"), ".march_ros", "grids")


def _problem_file(path: str) -> None:
    if not path:
        raise ValueError("give the path of a problem YAML (e.g. config/cruise.yaml)")
    if not os.path.isfile(path):
        raise ValueError(f"file {path!r} not found; give the path of a problem YAML (e.g. config/cruise.yaml)")


def _system(name: str) -> None:
    if name and name not in BUILTIN_SYSTEMS and ":" not in name:
        raise ValueError(f"unknown system {name!r}; use one of {sorted(BUILTIN_SYSTEMS)}, 'module:Class', "
                         "or '' for the config file's system")


def _grid_size(shape: list) -> None:
    if shape and math.prod(shape) > MAX_GRID_CELLS:
        raise ValueError(f"{shape} has {math.prod(shape)} nodes, more than {MAX_GRID_CELLS}; use a coarser grid")


def _one_of(what: str, choices) -> callable:
    def check(value: str) -> None:
        if value and value not in choices:
            raise ValueError(f"unknown {what} {value!r}; choose one of {sorted(choices)} or '' for the config "
                             "file's value")
    return check


_PROBLEM = "at the next refinement (configure, service or action)"
#: the parameters of the ``refiner`` node, in the order of config/refiner.yaml
SCHEMA = ParameterSchema(NODE_NAME, [
    Parameter("config_file", None, "Problem YAML with system, grid, nominal and solver sections (see "
              "docs/problem-files.md). Unset = the package's config/cruise.yaml (source tree, else "
              "share/march_ros/config). A relative path is relative to the node's working directory",
              kind="str", example="/abs/path/to/config/quadcopter.yaml", check=_problem_file, applies=_PROBLEM),
    Parameter("system", "", "Override system.name: cruise, quadcopter, unicycle, ... or 'package.module:Class'; "
              "empty = the config file's system. Another system drops the file's system parameters and "
              "needs a grid with that system's number of axes", check=_system, applies=_PROBLEM),
    Parameter("grid_shape", None, "Override grid.shape: grid nodes per state axis, one entry per axis; unset or "
              f"[] = the config file's grid; at most {MAX_GRID_CELLS:,d} nodes in all", kind="int_list",
              minimum=2, example=[75, 75], check=_grid_size, applies=_PROBLEM),
    Parameter("nominal_type", "", "Override nominal.type: " + ", ".join(NOMINAL_TYPES) + "; empty = the config "
              "file's", check=_one_of("nominal_type", NOMINAL_TYPES), applies=_PROBLEM),
    Parameter("scheme", "", "Override solver.scheme: " + ", ".join(sorted(SCHEMES)) + "; empty = the config "
              "file's", check=_one_of("scheme", SCHEMES), applies=_PROBLEM),
    Parameter("solver", "", "Override solver.name: " + ", ".join(sorted(SOLVERS)) + "; empty = the config "
              "file's", check=_one_of("solver", SOLVERS), applies=_PROBLEM),
    Parameter("eps", 0.0, "Override solver.eps, the inner width of the march's starting band -band_below < V "
              "< eps (a performance setting, e.g. 10.5 for cruise); 0 = the config file's", unit="value units",
              minimum=0.0, applies=_PROBLEM),
    Parameter("tol", -1.0, "Override solver.tol: a cell leaks when its numerical Hamiltonian is below -tol "
              "(e.g. 1.0e-3); negative = the config file's", applies=_PROBLEM),
    Parameter("output_dir", "", "Folder of the result files <problem_hash>.npz (written atomically with a "
              "checksum), also the cache looked up at configure and on every request; empty = "
              "$ROS_LOG_DIR/march_ros/grids if ROS_LOG_DIR is set, else ~/.march_ros/grids",
              applies="at configure"),
    Parameter("refine_on_startup", True, "At configure, when no valid cached result exists, refine in a worker "
              "thread (configure returns at once; the grid is published when it is certified and the node is "
              "active)", applies="at configure"),
    Parameter("publish_topic", "value_grid", "Topic of the latched march_ros/msg/ValueGrid (reliable, "
              "transient_local, depth 1); a relative name resolves in the node's namespace", nonempty=True,
              read_only=True, applies="at start"),
    Parameter("autostart", True, "main() configures and activates the node itself; false = stay unconfigured "
              "and wait for a lifecycle manager (/refiner/change_state)", read_only=True, applies="at start"),
], params_file="config/refiner.yaml", notes="""
    Use: python -m march_ros.nodes.refiner_node --ros-args --params-file config/refiner.yaml

    Or: ros2 launch march_ros refiner.launch.py params_file:=<this file>

    Every value is the node's default. A bad value makes configure fail with a log naming the parameter
    and the fix (the node stays up, unconfigured); a bad `ros2 param set` is refused with the reason.
""")


class RefinerNode(LifecycleNode):
    """The ``refiner`` lifecycle node (see the module docstring for its interfaces)."""

    def __init__(self, user_log_dir: str | None = None, **kwargs):
        """Declare parameters, the ``~/refine`` service and action (always available:
        they answer FAILED "not configured" until the node is configured)."""
        super().__init__(NODE_NAME, **kwargs)
        self._user_log_dir = user_log_dir
        SCHEMA.declare(self)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._busy = threading.Lock()          # held while a refinement runs
        self._running = ""                     # what is running (for BUSY messages)
        self._abort = threading.Event()        # set on cleanup/shutdown: cancels the solver
        self._job = RefinementJob("", self.get_logger(), self._abort)  # output_dir set at configure
        self._grid: ValueGrid | None = None    # last good grid (the one being served)
        self._grid_lock = threading.Lock()
        self._pub = None
        self._active = False
        self._configured = False
        self._output_dir = ""
        self._worker: threading.Thread | None = None
        self._cb = ReentrantCallbackGroup()
        # /diagnostics from construction on (a plain publisher: a failed configure is visible too)
        self._configure_error = ""
        self._finalized = False  # shut down (lifecycle state finalized)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics)
        self._srv = self.create_service(RefineSrv, "~/refine", self._on_service, callback_group=self._cb)
        self._action = ActionServer(self, RefineAction, "~/refine", execute_callback=self._on_execute,
                                    goal_callback=self._on_goal, cancel_callback=self._on_cancel,
                                    callback_group=self._cb)
        self._obstacles = None                  # run-time obstacles (None = the problem file's)
        self._obstacle_jobs: queue.Queue = queue.Queue()
        self._obstacle_thread = threading.Thread(target=self._obstacle_worker, name="refiner-obstacles",
                                                 daemon=True)
        self._obstacle_thread.start()
        self.create_subscription(String, "~/obstacles", self._on_obstacles, 10, callback_group=self._cb)
        self._obstacle_srv = self.create_service(ObstaclesSrv, "~/obstacles", self._on_obstacles_service,
                                                 callback_group=self._cb)

    def _publish_diagnostics(self) -> None:
        """ERROR while the last configure failed (with what to fix), WARN while no grid is served yet
        (unconfigured or refining) and once shut down, OK while a certified grid is served."""
        st = DiagnosticStatus(name="march_ros: refiner", hardware_id=NODE_NAME)
        grid = self._grid
        if self._finalized:
            st.level = DiagnosticStatus.WARN
            st.message = "shut down (finalized): no grid is served"
        elif self._configure_error:
            st.level = DiagnosticStatus.ERROR
            st.message = f"configure failed: {self._configure_error}; fix the parameter and configure again"
        elif grid is None:
            st.level = DiagnosticStatus.WARN
            what = self._running or ("no result yet: call ~/refine" if self._configured else "not configured")
            st.message = f"no grid served yet ({what})"
        else:
            st.level = DiagnosticStatus.OK
            st.message = f"serving grid {grid.meta.get('problem_hash', '')}"
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        try:
            self._diag_pub.publish(arr)
        except Exception:  # context shutting down
            pass

    # ------------------------------------------------------------ parameters
    def _param(self, name: str):
        try:
            value = self.get_parameter(name).value
        except Exception:  # ParameterUninitializedException (grid_shape unset)
            return None
        return value

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        for p in params:
            reason = SCHEMA.check(p.name, p.value)
            if reason:
                self.get_logger().warning(f"rejected: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _problem_from_parameters(self) -> RefineProblem:
        """Build the node's base problem; RequestError names the parameter and the fix."""
        raw = {n: self._param(n) for n in SCHEMA.names}
        if raw["config_file"] is None:
            raw["config_file"] = default_config_file()
        try:
            p = SCHEMA.validate(raw)
        except ValueError as exc:
            raise RequestError(str(exc)) from None
        return problem_from_settings(p, self._obstacles)

    # ------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """unconfigured -> inactive: validate parameters and build the problem, create the
        latched publisher, reload ``<output_dir>/<problem_hash>.npz`` if it exists and
        verifies (checksum and problem hash), else (``refine_on_startup``) start the
        refinement in a worker thread and return at once. A bad parameter -> FAILURE with
        a log naming it and the fix; the node stays unconfigured and can be configured again."""
        log = self.get_logger()
        try:
            problems = check_node_parameters(self, set(self._parameters))
            if problems:
                raise RequestError("; ".join(problems) + f"; known parameters: {sorted(self._parameters)}")
            problem = self._problem_from_parameters()
            try:
                h = problem.problem_hash()
            except Exception as exc:  # e.g. nominal grid_file missing
                raise RequestError(f"parameter config_file: cannot hash the problem ({exc}); fix "
                                   "the nominal section") from None
            out = self._param("output_dir") or default_output_dir(self._user_log_dir)
            try:
                os.makedirs(out, exist_ok=True)
                if not os.access(out, os.W_OK):
                    raise OSError("not writable")
            except OSError as exc:
                raise RequestError(f"parameter output_dir: cannot use {out!r} ({exc}); give a writable "
                                   "folder") from None
        except RequestError as exc:
            self._configure_error = str(exc)
            log.error(f"configure failed: {exc}. Set a valid value (ros2 param set /{NODE_NAME} ...) "
                      "and configure again")
            return TransitionCallbackReturn.FAILURE
        except Exception as exc:  # never leave the node dead
            self._configure_error = f"{type(exc).__name__}: {exc}"
            log.error(f"configure failed: {type(exc).__name__}: {exc}")
            return TransitionCallbackReturn.FAILURE
        self._configure_error = ""
        self._output_dir = os.path.abspath(out)
        self._job.output_dir = self._output_dir
        topic = self._param("publish_topic")
        if self._pub is None:
            try:
                self._pub = self.create_lifecycle_publisher(ValueGridMsg, topic, LATCHED_QOS)
            except Exception as exc:
                log.error(f"configure failed: parameter publish_topic: cannot publish on {topic!r} ({exc}); "
                          "give a valid topic name (read-only: set it at launch)")
                return TransitionCallbackReturn.FAILURE
        self._abort.clear()
        self._configured = True
        log.info(f"configured: system={problem.dynamics.name} grid={list(problem.grid.shape)} "
                 f"solver={problem.solver_name} scheme={problem.settings.scheme} hash={h} "
                 f"output_dir={self._output_dir} topic={topic}")
        cached = self._job.load_cache(problem)
        if cached is not None:
            self._set_grid(cached)
        elif self._param("refine_on_startup"):
            if self._busy.acquire(blocking=False):
                self._running = f"startup refinement {h}"
                self._worker = threading.Thread(target=self._startup_worker, args=(problem,),
                                                name="refiner-startup", daemon=True)
                self._worker.start()
            else:
                log.warning("refine_on_startup: a refinement is already running; not starting another")
        else:
            log.info("no cached result and refine_on_startup is false: call ~/refine to refine")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """inactive -> active: activate the publisher and publish the current grid (if any;
        a refinement still running publishes when it finishes)."""
        ret = super().on_activate(state)
        self._active = True
        with self._grid_lock:
            grid = self._grid
        if grid is not None:
            self._publish(grid)
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """active -> inactive: stop publishing (refinements may still run and are kept)."""
        self._active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """inactive -> unconfigured: cancel a running refinement, drop the publisher and the grid."""
        self._stop_worker()
        self._configured = False
        if self._pub is not None:
            self.destroy_lifecycle_publisher(self._pub)
            self._pub = None
        with self._grid_lock:
            self._grid = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """any -> finalized: cancel a running refinement and stop."""
        self._stop_worker()
        self._active = False
        self._configured = False
        self._finalized = True
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """error processing -> unconfigured: cancel any refinement; the node can be configured again."""
        self.get_logger().error(f"error in state {state.label}; going back to unconfigured")
        self._stop_worker()
        self._active = False
        self._configured = False
        return TransitionCallbackReturn.SUCCESS

    def _stop_worker(self, timeout: float = 10.0) -> None:
        self._abort.set()
        w = self._worker
        if w is not None and w.is_alive() and w is not threading.current_thread():
            w.join(timeout)
            if w.is_alive():
                self.get_logger().warning(f"the refinement did not stop within {timeout:g} s of the cancel (the "
                                          "solver checks it once per iteration); exiting without it")
        self._worker = None

    def stop(self) -> None:
        """Cancel any running refinement (used by main() before destroying the node)."""
        self._stop_worker()

    # ------------------------------------------------------------ refinement
    def _startup_worker(self, problem: RefineProblem) -> None:
        try:
            out = self._refine(problem, force=False, progress=None, origin="startup")
            self.get_logger().info(f"startup refinement: {CODE_NAMES[out.code]} {out.msg}".rstrip())
        except Exception:  # never kill the process from a worker
            self.get_logger().error("startup refinement crashed:\n" + traceback.format_exc())
        finally:
            self._running = ""
            self._busy.release()

    def _refine(self, problem: RefineProblem, force: bool, progress, origin: str,
                solve_kwargs: dict | None = None) -> Outcome:
        """Serve ``problem`` with the refinement job (cache or solve, :class:`RefinementJob`) and serve its
        grid when the outcome is OK. The caller holds ``self._busy``."""
        if not self._configured:
            return Outcome(FAILED, f"node is not configured; trigger the lifecycle transition "
                                   f"'configure' of /{NODE_NAME} first", problem_hash=problem.problem_hash())
        out, vg = self._job.run(problem, force, progress, origin, solve_kwargs, keeping=self._current_hash())
        if vg is not None:
            self._set_grid(vg)
        return out

    def _current_hash(self) -> str:
        with self._grid_lock:
            return str(self._grid.meta.get("problem_hash", "")) if self._grid is not None else ""

    def _set_grid(self, vg: ValueGrid) -> None:
        """Make ``vg`` the served grid and publish it (not again if it is the same grid)."""
        with self._grid_lock:
            cur = self._grid
            same = cur is not None and all(cur.meta.get(k) == vg.meta.get(k)
                                           for k in ("problem_hash", "produced_at"))
            self._grid = vg
        if same:
            return
        if self._active:
            self._publish(vg)

    def _publish(self, vg: ValueGrid) -> None:
        pub = self._pub
        if pub is None:
            return
        produced = float(vg.meta.get("produced_at", time.time()))
        sec = int(produced)
        stamp = TimeMsg(sec=sec, nanosec=min(int((produced - sec) * 1e9), 999_999_999))
        msg = value_grid_to_msg(vg, stamp=stamp)
        pub.publish(msg)
        self.get_logger().info(f"published value grid {msg.problem_hash} shape={list(msg.shape)} "
                               f"kernel_cells={msg.kernel_cells} certified={msg.certified}")

    def _serve(self, req, progress, origin: str) -> Outcome:
        """Shared body of the service and the action (caller holds ``self._busy``)."""
        if not self._configured:
            return Outcome(FAILED, f"node is not configured; trigger the lifecycle transition "
                                   f"'configure' of /{NODE_NAME} first")
        try:
            base = self._problem_from_parameters()
            problem = problem_for_request(base, req.solver, req.scheme, req.eps, req.grid_shape)
        except RequestError as exc:
            self.get_logger().warning(f"{origin}: INVALID_REQUEST: {exc}")
            return Outcome(INVALID_REQUEST, str(exc))
        self._running = f"{origin} {problem.problem_hash()}"
        return self._refine(problem, bool(req.force), progress, origin)

    # ------------------------------------------------------------ obstacles
    def _on_obstacles(self, msg) -> None:
        """Check the form of an obstacle change and queue it (applied by the obstacle worker)."""
        try:
            change = parse_obstacle_change(msg.data)
        except RequestError as exc:
            self.get_logger().error(f"obstacles: ignoring a message: {exc}")
            return
        self._obstacle_jobs.put((change, None))

    def _on_obstacles_service(self, req, resp):
        """``~/obstacles`` service: the same change, answered when it is applied (in queue order)."""
        try:
            change = parse_obstacle_change(req.change_json)
        except RequestError as exc:
            self.get_logger().error(f"obstacles service: INVALID_REQUEST: {exc}")
            out, names = Outcome(INVALID_REQUEST, str(exc)), []
        else:
            done = threading.Event()
            box = {}
            self._obstacle_jobs.put((change, (done, box)))
            done.wait()
            out, names = box["out"], box["names"]
        resp.error_code, resp.error_msg = out.code, out.msg
        resp.problem_hash, resp.output_path, resp.from_cache = out.problem_hash, out.output_path, bool(out.from_cache)
        resp.kernel_cells, resp.hamiltonians = int(out.kernel_cells), int(out.hamiltonians)
        resp.wall_time = float(out.wall_time)
        resp.obstacles = list(names)
        return resp

    def _obstacle_worker(self) -> None:
        while True:
            change, reply = self._obstacle_jobs.get()
            try:
                out = self._apply_obstacles(change)
            except Exception as exc:  # never kill the worker
                self.get_logger().error("obstacles: unexpected error:\n" + traceback.format_exc())
                out = Outcome(FAILED, f"unexpected error: {type(exc).__name__}: {exc}")
            if reply is not None:
                done, box = reply
                box["out"], box["names"] = out, self._obstacle_names()
                done.set()

    def _obstacle_names(self) -> list:
        if self._obstacles is not None:
            return [o.name for o in self._obstacles]
        try:
            return [o.name for o in self._problem_from_parameters().obstacles()]
        except Exception:
            return []

    def _apply_obstacles(self, change: dict) -> Outcome:
        log = self.get_logger()
        kind, items = next(iter(change.items()))
        with self._busy:
            self._running = f"obstacles {kind}"
            try:
                if not self._configured:
                    log.error(f"obstacles {kind}: the node is not configured; change ignored")
                    return Outcome(FAILED, f"node is not configured; trigger the lifecycle transition "
                                           f"'configure' of /{NODE_NAME} first")
                try:
                    base = self._problem_from_parameters()
                except RequestError as exc:
                    log.error(f"obstacles {kind}: {exc}; change ignored")
                    return Outcome(FAILED, str(exc))
                if base.nominal["type"] != "obstacles":
                    msg = (f"the problem's nominal.type is {base.nominal['type']!r}; run-time obstacles need "
                           "nominal.type obstacles")
                    log.error(f"obstacles {kind}: {msg}; change ignored")
                    return Outcome(INVALID_REQUEST, msg)
                current = base.obstacles()
                try:
                    new_list = changed_obstacles(current, change)
                except RequestError as exc:
                    log.error(f"obstacles {kind}: {exc}; change ignored")
                    return Outcome(INVALID_REQUEST, str(exc))
                new = base.with_obstacles(new_list)
                with self._grid_lock:
                    served = self._grid
                warm = obstacle_warm_start(served, base, new) if kind == "add" else None
                origin = f"obstacles {kind}" + (f" (warm-started from {base.problem_hash()})" if warm else "")
                out = self._refine(new, force=False, progress=None, origin=origin, solve_kwargs=warm)
                if out.code == OK:
                    self._obstacles = new_list
                    log.info(f"obstacles {kind}: now {[o.name for o in new_list]}; grid {out.problem_hash} "
                             f"({'from cache' if out.from_cache else f'{out.hamiltonians} Hamiltonians'})")
                else:
                    log.error(f"obstacles {kind}: {CODE_NAMES[out.code]}: {out.msg}; the obstacles stay "
                              f"{[o.name for o in current]}")
                return out
            finally:
                self._running = ""

    # ------------------------------------------------------------ service
    def _on_service(self, req, resp):
        if not self._busy.acquire(blocking=False):
            return Outcome(BUSY, f"busy: {self._running or 'a refinement'} is running; retry when it "
                                 "is done (or cancel the action goal)").fill(resp)
        try:
            out = self._serve(req, None, "service")
        except Exception as exc:
            self.get_logger().error("service: unexpected error:\n" + traceback.format_exc())
            out = Outcome(FAILED, f"unexpected error: {type(exc).__name__}: {exc}")
        finally:
            self._running = ""
            self._busy.release()
        return out.fill(resp)

    # ------------------------------------------------------------ action
    def _on_goal(self, goal) -> GoalResponse:
        if self._busy.locked():
            self.get_logger().warning(f"action: goal rejected, busy: {self._running or 'a refinement'} "
                                      "is running")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        return CancelResponse.ACCEPT

    def _on_execute(self, goal_handle):
        result = RefineAction.Result()
        if not self._busy.acquire(blocking=False):
            goal_handle.abort()
            return Outcome(BUSY, f"busy: {self._running or 'a refinement'} is running; retry when it "
                                 "is done").fill(result)
        t0 = time.perf_counter()
        try:
            out = self._serve(goal_handle.request, self._make_feedback(goal_handle, t0), "action")
        except Exception as exc:
            self.get_logger().error("action: unexpected error:\n" + traceback.format_exc())
            out = Outcome(FAILED, f"unexpected error: {type(exc).__name__}: {exc}")
        finally:
            self._running = ""
            self._busy.release()
        if out.code == OK:
            goal_handle.succeed()
        elif out.code == CANCELED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return out.fill(result)

    @staticmethod
    def _make_feedback(goal_handle, t0: float):
        """Progress callback: feedback at most every FEEDBACK_PERIOD s; False on cancel."""
        state = {"last": None, "hamiltonians": 0}

        def progress(stats):
            state["hamiltonians"] += int(stats.hamiltonians)
            if goal_handle.is_cancel_requested:
                return False
            now = time.perf_counter()
            if state["last"] is None or now - state["last"] >= FEEDBACK_PERIOD:
                state["last"] = now
                fb = RefineAction.Feedback()
                fb.iteration = int(stats.iteration)
                fb.active_cells = int(stats.active_cells)
                fb.leaky_cells = int(stats.leaky_cells)
                fb.kernel_cells = int(stats.kernel_cells)
                fb.hamiltonians = state["hamiltonians"]
                fb.elapsed = now - t0
                goal_handle.publish_feedback(fb)
            return True

        return progress


def main(args: list[str] | None = None) -> int:
    """Run the ``refiner`` node until SIGINT/SIGTERM (the running solver is canceled first); returns the exit
    code."""
    user_log_dir = os.environ.get("ROS_LOG_DIR") or None
    return run_node(NODE_NAME, lambda: RefinerNode(user_log_dir=user_log_dir), args,
                    on_exit=lambda node: node.stop(),
                    executor_factory=lambda: MultiThreadedExecutor(num_threads=4))


if __name__ == "__main__":
    sys.exit(main())
