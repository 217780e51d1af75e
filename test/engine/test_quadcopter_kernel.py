"""Quadcopter kernel from l under the first-order scheme: non-empty, no leaky cell, close to ENO2.

With local Lax-Friedrichs dissipation the first-order scheme eroded this kernel to 0 cells (the
LF term lowers every local maximum of V in v_z and omega, even at hover states that a control
holds still). ``dissipation: auto`` gives the first-order scheme the upwind Hamiltonian, which
keeps it (the certificate does not decide the kernel's edge cells under upwind dissipation, so
these runs are not certified). Measured on this grid (config/quadcopter.yaml otherwise: RK1, CFL
0.9, uniform steps, halo 1, the first-order floor 5 slopes deep): first (upwind) 2276 cells, ENO2
(llf) 2543, IoU 0.750; first with llf: empty.
"""

from march_ros.cli import kernel_iou
from march_ros.problem import RefineProblem

SHAPE = [11, 9, 15, 9]


def _solve(scheme, **over):
    p = RefineProblem.from_file("config/quadcopter.yaml").with_overrides(grid_shape=SHAPE, scheme=scheme, **over)
    return p.solve()


def test_first_order_quadcopter_kernel_is_non_empty_and_close_to_eno2():
    first, eno2 = _solve("first"), _solve("eno2")
    for r in (first, eno2):
        assert r.stop_reason == "no_leaks" and r.certificate.leaky_cells == 0
    k1, k2 = first.kernel, eno2.kernel
    assert 2200 <= k1.sum() <= 2350  # measured 2276 of 13,365 cells (2402 with a floor of 3 slopes)
    assert 2450 <= k2.sum() <= 2650  # measured 2543
    assert kernel_iou(k1, k2) >= 0.73  # measured 0.750


def test_first_order_with_local_lax_friedrichs_erodes_the_kernel():
    """The cause, kept as a check: the same run with llf loses every cell (by iteration ~175)."""
    r = _solve("first", dissipation="llf", max_iterations=250)
    assert r.kernel_cells == 0


def test_local_time_steps_erode_the_llf_kernel_but_not_the_monotone_one():
    """Why config/quadcopter.yaml keeps uniform steps. Per-cell CFL steps (time_step: local) reach
    a different fixed point of the decrease-only iteration when the scheme is not monotone: on this
    grid ENO2 with local LF lost 33% of its kernel (2540 -> 1702 cells measured; 2541 -> 804 with the
    values continued past the grid's edges, ``grid_edges: continue``). The first-order upwind scheme is
    monotone, so its limit does not depend on the steps (2276 vs 2266)."""
    uniform, local = _solve("eno2"), _solve("eno2", time_step="local")
    assert local.kernel_cells < 0.8 * uniform.kernel_cells
    f_uniform, f_local = _solve("first"), _solve("first", time_step="local")
    assert abs(f_local.kernel_cells - f_uniform.kernel_cells) <= 0.01 * f_uniform.kernel_cells
    for r in (uniform, local, f_uniform, f_local):
        assert r.stop_reason == "no_leaks" and r.certificate.leaky_cells == 0
