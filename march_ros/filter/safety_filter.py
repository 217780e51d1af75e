"""The fail-closed safety filter over a swappable value grid (no ROS).

:class:`SafetyFilter` is the logic the ROS filter node wraps; it is FAIL-CLOSED:
every fault (reasons in :data:`FAULT_REASONS`) publishes a fallback control,
never the unchecked nominal one. With ``hold_time > 0`` every command also
passes the sampled-data condition over its hold (:meth:`SafetyFilter.hold_check`,
docs/filter.md).

Fallback control (``fallback_mode="safest"``, the default): the grid's safest
control. With ``lookahead_horizon > 0`` (default 0.3 s) it is the first piece
of the best bang-bang sequence over that horizon, scored by
``min(min_s l(x(s)), V(x(T)))`` on the grid's own model
(:class:`~march_ros.filter.lookahead.LookaheadPlanner`: the dynamic programming
principle of the viability value over a finite step instead of an
infinitesimal one); with ``lookahead_horizon = 0`` it is the one-step HJ
control ``argmax_u gradV(x) . g(x) u`` over the box, i.e. bang-bang per
component, evaluated at the best state known (the state itself; a stale
state; a state outside the grid clamped to the grid box). The one-step control
also seeds the planner (ties keep it). Gradient components
below 1% of the grid's largest gradient count as zero (outside the refinement
band the values are clipped flat and their gradient is solver residual).
Components whose coefficient is zero (no preference) and the case where no gradient is
available at all (no grid yet, NaN state) use the *blind* fallback: the
configured ``fallback_command``, else the midpoint of the control bounds of the
configured system (for cruise that is u = 0 N: keep the current relative
velocity, which at a start inside the kernel with v = 0 keeps the gap; a hard
brake would instead drive the gap out of 40..60 m within a few seconds).
``fallback_mode="command"`` always publishes ``fallback_command``.

The QP itself is :mod:`march_ros.filter.qp`.
"""
from __future__ import annotations

import math
import re
import time
from collections import deque
from itertools import islice
from dataclasses import dataclass, field

import numpy as np

from ..certificate import certify_value_grid
from ..systems import make_system
from ..value_grid import ValueGrid
from .lookahead import LookaheadPlanner
from .qp import CachedOsqpQp, FilterSolution, _Box, _Prepared, _precheck, cbf_qp_filter
from .value_function import ValueFunction

#: the most integration steps the fallback planner may take over its horizon (``lookahead_horizon / lookahead_dt``)
LOOKAHEAD_MAX_STEPS = 100
#: the largest Hamiltonian tolerance a grid's certificate may ask for before the filter uses it
MAX_CERTIFICATE_TOL = 1e-3
#: a nominal command entry beyond this many times the largest control bound (at least 1) is bad input (a units
#: or overflow error upstream), not a QP to solve: the QP's numbers overflow far before the float range ends
NOMINAL_LIMIT_FACTOR = 1e6

__all__ = ["MAX_CERTIFICATE_TOL", "FilterConfig", "Decision", "SafetyFilter", "FAULT_REASONS", "NORMAL_REASONS",
           "hold_time_for"]


def hold_time_for(command_timeout: float, rate: float) -> float:
    """The filter's ``hold_time`` for a plant that keeps its last command for ``command_timeout`` s.

    When the loop stalls, the plant applies the last command until its watchdog takes over: for
    ``command_timeout`` s after it arrived, then one more period, and the command arrived up to two
    periods after the state it was computed from. So one command can drive the plant for
    ``command_timeout + 3 / rate`` s from that state, and the filter checks it over that hold
    (docs/filter.md, "Sampled data"). A shorter hold is enough only while the loop never stalls.
    """
    return float(command_timeout) + 3.0 / float(rate)


#: Reasons of fail-closed outcomes (the fallback control is published).
FAULT_REASONS = ("no_grid", "bad_input", "stale_state", "stale_nominal", "state_outside_grid", "qp_infeasible",
                 "qp_failed")
#: Reasons of normal outcomes: the nominal control was safe ("inactive") or the QP changed it ("ok").
NORMAL_REASONS = ("inactive", "ok")
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf")
BACKENDS = ("osqp_cached", "qpsolvers")
FALLBACK_MODES = ("safest", "command")


@dataclass
class FilterConfig:
    """Settings of :class:`SafetyFilter`; :meth:`validate` names the bad field.

    Attributes:
        gamma: class-K gain of the CBF constraint (1/s), >= 0.
        R_diag: diagonal of the QP cost weight (one entry > 0 per control); None = identity.
        state_timeout: a state older than this (s), or stamped more than this in the future, is stale.
        nominal_timeout: a nominal command received more than this many seconds ago is stale: the
            filter then filters the blind fallback command instead (reason ``stale_nominal``).
        fallback_command: blind fallback control (see module docstring); None = bounds midpoint.
        fallback_mode: "safest" (bang-bang from the grid) or "command" (always fallback_command).
        margin: CBF offset; the filter keeps ``V - margin >= 0`` (same units as the values).
        hold_time: the longest time (s) one published command can drive the plant from the state it was
            computed from: the plant's command timeout (it keeps the last command that long when the loop
            stalls) plus its period plus the worst loop latency. > 0 turns on the sampled-data condition
            (:meth:`SafetyFilter.hold_check`, docs/filter.md); 0 = the continuous-time constraint only.
        predict_state: a state measured ``state_age`` > 0 s ago is first predicted to the present on
            the grid's model (undisturbed) with the controls this filter returned since, each from the
            time it returned it (:meth:`SafetyFilter.predicted_state`); the QP, the hold check and the
            fallbacks then work from the prediction. Where those controls are not all known (before the
            first, a control older than ``hold_time``, nothing published), the measured state is used.
            False = always the measured state.
        backend: "osqp_cached" or "qpsolvers".
        system: expected system name (grids of another system are refused); None = the system of the
            first grid accepted (later grids of another system or other parameters are refused).
        system_params: its parameters (for the control bounds before a grid arrives).
        disturbance_lo, disturbance_hi: the plant's disturbance box (one entry per disturbance input
            each), replacing the one the system declares; None = the declared box. A grid whose box
            does not contain it is refused. Needs ``system``.
        lookahead_horizon: horizon (s) of the fallback planner
            (:class:`~march_ros.filter.lookahead.LookaheadPlanner`) that chooses the "safest"
            control when the QP is infeasible or failed, the state is stale or outside the grid;
            0 = the one-step bang-bang control ``argmax_u gradV . g u``.
        lookahead_segments: constant pieces of the planner's bang-bang sequences (1..4).
        lookahead_dt: largest integration step (s) of the planner's prediction.
        require_certified: refuse grids whose ``certified`` flag (``meta["certified"]``) is not
            true, and grids whose certificate, recomputed from their values
            (:func:`~march_ros.certificate.certify_value_grid`, tolerance at most
            :data:`MAX_CERTIFICATE_TOL`), fails (the ROS node always requires both; hand-made
            grids in tests may opt out).
    """

    gamma: float = 1.0
    R_diag: tuple | None = None
    state_timeout: float = 0.5
    nominal_timeout: float = 0.1
    fallback_command: tuple | None = None
    fallback_mode: str = "safest"
    margin: float = 0.0
    hold_time: float = 0.0
    predict_state: bool = True
    backend: str = "osqp_cached"
    system: str | None = "cruise"
    system_params: dict = field(default_factory=dict)
    disturbance_lo: tuple | None = None
    disturbance_hi: tuple | None = None
    lookahead_horizon: float = 0.3
    lookahead_segments: int = 3
    lookahead_dt: float = 0.1
    require_certified: bool = True

    def plant_system(self):
        """The configured system with the configured disturbance box (None without a system)."""
        if self.system is None:
            return None
        box = None if self.disturbance_lo is None else {"lo": list(self.disturbance_lo),
                                                        "hi": list(self.disturbance_hi)}
        return make_system(self.system, self.system_params, disturbance=box)

    def validate(self) -> None:
        if not (isinstance(self.gamma, (int, float)) and math.isfinite(self.gamma) and self.gamma >= 0):
            raise ValueError(f"gamma: must be a finite number >= 0, got {self.gamma!r}")
        if not (math.isfinite(self.state_timeout) and self.state_timeout > 0):
            raise ValueError(f"state_timeout: must be > 0 seconds, got {self.state_timeout!r}")
        if not (isinstance(self.nominal_timeout, (int, float)) and math.isfinite(self.nominal_timeout)
                and self.nominal_timeout > 0):
            raise ValueError(f"nominal_timeout: must be > 0 seconds, got {self.nominal_timeout!r}")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"margin: must be a finite number >= 0 (a negative margin lets the state leave the "
                             f"certified kernel), got {self.margin!r}")
        if not (isinstance(self.hold_time, (int, float)) and math.isfinite(self.hold_time)
                and 0 <= self.hold_time <= 1.0):
            raise ValueError(f"hold_time: must be 0 (off) or the longest time in seconds a command stays "
                             f"applied, at most 1 s, got {self.hold_time!r}")
        if not isinstance(self.predict_state, (bool, np.bool_)):
            raise ValueError(f"predict_state: must be true or false, got {self.predict_state!r}")
        if not (isinstance(self.lookahead_horizon, (int, float)) and math.isfinite(self.lookahead_horizon)
                and self.lookahead_horizon >= 0):
            raise ValueError(f"lookahead_horizon: must be a finite number of seconds >= 0 (0 = off), "
                             f"got {self.lookahead_horizon!r}")
        if isinstance(self.lookahead_segments, bool) or not isinstance(self.lookahead_segments, (int, np.integer)) \
                or not 1 <= self.lookahead_segments <= 4:
            raise ValueError(f"lookahead_segments: must be an integer 1..4, got {self.lookahead_segments!r}")
        if not (isinstance(self.lookahead_dt, (int, float)) and math.isfinite(self.lookahead_dt)
                and self.lookahead_dt > 0):
            raise ValueError(f"lookahead_dt: must be > 0 seconds, got {self.lookahead_dt!r}")
        steps = self.lookahead_horizon / self.lookahead_dt
        if steps > LOOKAHEAD_MAX_STEPS:
            raise ValueError(f"lookahead_dt: lookahead_horizon / lookahead_dt is {steps:.0f} steps, at most "
                             f"{LOOKAHEAD_MAX_STEPS} (the planner runs on the command path: 3,000 steps took 0.14 s "
                             "per fallback on cruise); raise lookahead_dt or shorten lookahead_horizon")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: unknown {self.backend!r}; choose one of {list(BACKENDS)}")
        if self.fallback_mode not in FALLBACK_MODES:
            raise ValueError(f"fallback_mode: unknown {self.fallback_mode!r}; choose one of {list(FALLBACK_MODES)}")
        if self.R_diag is not None:
            r = np.asarray(self.R_diag, dtype=float).reshape(-1)
            if r.size == 0 or not np.all(np.isfinite(r)) or np.any(r <= 0):
                raise ValueError(f"R_diag: entries must be finite and > 0, got {list(self.R_diag)}")
        if self.fallback_command is not None:
            fc = np.asarray(self.fallback_command, dtype=float).reshape(-1)
            if fc.size == 0 or not np.all(np.isfinite(fc)):
                raise ValueError(f"fallback_command: must be finite numbers, got {list(self.fallback_command)}")
        if self.fallback_mode == "command" and self.fallback_command is None:
            raise ValueError("fallback_command: required when fallback_mode is 'command'")
        if self.system is None and self.fallback_command is None:
            raise ValueError("system/fallback_command: give the system name (for the control bounds) "
                             "or a fallback_command, else there is no safe command before a grid arrives")
        if (self.disturbance_lo is None) != (self.disturbance_hi is None):
            raise ValueError("disturbance_lo/disturbance_hi: give both or neither")
        if self.disturbance_lo is not None and self.system is None:
            raise ValueError("disturbance_lo/disturbance_hi: need the system parameter (the box is that system's)")
        if self.system is not None:
            dyn = make_system(self.system, self.system_params)  # raises ValueError naming the field
            if self.disturbance_lo is not None:
                try:
                    self.plant_system()
                except ValueError as exc:
                    raise ValueError(f"disturbance_lo/disturbance_hi: {exc}") from None
            m = dyn.control_dim
            for name, val in (("fallback_command", self.fallback_command), ("R_diag", self.R_diag)):
                if val is not None and np.asarray(val).size != m:
                    raise ValueError(f"{name}: system '{self.system}' has {m} control(s), got "
                                     f"{np.asarray(val).size} entries")
            if self.fallback_command is not None:
                fc = np.asarray(self.fallback_command, dtype=float)
                if np.any(fc < dyn.control_lo) or np.any(fc > dyn.control_hi):
                    raise ValueError(f"fallback_command: {fc.tolist()} outside the control bounds "
                                     f"{np.asarray(dyn.control_lo).tolist()}..{np.asarray(dyn.control_hi).tolist()}")


@dataclass
class Decision:
    """One filter step's outcome (what the node publishes)."""

    u_safe: np.ndarray
    intervened: bool
    fallback: bool
    reason: str
    value: float
    constraint_slack: float
    qp_status: str
    compute_time: float
    u_nominal: np.ndarray
    state_age: float
    detail: str = ""
    #: message to log (set once per fault kind per episode and when an episode ends), else None
    log: str | None = None
    log_level: str = "warn"
    #: False when ``u_safe`` is the blind fallback (no grid, no usable state: nothing could check it)
    checked: bool = True


class _Active:
    """Everything derived from one accepted grid; replaced as a whole (atomic swap)."""

    __slots__ = ("vg", "vf", "dyn", "lo", "hi", "box", "tie", "R", "qp", "n", "m", "problem_hash", "grad_eps",
                 "planner")

    def __init__(self, vg, vf, dyn, lo, hi, tie, R, qp, planner=None):
        self.vg, self.vf, self.dyn, self.lo, self.hi, self.tie, self.R, self.qp = vg, vf, dyn, lo, hi, tie, R, qp
        self.planner = planner
        self.box = _Box(lo, hi)
        # gradient components below 1% of the largest one on the grid carry no control
        # preference (e.g. where the refined values are clipped flat outside the band their
        # gradient is solver residual ~1e-4): the fallback takes the tie command there
        self.grad_eps = 1e-2 * float(np.max(np.abs(vf._data[:, 1:]))) if vf._data.size else 0.0
        self.n, self.m = vf.ndim, lo.size
        self.problem_hash = str(vg.meta.get("problem_hash", "")) if isinstance(vg.meta, dict) else ""

    def bang_bang(self, dV, g) -> np.ndarray:
        """argmax_u gradV . g u over the box; components without preference take the tie command."""
        dV = np.where(np.abs(dV) <= self.grad_eps, 0.0, dV)
        return _Prepared(g.T @ dV, 0.0, self.box).best(self.tie)


class SafetyFilter:
    """Fail-closed CBF-QP filter over a swappable value grid (see module docstring).

    Args:
        config: :class:`FilterConfig` (validated here; ValueError names the field).
        value_grid: optional first grid.
    """

    def __init__(self, config: FilterConfig | None = None, value_grid: ValueGrid | None = None):
        self.config = config or FilterConfig()
        self.config.validate()
        cfg = self.config
        self._sys_dyn = cfg.plant_system()
        self._sys_name = cfg.system
        if cfg.fallback_command is not None:
            self._blind = np.asarray(cfg.fallback_command, dtype=float).reshape(-1)
        else:
            self._blind = 0.5 * (np.asarray(self._sys_dyn.control_lo, float)
                                 + np.asarray(self._sys_dyn.control_hi, float))
        self._active: _Active | None = None
        self.fault_counts = {r: 0 for r in FAULT_REASONS}
        self.grid_rejections = 0
        self.interventions = 0
        self.fallbacks = 0
        self.steps = 0
        self._episode: dict[str, int] = {}
        self._logged: set = set()
        self._last_u: np.ndarray | None = None
        #: (time, control) of what reached the plant, oldest first (None: nothing was published)
        self._returned: deque = deque()
        if value_grid is not None:
            self.set_grid(value_grid)

    # ---- grid -----------------------------------------------------------
    @property
    def has_grid(self) -> bool:
        return self._active is not None

    @property
    def episode_open(self) -> bool:
        """True while a fault episode lasts (faults since the last normal filtering step)."""
        return bool(self._episode)

    @property
    def open_faults(self) -> list:
        """The fault kinds of the open episode."""
        return sorted(self._episode)

    @property
    def problem_hash(self) -> str:
        a = self._active
        return a.problem_hash if a is not None else ""

    @property
    def value_function(self) -> ValueFunction | None:
        a = self._active
        return a.vf if a is not None else None

    @property
    def blind_fallback(self) -> np.ndarray:
        """The control published when there is no usable gradient (before any grid, NaN state)."""
        return self._blind.copy()

    def set_grid(self, vg: ValueGrid, verified: dict | None = None) -> str:
        """Validate ``vg`` and swap it in with one reference assignment.

        ``verified``: the verdict ``{passed, reasons}`` of the certificate recomputed from
        ``vg``'s values by a trusted process (the node's grid receiver); None: recomputed here.

        On any problem the current grid stays and ValueError (naming the field
        and the fix) is raised. Returns a one-line summary of the accepted grid.
        """
        try:
            active = self._build(vg, verified)
        except ValueError:
            self.grid_rejections += 1
            raise
        except Exception as exc:  # anything else is still a rejected grid, never a crash
            self.grid_rejections += 1
            raise ValueError(f"ValueGrid: cannot be used ({type(exc).__name__}: {exc})") from None
        self._active = active  # the atomic swap
        self._last_u = None
        if self._sys_dyn is None:  # system None: the first accepted grid's system (and parameters) from now on
            self._sys_dyn, self._sys_name = active.dyn, vg.system
        return (f"system={vg.system} shape={list(vg.grid.shape)} kernel_cells={vg.kernel_cells} "
                f"problem_hash={active.problem_hash or '-'}")

    def _build(self, vg: ValueGrid, verified: dict | None = None) -> _Active:
        cfg = self.config
        if not isinstance(vg, ValueGrid):
            raise ValueError(f"ValueGrid: expected a ValueGrid, got {type(vg).__name__}")
        if cfg.system is not None and vg.system != cfg.system:
            raise ValueError(f"ValueGrid.system: grid is for system {vg.system!r}, this filter controls "
                             f"{cfg.system!r}; publish a grid refined for {cfg.system!r} or set the system parameter")
        if cfg.system is None and self._sys_dyn is not None and vg.system != self._sys_name:
            raise ValueError(f"ValueGrid.system: grid is for system {vg.system!r}, this filter took "
                             f"{self._sys_name!r} from its first grid (system parameter empty); publish a grid "
                             f"refined for {self._sys_name!r}, or set the system parameter and configure again")
        if cfg.require_certified and not (isinstance(vg.meta, dict) and vg.meta.get("certified") is True):
            raise ValueError("ValueGrid.certified: the grid is not marked certified; the filter only uses "
                             "grids whose certificate passed (refine again, or fix the refiner)")
        try:
            own = make_system(vg.system, vg.system_params)  # the system with the class's own disturbance box
        except ValueError as exc:
            raise ValueError(f"ValueGrid.system/system_params_json: {exc}") from None
        if vg.disturbance_lo is not None and own.disturbance_dim and vg.disturbance_lo.size != own.disturbance_dim:
            raise ValueError(f"ValueGrid.disturbance_lo/disturbance_hi: have {vg.disturbance_lo.size} "
                             f"entries, system {vg.system!r} has {own.disturbance_dim} disturbance input(s)")
        try:
            dyn = vg.rebuild_system()  # with the disturbance box the grid was refined for
        except ValueError as exc:
            raise ValueError(f"ValueGrid.disturbance_lo/disturbance_hi: {exc}") from None
        if vg.grid.ndim != dyn.state_dim:
            raise ValueError(f"ValueGrid.shape: {vg.grid.ndim} axes, system {vg.system!r} has "
                             f"{dyn.state_dim} states")
        dyn.check_grid(vg.grid, "ValueGrid")  # its periodic axes, each over one period, whatever the mode
        # robust to every disturbance the system declares (the first grid, system parameter empty, too),
        # or to the box configured for the plant (checked by _match_system)
        if cfg.disturbance_lo is None:
            _contains_disturbance(dyn, own, "the system's own")
        if self._sys_dyn is not None:
            _match_system(vg, dyn, self._sys_dyn)
        box = vg.disturbance_box()
        if verified is not None and verified.get("disturbance", box) != box:
            raise ValueError(f"ValueGrid.disturbance_lo/disturbance_hi: the certificate verdict handed over is "
                             f"for the box {verified.get('disturbance')}, the grid carries {box}")
        m = dyn.control_dim
        lo = np.asarray(vg.control_lo, dtype=float).reshape(-1)
        hi = np.asarray(vg.control_hi, dtype=float).reshape(-1)
        if lo.size != m or hi.size != m:
            raise ValueError(f"ValueGrid.control_lo/control_hi: have {lo.size}/{hi.size} entries, system "
                             f"{vg.system!r} has {m} control(s)")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
            raise ValueError(f"ValueGrid.control_lo/control_hi: need finite bounds with lo <= hi, got "
                             f"{lo.tolist()} / {hi.tolist()}")
        vf = ValueFunction(vg)  # checks finite values and shape
        if not np.any(vg.values >= cfg.margin):
            raise ValueError(f"ValueGrid.values: no node has value >= {cfg.margin} (empty safe set); "
                             "refine with a larger domain or other bounds")
        tie = 0.5 * (lo + hi)
        if cfg.fallback_command is not None:
            fc = np.asarray(cfg.fallback_command, dtype=float).reshape(-1)
            if fc.size != m:
                raise ValueError(f"fallback_command: has {fc.size} entries, the grid's system has {m} control(s)")
            if np.any(fc < lo) or np.any(fc > hi):
                raise ValueError(f"fallback_command: {fc.tolist()} outside the grid's control bounds "
                                 f"{lo.tolist()}..{hi.tolist()}")
            tie = fc
        R = None
        if cfg.R_diag is not None:
            R = np.asarray(cfg.R_diag, dtype=float).reshape(-1)
            if R.size != m:
                raise ValueError(f"R_diag: has {R.size} entries, the grid's system has {m} control(s)")
        qp = CachedOsqpQp(lo, hi, R) if cfg.backend == "osqp_cached" else None
        planner = None
        if cfg.lookahead_horizon > 0 and cfg.fallback_mode == "safest":
            planner = LookaheadPlanner(dyn, vf, lo, hi, cfg.lookahead_horizon, cfg.lookahead_segments,
                                       cfg.lookahead_dt)
        if cfg.require_certified:  # the flag is a claim: the certificate is recomputed from the values
            verdict = verified
            if verdict is None:
                c, _ = certify_value_grid(vg, dyn, max_tol=MAX_CERTIFICATE_TOL)
                verdict = {"passed": c.passed, "reasons": c.reasons()}
            if not verdict.get("passed"):
                raise ValueError("ValueGrid.values: the certificate recomputed from the grid fails ("
                                 + "; ".join(verdict.get("reasons") or ["no verdict"]) + ")")
        return _Active(vg, vf, dyn, lo, hi, tie, np.diag(R) if R is not None else np.eye(m), qp, planner)

    # ---- filtering ------------------------------------------------------
    def filter(self, x, u_nom, state_age: float = 0.0, nominal_age: float = 0.0,
               now: float | None = None) -> Decision:
        """Filter one nominal control at state ``x`` measured ``state_age`` seconds ago. Never raises.

        ``x=None`` means no state was received yet (stale_state), ``u_nom=None``
        no nominal command yet (bad_input). A nominal received more than
        ``nominal_timeout`` s ago (``nominal_age``) is never used: the blind
        fallback command is filtered in its place (``stale_nominal``, a fault).
        ``now``: the present on the clock of the ages (the node's clock), for
        ``predict_state``; None = ``time.monotonic()``.
        """
        t0 = time.perf_counter()
        act = self._active  # one read: a concurrent swap cannot mix two grids
        self.steps += 1
        t_now = time.monotonic() if now is None else (float(now) if _isnum(now) else math.nan)
        if self._returned and t_now < self._returned[-1][0]:  # a clock that went back: the record no longer
            self._returned.clear()                              # lines up with the ages
        try:
            d = self._filter(act, x, u_nom, state_age, t0, nominal_age, t_now)
            if math.isfinite(t_now):
                # what reaches the plant: a checked control, or the unchecked blind fallback when the user
                # configured one (the node publishes it); else nothing is published (None: the plant's own
                # watchdog acts, which the filter does not know)
                published = d.checked or self.config.fallback_command is not None
                self._remember(t_now, d.u_safe if published else None)
            return d
        except Exception as exc:  # a bug must not crash the node nor fail open
            u = self._blind.copy()
            return self._fault(act, "qp_failed", u, math.nan, math.nan, "exception",
                               f"internal error {type(exc).__name__}: {exc}", t0,
                               np.full(u.size, math.nan), float(state_age) if _isnum(state_age) else math.nan)

    def _remember(self, t: float, u) -> None:
        """Record what reached the plant at ``t`` (None: unknown); keep what a state up to
        ``state_timeout`` old can need."""
        hist = self._returned
        hist.append((t, None if u is None else np.array(u, dtype=float)))
        while len(hist) > 1 and hist[1][0] <= t - self.config.state_timeout:
            hist.popleft()

    #: step (s) of the state prediction (midpoint rule on the time-averaged control of each step)
    PREDICTION_STEP = 0.01

    def predicted_state(self, dyn, x: np.ndarray, age: float, now: float) -> np.ndarray | None:
        """``x``, measured ``age`` s before ``now``, carried to ``now`` on ``dyn`` (undisturbed) with the
        controls this filter returned since; None when they do not cover the whole stretch.

        Each returned control drives the plant from the time it was returned until the next one, for at
        most ``hold_time`` (``state_timeout`` when the hold check is off): after that the plant's watchdog
        acts, unknown to the filter. Also unknown: the time before the first control recorded and a
        stretch where nothing was published. The stretch is cut into equal steps of at most
        :data:`PREDICTION_STEP`; each step is one midpoint-rule step with the time average of the controls
        over it (exact for a control-affine system to second order in the step, whatever the rate of
        the controls; exact on the double integrator when the controls change on step boundaries).
        """
        hist = self._returned
        if not (age > 0 and math.isfinite(age) and hist):
            return x
        start = now - age
        times = np.fromiter((t for t, _ in hist), float, len(hist))
        i0 = int(np.searchsorted(times, start, side="right")) - 1
        if i0 < 0:
            return None
        valid = self.config.hold_time if self.config.hold_time > 0 else self.config.state_timeout
        window = [u for _, u in islice(hist, i0, None)]
        # (times[i0 + 1:] lie in (start, now]: a clock that went back cleared the record)
        if any(u is None for u in window) or np.any(times[i0:] + valid < np.append(times[i0 + 1:], now)):
            return None
        us = np.stack(window)
        knots = np.concatenate(([start], times[i0 + 1:], [now]))
        integral = np.concatenate((np.zeros((1, us.shape[1])), np.cumsum(us * np.diff(knots)[:, None], axis=0)))
        n = max(1, int(math.ceil(age / self.PREDICTION_STEP - 1e-9)))
        edges = np.linspace(start, now, n + 1)
        cum = np.stack([np.interp(edges, knots, integral[:, j]) for j in range(us.shape[1])], axis=1)
        mean_u = np.diff(cum, axis=0) / np.diff(edges)[:, None]
        xp = np.array(x, dtype=float)
        h = age / n
        for u in mean_u:
            f, g = dyn.drift_and_input(xp)
            xm = xp + 0.5 * h * (f + g @ u)
            fm, gm = dyn.drift_and_input(xm)
            xp = xp + h * (fm + gm @ u)
        return xp

    def _filter(self, act, x, u_nom, state_age, t0, nominal_age=0.0, now=math.nan) -> Decision:
        cfg = self.config
        xa = _to_vec(x) if x is not None else None
        un = _to_vec(u_nom) if u_nom is not None else None
        age = float(state_age) if _isnum(state_age) else math.nan
        un_pub = un if un is not None else np.zeros(0)
        if act is None:
            return self._fault(None, "no_grid", self._blind.copy(), math.nan, math.nan, "",
                               "no value grid received yet", t0, un_pub, age)
        if x is None:
            return self._fault(act, "stale_state", self._blind.copy(), math.nan, math.nan, "",
                               "no state received yet", t0, un_pub, age)
        if u_nom is None:
            u, val = self._safest(act, xa) if abs(age) <= cfg.state_timeout else (self._blind.copy(), math.nan)
            return self._fault(act, "bad_input", u, val, math.nan, "", "no nominal command received yet",
                               t0, un_pub, age)
        x_ok = xa is not None and xa.size == act.n and bool(np.isfinite(xa).all())
        u_ok = un is not None and un.size == act.m and bool(np.isfinite(un).all())
        u_limit = NOMINAL_LIMIT_FACTOR * max(1.0, float(np.max(np.abs(np.concatenate([act.lo, act.hi])))))
        u_huge = u_ok and not bool(np.all(np.abs(un) <= u_limit))
        u_ok = u_ok and not u_huge
        age_ok = math.isfinite(age)
        if not (x_ok and u_ok and age_ok):
            problems = []
            if not x_ok:
                problems.append(f"state x must have {act.n} finite entries, got "
                                f"{xa.tolist() if xa is not None else repr(x)}")
            if u_huge:
                problems.append(f"nominal u must lie within {NOMINAL_LIMIT_FACTOR:g} times the largest control "
                                f"bound (|u| <= {u_limit:g}), got {un.tolist()}: check the nominal's units")
            elif not u_ok:
                problems.append(f"nominal u must have {act.m} finite entries, got "
                                f"{un.tolist() if un is not None else repr(u_nom)}")
            if not age_ok:
                problems.append(f"state age must be finite, got {state_age!r}")
            u = self._safest(act, xa) if (x_ok and age_ok and abs(age) <= cfg.state_timeout) else None
            return self._fault(act, "bad_input", self._blind.copy() if u is None else u[0],
                               u[1] if u else math.nan, math.nan, "", "; ".join(problems), t0, un_pub, age)
        if abs(age) > cfg.state_timeout:
            u, val = self._safest(act, xa)
            return self._fault(act, "stale_state", u, val, math.nan, "",
                               f"state is {age:.3f} s old (state_timeout {cfg.state_timeout} s)", t0, un, age)
        measured = xa
        if cfg.predict_state and age > 0 and math.isfinite(now):
            xp = self.predicted_state(act.dyn, xa, age, now)
            if xp is not None:  # (None: the controls since are not all known; the measured state is used)
                xa = xp
        if not act.vf.contains(xa):
            u, val = self._safest(act, xa)
            seen = (f"state {xa.tolist()}" if xa is measured else
                    f"state {measured.tolist()} carried {age:.3f} s to the present {xa.tolist()}")
            return self._fault(act, "state_outside_grid", u, val, math.nan, "",
                               f"{seen} outside the grid box {list(act.vf.grid.lo)}.."
                               f"{list(act.vf.grid.hi)}", t0, un, age)
        n_age = float(nominal_age) if _isnum(nominal_age) else math.inf
        stale_nominal = not abs(n_age) <= cfg.nominal_timeout
        if stale_nominal:  # never the stale nominal: the blind fallback command, filtered
            if cfg.fallback_mode == "command":
                return self._fault(act, "stale_nominal", self._blind.copy(), math.nan, math.nan, "",
                                   f"nominal command is {n_age:.3f} s old (nominal_timeout "
                                   f"{cfg.nominal_timeout} s)", t0, un_pub, age)
            un = np.asarray(act.tie, dtype=float).copy()
        V, dV = act.vf.value_and_gradient(xa)
        f, g = act.dyn.drift_and_input(xa)
        a = g.T @ dV
        b = float(dV @ f) + cfg.gamma * (V - cfg.margin)
        prep = _Prepared(a, b, act.box)
        sol = _precheck(un, prep)
        if sol is None:
            if act.qp is not None:
                sol = act.qp.solve(un, prep, self._last_u)
            else:
                sol = cbf_qp_filter(un, V, dV, f, g, act.lo, act.hi, cfg.gamma, act.R, self._last_u,
                                    margin=cfg.margin)
        if sol.success:
            self._last_u = sol.u  # the QP's own answer warm-starts the next QP
        if sol.success and cfg.hold_time > 0:
            # the sampled-data condition; toward the largest constraint slack in the box every step keeps the
            # continuous constraint satisfied. No passing control = infeasible: the same fallback as the QP's
            u_best = prep.best(act.tie)
            u_held = self.hold_check(act, xa, sol.u, u_best, V, (f, g))
            if u_held is None:
                sol = FilterSolution(u_best, "infeasible", False, prep.slack(u_best), "hold_check",
                                     f"sampled-data condition: no control between the QP's "
                                     f"{np.round(sol.u, 6).tolist()} and the safest {np.round(u_best, 6).tolist()} "
                                     f"keeps V - margin >= (1 - gamma s)(V(x) - margin) over hold_time "
                                     f"{cfg.hold_time:g} s")
            elif u_held is not sol.u:
                sol = FilterSolution(u_held, "held", True, prep.slack(u_held), "hold_check", "")
        if not sol.success:
            reason = "qp_infeasible" if sol.status == "infeasible" else "qp_failed"
            detail = sol.detail
            if stale_nominal:
                reason, detail = "stale_nominal", (f"nominal command is {n_age:.3f} s old (nominal_timeout "
                                                   f"{cfg.nominal_timeout} s); {detail}")
            if cfg.fallback_mode == "safest":
                u = act.bang_bang(dV, g)
                if act.planner is not None:
                    u, detail = self._plan(act, xa, u, detail)
            else:
                u = self._blind.copy()
            return self._fault(act, reason, u, V, prep.slack(u), sol.solver_status or sol.status,
                               detail, t0, un_pub if stale_nominal else un, age)
        u = sol.u
        if stale_nominal:
            return self._fault(act, "stale_nominal", u, V, sol.slack, sol.solver_status or sol.status,
                               f"nominal command is {n_age:.3f} s old (nominal_timeout {cfg.nominal_timeout} s): "
                               f"filtering the fallback command {np.round(act.tie, 6).tolist()} instead",
                               t0, un_pub, age)
        intervened = sol.status != "inactive" and bool((np.abs(u - un) > 1e-9 * np.maximum(1.0, np.abs(un))).any())
        if intervened:
            self.interventions += 1
        log = None
        if self._episode:
            log = (f"recovered: normal filtering resumed after {sum(self._episode.values())} fallback(s) "
                   f"({', '.join(f'{k} x{v}' for k, v in self._episode.items())})")
            self._episode = {}
            self._logged = set()
        return Decision(u, intervened, False, "ok" if intervened else "inactive", V, sol.slack,
                        sol.solver_status or sol.status, time.perf_counter() - t0, un, age,
                        log=log, log_level="info")

    #: fractions of the way from the QP's control to the safest one tried by :meth:`hold_check`
    HOLD_STEPS = np.linspace(0.0, 1.0, 9)

    def hold_check(self, act, xa, u, u_safe, V, fg=None) -> np.ndarray | None:
        """The control nearest to ``u`` on the segment to ``u_safe`` that passes the sampled-data condition.

        Held constant for ``s`` in {hold_time/2, hold_time}, predicted with the grid's model (one midpoint-rule
        step; its Euler half step for ``s = hold_time/2``),
        a control must keep ``V(x(s)) - margin >= (1 - gamma s)^+ (V(x) - margin) - tol``: the discrete-time
        counterpart of the QP constraint, evaluated on the grid's values at the predicted states instead of
        its gradient at ``x`` (so a kink of V inside the next hold, where the gradient at ``x`` does not see the
        constraint that takes over, is caught). ``u`` itself is tried first and returned unchanged (the same
        object) when it passes; otherwise the first of ``u + t (u_safe - u)``, ``t`` in :data:`HOLD_STEPS`,
        that passes; None when none does. ``fg``: ``(f(x), g(x))`` when the caller has them.
        """
        cfg = self.config
        v0 = float(V) - cfg.margin
        tol = 1e-9 * max(1.0, abs(v0))
        floor = [max(0.0, 1.0 - cfg.gamma * 0.5 * k * cfg.hold_time) * v0 - tol for k in (1, 2)]
        # the QP's control alone first (one state: the cheap scalar path), the segment only when it fails;
        # one midpoint-rule step over the hold (exact for the cruise double integrator), its half step
        # (explicit Euler) is the check at s = hold_time / 2
        dyn, vf, T = act.dyn, act.vf, float(cfg.hold_time)
        x0 = np.asarray(xa, float)
        f, g = dyn.drift_and_input(x0) if fg is None else fg
        xm = x0 + 0.5 * T * (f + g @ u)
        if vf.contains(xm) and vf.value(xm) - cfg.margin >= floor[0]:
            fm, gm = dyn.drift_and_input(xm)
            x1 = x0 + T * (fm + gm @ u)
            if vf.contains(x1) and vf.value(x1) - cfg.margin >= floor[1]:
                return u
        cands = u[None, :] + self.HOLD_STEPS[1:, None] * (np.asarray(u_safe, float) - u)[None, :]
        X0 = np.repeat(x0.reshape(1, -1), len(cands), axis=0)
        Xm = X0 + 0.5 * T * (f[None, :] + cands @ g.T)
        fm, gm = dyn.drift_and_input_batch(Xm)
        X1 = X0 + T * (fm + np.matmul(gm, cands[:, :, None])[:, :, 0])
        ok = np.ones(len(cands), dtype=bool)
        for k, X in enumerate((Xm, X1)):
            vs = vf.value(np.where(np.isfinite(X), X, 0.0)) - cfg.margin
            ok &= vf.contains_batch(X) & np.isfinite(vs) & (vs >= floor[k])
        idx = np.flatnonzero(ok)
        return cands[idx[0]].copy() if idx.size else None

    def _safest(self, act, xa):
        """(safest control at the best known state, value there) or the blind fallback."""
        if self.config.fallback_mode == "command" or act is None or xa is None or xa.size != act.n \
                or not np.all(np.isfinite(xa)):
            return self._blind.copy(), math.nan
        xc = act.vf.clamp(xa)
        V, dV = act.vf.value_and_gradient(xc)
        _, g = act.dyn.drift_and_input(xc)
        u = act.bang_bang(dV, g)
        if act.planner is not None:
            u = self._plan(act, xa, u, "")[0]
        return u, V

    @staticmethod
    def _plan(act, xa, u_bb, detail):
        """Lookahead fallback from the (unclamped) state, seeded with the one-step control."""
        u, best, own = act.planner.plan(xa, u_bb)
        return u, (f"{detail}; " if detail else "") + (
            f"lookahead {act.planner.horizon:g} s: predicted min(l, V(T)) {best:.3g} "
            f"(one-step control {own:.3g})")

    def _fault(self, act, reason, u, value, slack, qp_status, detail, t0, un, age) -> Decision:
        self.fault_counts[reason] += 1
        self.fallbacks += 1
        log = None
        # logged once per episode for each kind of fault and each kind of detail (numbers aside):
        # a NaN state and then a state of the wrong length in one episode are both logged
        key = (reason, _NUMBER.sub("#", detail)[:300])
        if key not in self._logged:
            log = (f"FAIL-CLOSED {reason}: {detail}; publishing fallback u={np.round(u, 6).tolist()} "
                   f"(fault #{self.fault_counts[reason]} of this kind; logged once per episode)")
            self._logged.add(key)
        self._episode[reason] = self._episode.get(reason, 0) + 1
        un_arr = un if un is not None else np.zeros(0)
        intervened = not (un_arr.size == u.size and bool((un_arr == u).all()))
        # no value at the state = nothing from the grid went into u: the blind fallback
        checked = not (isinstance(value, float) and math.isnan(value))
        return Decision(np.asarray(u, dtype=float), intervened, True, reason, value, slack, qp_status,
                        time.perf_counter() - t0, un_arr, age, detail=detail, log=log, log_level="warn",
                        checked=checked)

    def counters(self) -> dict:
        """Plain-data counters (for diagnostics)."""
        return {"steps": self.steps, "interventions": self.interventions, "fallbacks": self.fallbacks,
                "grid_rejections": self.grid_rejections, **self.fault_counts}


def _close(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-9, atol=1e-12))


def _contains_disturbance(dyn, ref, whose: str) -> None:
    """ValueError unless the disturbance box of ``dyn`` (the grid's) contains that of ``ref`` (nothing to
    contain when ``ref`` has no disturbance input or declares no bounds: a user system whose box comes
    from the problem file)."""
    if not ref.has_disturbance_input or ref.disturbance_dim == 0:
        return
    glo, ghi = (np.atleast_1d(np.asarray(b, dtype=float)) for b in (dyn.disturbance_lo, dyn.disturbance_hi))
    rlo, rhi = (np.atleast_1d(np.asarray(b, dtype=float)) for b in (ref.disturbance_lo, ref.disturbance_hi))
    if glo.shape != rlo.shape or np.any(glo > rlo + 1e-12 * np.abs(rlo)) or np.any(ghi < rhi - 1e-12 * np.abs(rhi)):
        raise ValueError(f"ValueGrid.disturbance_lo/disturbance_hi: the grid was refined for the disturbance box "
                         f"{glo.tolist()}..{ghi.tolist()}, which does not contain {whose} {rlo.tolist()}..{rhi.tolist()}; "
                         f"refine with system.disturbance covering it")


def _match_system(vg: ValueGrid, dyn, ref) -> None:
    """The grid must describe the filter's configured system ``ref``; ValueError names the field."""
    fix = f"publish a grid refined for the configured system ({ref.name}, {ref.params}) or configure that system"
    if set(dyn.params) != set(ref.params):
        raise ValueError(f"ValueGrid.system_params_json: parameters {sorted(dyn.params)} differ from the "
                         f"configured {sorted(ref.params)}; {fix}")
    for key in sorted(ref.params):
        if not _close(dyn.params[key], ref.params[key]):
            raise ValueError(f"ValueGrid.system_params_json: {key} = {dyn.params[key]!r}, the filter's "
                             f"system has {ref.params[key]!r}; {fix}")
    for name, got, want in (("control_lo", vg.control_lo, ref.control_lo),
                            ("control_hi", vg.control_hi, ref.control_hi)):
        if not _close(np.atleast_1d(got), np.atleast_1d(want)):
            raise ValueError(f"ValueGrid.{name}: {np.atleast_1d(got).tolist()}, the filter's system has "
                             f"{np.atleast_1d(want).tolist()}; {fix}")
    _contains_disturbance(dyn, ref, "the filter's system's")
    if list(vg.axis_names) != list(ref.axis_names):
        raise ValueError(f"ValueGrid.axis_names: {list(vg.axis_names)}, the filter's system has "
                         f"{list(ref.axis_names)}")
    ref.check_grid(vg.grid, "ValueGrid")  # the periodic axes, each over one period of the filter's system


def _isnum(v) -> bool:
    try:
        float(v)
        return True
    except (TypeError, ValueError):
        return False


def _to_vec(v) -> np.ndarray | None:
    try:
        return np.asarray(v, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
