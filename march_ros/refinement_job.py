"""One refinement request served without ROS: cache policy, solve, certify, save, and its outcome.

:class:`RefinementJob` is the refiner node's job (march_ros/nodes/refiner_node.py wraps it in a lifecycle
node, its service and its action). Given a :class:`~march_ros.problem.RefineProblem` it

1. reloads ``<output_dir>/<problem hash>.npz`` when that file holds a certified, converged result of the
   same problem, and certifies it again from its values (the file's flag is not trusted); a corrupt,
   foreign or failing file is logged and recomputed;
2. else solves the problem (cancelled when ``abort`` is set or ``progress`` returns False), and turns the
   result into an :class:`Outcome`: ``NO_VALID_CBF`` for an empty kernel or a failed certificate, ``FAILED``
   for a refinement that did not converge or could not be written, ``CANCELED``, or ``OK`` with the saved
   file. Only an ``OK`` outcome carries a grid; nothing else is ever served.

The outcome codes are those of ``march_ros/srv/Refine`` (the node checks that they match).
"""
from __future__ import annotations

import logging
import os
import threading
import time
import traceback
from dataclasses import dataclass

import numpy as np

from .problem import RefineProblem
from .solvers import Cancelled
from .value_grid import ValueGrid

__all__ = ["RefinementJob", "Outcome", "obstacle_warm_start", "OK", "BUSY", "INVALID_REQUEST", "NO_VALID_CBF", "CANCELED", "FAILED",
           "CODE_NAMES"]

OK, BUSY, INVALID_REQUEST, NO_VALID_CBF, CANCELED, FAILED = range(6)
CODE_NAMES = {OK: "OK", BUSY: "BUSY", INVALID_REQUEST: "INVALID_REQUEST",
              NO_VALID_CBF: "NO_VALID_CBF", CANCELED: "CANCELED", FAILED: "FAILED"}


@dataclass
class Outcome:
    """What one refinement request ended with (fills a Refine response / result)."""

    code: int
    msg: str = ""
    kernel_cells: int = 0
    hamiltonians: int = 0
    iterations: int = 0
    wall_time: float = 0.0
    problem_hash: str = ""
    output_path: str = ""
    from_cache: bool = False

    def fill(self, out):
        """Copy the fields into a Refine response / action result ``out`` and return it."""
        out.error_code = int(self.code)
        out.error_msg = self.msg
        out.kernel_cells = int(self.kernel_cells)
        out.hamiltonians = int(self.hamiltonians)
        out.iterations = int(self.iterations)
        out.wall_time = float(self.wall_time)
        out.problem_hash = self.problem_hash
        out.output_path = self.output_path
        out.from_cache = bool(self.from_cache)
        return out


def obstacle_warm_start(served: ValueGrid | None, base: RefineProblem, new: RefineProblem) -> dict | None:
    """The solve arguments that warm-start ``new`` (``base`` with obstacles added) from the served grid.

    ``V0 = min(V_served, l_new)``, the march from the cells that changed, with the served grid's band floor;
    None (refine from the failure margin) unless ``served`` is the result of ``base``.
    """
    if served is None or served.meta.get("problem_hash") != base.problem_hash():
        return None
    floor = float((served.meta.get("settings") or {}).get("band_floor", 0.0))
    return {"initial_values": np.minimum(served.values, new.initial_values()),
            "warm_from": served.values, "warm_floor": floor}


class RefinementJob:
    """Serve refinement requests from a cache folder (see the module docstring).

    Args:
        output_dir: where results are cached and written (``<problem hash>.npz``).
        logger: anything with ``info``, ``warning`` and ``error`` (an rclpy logger, a ``logging.Logger``).
        abort: an event that cancels a running solve when set (shared with the node's shutdown).
    """

    def __init__(self, output_dir: str, logger=None, abort: threading.Event | None = None):
        self.output_dir = output_dir
        self.log = logger if logger is not None else logging.getLogger("march_ros.refinement_job")
        self.abort = abort if abort is not None else threading.Event()
        #: the certifier of the last grid certified here (an IncrementalCertifier: the next grid on the same
        #: grid and system, e.g. after an obstacle appeared, re-evaluates only the cells whose stencil changed)
        self.certifier = None

    def _certifier_for(self, problem: RefineProblem):
        """The kept certifier when it fits ``problem``, else a new one (kept only when it can reuse work)."""
        if problem.certifier_matches(self.certifier):
            return self.certifier
        cert = problem.certifier()
        self.certifier = cert if cert.incremental else None
        return cert

    def cache_path(self, problem_hash: str) -> str:
        """The result file of the problem with hash ``problem_hash``."""
        return os.path.join(self.output_dir, f"{problem_hash}.npz")

    def load_cache(self, problem: RefineProblem) -> ValueGrid | None:
        """The cached good result of ``problem``, or None (corrupt or failing files are logged and ignored)."""
        h = problem.problem_hash()
        path = self.cache_path(h)
        if not os.path.exists(path):
            return None
        t0 = time.perf_counter()
        try:
            vg = ValueGrid.load(path)
        except (ValueError, OSError) as exc:
            self.log.warning(f"cache file rejected, recomputing: {exc}")
            return None
        meta = vg.meta
        if meta.get("problem_hash") != h or not meta.get("certified") or \
                meta.get("stop_reason") not in ("converged", "no_leaks") or vg.grid.shape != problem.grid.shape:
            self.log.warning(
                f"cache file rejected, recomputing: {path} is for problem {meta.get('problem_hash')!r} "
                f"(certified={meta.get('certified')}, stop_reason={meta.get('stop_reason')!r}), "
                f"expected a certified result of {h}")
            return None
        # the failure-side depth the result was certified to (the solver deepens its floor at a stop); a file
        # claiming less is no loophole: the certificate fails a failure side thinner than its values need
        floor = max(float((meta.get("settings") or {}).get("band_floor") or 0.0),
                    float((meta.get("certificate") or {}).get("below") or 0.0))
        # the file's flag is not trusted: certified again here
        cert = problem.certify(vg.values, floor, certifier=self._certifier_for(problem))
        if not cert.passed:
            self.log.warning(f"cache file rejected, recomputing: {path} does not pass the certificate "
                             f"({'; '.join(cert.reasons())})")
            return None
        self.log.info(f"reloaded from cache {path} (hash {h}, kernel_cells {vg.kernel_cells}, "
                      f"certified again: {cert.band_cells} cells, load {time.perf_counter() - t0:.3f} s)")
        return vg

    @staticmethod
    def outcome_from_grid(vg: ValueGrid, path: str, from_cache: bool) -> Outcome:
        """The ``OK`` outcome of a served grid ``vg`` (its statistics from the file's metadata)."""
        m = vg.meta
        return Outcome(OK, "", vg.kernel_cells, int(m.get("hamiltonians", 0)), int(m.get("iterations", 0)),
                       float(m.get("wall_time", 0.0)), str(m.get("problem_hash", "")), path, from_cache)

    def run(self, problem: RefineProblem, force: bool = False, progress=None, origin: str = "request",
            solve_kwargs: dict | None = None, keeping: str = "") -> tuple[Outcome, ValueGrid | None]:
        """Serve ``problem`` from the cache (unless ``force``) or solve it.

        ``progress(stats)`` is called per iteration (False cancels); ``solve_kwargs`` go to
        :meth:`RefineProblem.solve` (a warm start); ``keeping`` names the grid that stays served when this
        one fails (for the log). Returns ``(outcome, grid)``; the grid is None unless the outcome is OK.
        """
        log = self.log
        h = problem.problem_hash()
        path = self.cache_path(h)
        if not force:
            cached = self.load_cache(problem)
            if cached is not None:
                return self.outcome_from_grid(cached, path, True), cached
        log.info(f"{origin}: refinement started: hash={h} grid={list(problem.grid.shape)} "
                 f"solver={problem.solver_name} scheme={problem.settings.scheme}")
        t0 = time.perf_counter()
        last = {"stats": None}

        def on_iteration(stats):
            last["stats"] = stats
            if self.abort.is_set():
                return False
            if progress is not None and progress(stats) is False:
                return False
            return True

        try:
            result = problem.solve(progress=on_iteration, certifier=self._certifier_for(problem),
                                   **(solve_kwargs or {}))
        except Cancelled:
            st = last["stats"]
            it = (st.iteration + 1) if st is not None else 0
            log.info(f"{origin}: refinement {h} canceled at iteration {it}")
            return Outcome(CANCELED, f"canceled at iteration {it}", kernel_cells=st.kernel_cells if st else 0,
                           iterations=it, wall_time=time.perf_counter() - t0, problem_hash=h), None
        except Exception as exc:
            log.error(f"{origin}: refinement {h} failed:\n{traceback.format_exc()}")
            return Outcome(FAILED, f"refinement failed: {type(exc).__name__}: {exc}",
                           wall_time=time.perf_counter() - t0, problem_hash=h), None
        s = result.summary()
        out = Outcome(OK, "", result.kernel_cells, result.hamiltonians, len(result.iterations),
                      result.wall_time, h)
        cert = result.certificate
        if result.stop_reason == "empty_kernel" or result.kernel_cells == 0:
            out.code, out.msg = NO_VALID_CBF, "no valid CBF: the viability kernel is empty"
        elif not result.succeeded:
            out.code = FAILED
            out.msg = (f"refinement did not converge (stop_reason {result.stop_reason!r} after "
                       f"{len(result.iterations)} iterations); raise solver.max_iterations")
        elif cert is not None and not cert.passed:
            out.code = NO_VALID_CBF
            out.msg = (f"no valid CBF: the certificate failed ({'; '.join(cert.reasons())}); try a finer grid, "
                       "another scheme or check certificate.tol")
        if out.code != OK:
            log.error(f"{origin}: {CODE_NAMES[out.code]}: {out.msg}; keeping the last good grid "
                      f"({keeping or 'none'})")
            return out, None
        vg = problem.value_grid(result)
        vg.meta["produced_at"] = time.time()
        try:
            vg.save(path)
        except Exception as exc:
            out.code = FAILED
            out.msg = (f"could not write {path} ({exc}); set output_dir to a writable folder. "
                       "The last good grid stays published")
            log.error(f"{origin}: {out.msg}")
            return out, None
        out.output_path = path
        log.info(f"{origin}: refinement done: hash={h} stop_reason={s['stop_reason']} "
                 f"kernel_cells={s['kernel_cells']} iterations={s['iterations']} "
                 f"wall_time={s['wall_time']:.3f} s certified=True -> {path}")
        return out, vg
