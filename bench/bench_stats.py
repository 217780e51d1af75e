"""Helpers of the hj_reachability benchmarks that need numpy only (no jax), unit-tested in
test/test_bench_stats.py: the interleaved-ratio summary, the "stable kernel" criterion and
the Hamiltonian count of a fixed-step solver, and the environment of a process limited to N threads."""
from __future__ import annotations

import math
import os

import numpy as np

__all__ = ["ratio_summary", "KernelStability", "fixed_step_hamiltonians", "steps_in_chunk", "thread_env"]


def ratio_summary(ours: list[float], theirs: list[float]) -> dict:
    """Summary of paired timings taken round by round (``ours[i]`` and ``theirs[i]`` in round i):
    the median of the per-round ratios ``ours[i] / theirs[i]``, the ratio of the minima
    ``min(ours) / min(theirs)``, and both engines' median and minimum."""
    if len(ours) != len(theirs) or not ours:
        raise ValueError(f"ratio_summary: need the same number (> 0) of rounds, got {len(ours)} and {len(theirs)}")
    a, b = np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float)
    if np.any(b <= 0) or np.any(a <= 0):
        raise ValueError("ratio_summary: timings must be > 0")
    return {"rounds": int(a.size), "median_of_ratios": float(np.median(a / b)),
            "ratio_of_minima": float(a.min() / b.min()), "ours_median": float(np.median(a)),
            "ours_min": float(a.min()), "theirs_median": float(np.median(b)), "theirs_min": float(b.min())}


def fixed_step_hamiltonians(cells: int, stages: int, steps: int) -> int:
    """Hamiltonians of a solver that updates every cell at every RK stage: cells x stages x steps."""
    return int(cells) * int(stages) * int(steps)


def steps_in_chunk(chunk: float, dt: float) -> int:
    """CFL steps hj_reachability takes to advance ``chunk`` seconds with a constant step ``dt``
    (it shortens the last step to land on the target time)."""
    if dt <= 0 or chunk <= 0:
        raise ValueError("steps_in_chunk: chunk and dt must be > 0")
    return max(1, math.ceil(chunk / dt - 1e-9))


class KernelStability:
    """The "stable kernel" stopping rule of a fixed-step solver advanced in chunks of ``chunk``
    seconds (bench/hj_stable_kernel.py).

    After each chunk, :meth:`update` gets the values before and after it. The kernel is
    ``{V >= 0}``. The run is stable when the kernel mask has been identical after each of the
    last ``chunks`` chunks (compared with the mask before each of them, so ``chunks``
    consecutive unchanged chunks) and, when ``tol`` is given, the last chunk moved no kernel
    cell faster than ``tol`` (``max |V_after - V_before| / chunk < tol`` over ``{V_after >= 0}``,
    value units per second: the leak tolerance of our solvers). An empty kernel is final too
    (:attr:`empty`)."""

    def __init__(self, chunks: int, chunk: float, tol: float | None = None):
        if int(chunks) < 1:
            raise ValueError("KernelStability: chunks must be >= 1")
        if chunk <= 0:
            raise ValueError("KernelStability: chunk must be > 0")
        self.chunks, self.chunk, self.tol = int(chunks), float(chunk), tol
        self.unchanged = 0      # consecutive chunks without a change of the mask
        self.max_rate = math.inf  # max |dV| / chunk over the kernel after the last chunk
        self.kernel_cells = None
        self.empty = False

    def update(self, before: np.ndarray, after: np.ndarray) -> bool:
        """Record one chunk; return True when the run is stable (or the kernel is empty)."""
        b, a = np.asarray(before), np.asarray(after)
        kb, ka = b >= 0, a >= 0
        self.unchanged = self.unchanged + 1 if np.array_equal(kb, ka) else 0
        self.kernel_cells = int(np.count_nonzero(ka))
        self.empty = self.kernel_cells == 0
        if self.empty:
            self.max_rate = 0.0
            return True
        diff = np.abs(a[ka].astype(np.float64) - b[ka].astype(np.float64))
        self.max_rate = float(diff.max()) / self.chunk
        return self.stable

    @property
    def stable(self) -> bool:
        if self.empty:
            return True
        ok = self.unchanged >= self.chunks
        if self.tol is not None:
            ok = ok and self.max_rate < self.tol
        return ok

    def describe(self) -> str:
        rule = f"kernel mask unchanged over {self.chunks} consecutive chunks of {self.chunk:g} s"
        if self.tol is not None:
            rule += f" and max |dV|/dt < {self.tol:g} over the kernel in the last chunk"
        return rule


def thread_env(n: int, env: dict | None = None) -> dict:
    """Environment of a child process limited to ``n`` threads (read before numba and jax load):
    ``NUMBA_NUM_THREADS`` and ``OMP_NUM_THREADS``, and for ``n == 1`` also
    ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` (added to any flags already set)."""
    out = dict(os.environ if env is None else env, NUMBA_NUM_THREADS=str(n), OMP_NUM_THREADS=str(n))
    if n == 1:
        out["XLA_FLAGS"] = (out.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()
    return out
