"""bench/bench_stats.py: the helpers of the hj_reachability benchmarks (numpy only, no jax)."""
import importlib.util
import os

import numpy as np
import pytest

_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "bench", "bench_stats.py")
_spec = importlib.util.spec_from_file_location("bench_stats", _PATH)
bench_stats = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_stats)


def test_ratio_summary_pairs_rounds():
    s = bench_stats.ratio_summary([2.0, 3.0, 10.0], [1.0, 2.0, 4.0])
    assert s["rounds"] == 3
    assert s["median_of_ratios"] == pytest.approx(2.0)  # ratios 2, 1.5, 2.5
    assert s["ratio_of_minima"] == pytest.approx(2.0)
    assert s["ours_median"] == 3.0 and s["theirs_min"] == 1.0
    with pytest.raises(ValueError):
        bench_stats.ratio_summary([1.0], [1.0, 2.0])
    with pytest.raises(ValueError):
        bench_stats.ratio_summary([1.0], [0.0])


def test_hamiltonians_and_steps_of_a_fixed_step_solver():
    assert bench_stats.fixed_step_hamiltonians(640_625, 3, 10) == 19_218_750
    assert bench_stats.steps_in_chunk(0.1, 0.01) == 10  # 0.1 / 0.01 is 10.000000000000002 in floats
    assert bench_stats.steps_in_chunk(0.1, 0.03) == 4   # the last step is shortened
    assert bench_stats.steps_in_chunk(0.01, 0.03) == 1


def test_stability_needs_k_unchanged_chunks():
    crit = bench_stats.KernelStability(chunks=3, chunk=0.1, tol=None)
    v = np.array([1.0, 0.5, -1.0])
    shrunk = np.array([1.0, -0.1, -1.0])
    assert not crit.update(v, shrunk)       # the mask changed
    assert crit.unchanged == 0 and crit.kernel_cells == 1
    assert not crit.update(shrunk, shrunk)
    assert not crit.update(shrunk, shrunk)
    assert crit.update(shrunk, shrunk)      # 3 consecutive unchanged chunks
    assert not crit.update(shrunk, v)       # a change resets the count
    assert crit.unchanged == 0


def test_stability_with_a_rate_tolerance_over_the_kernel():
    crit = bench_stats.KernelStability(chunks=1, chunk=0.5, tol=1e-3)
    a = np.array([2.0, 1.0, -3.0])
    b = np.array([2.0, 1.0 - 1e-3, -4.0])    # kernel cell moves 2e-3 /s; the failure side is not judged
    assert not crit.update(a, b)
    assert crit.max_rate == pytest.approx(2e-3)
    c = b.copy()
    c[1] -= 1e-4
    assert crit.update(b, c)                 # 2e-4 /s < tol, mask unchanged
    assert "max |dV|/dt < 0.001" in crit.describe()


def test_an_empty_kernel_is_final():
    crit = bench_stats.KernelStability(chunks=5, chunk=0.1, tol=1e-3)
    assert crit.update(np.array([0.5, -1.0]), np.array([-0.5, -1.0]))
    assert crit.empty and crit.kernel_cells == 0


def test_thread_env_limits_numba_openmp_and_xla():
    """One thread: numba, OpenMP and XLA's Eigen on one thread, XLA flags already set kept; more
    threads: XLA left as it is."""
    thread_env = bench_stats.thread_env
    one = thread_env(1, {"XLA_FLAGS": "--xla_dump_to=/tmp/x", "PATH": "/bin"})
    assert one["NUMBA_NUM_THREADS"] == one["OMP_NUM_THREADS"] == "1"
    assert one["XLA_FLAGS"] == "--xla_dump_to=/tmp/x --xla_cpu_multi_thread_eigen=false"
    assert one["PATH"] == "/bin"
    two = thread_env(2, {})
    assert two["NUMBA_NUM_THREADS"] == "2" and "XLA_FLAGS" not in two
