"""The failure side of the band as a tube (``outside_cells``): march, global, local, certificate, CLI.

Cruise 75x75 with the shipped settings (WENO5, RK3, local steps, halo 1, eps 10.5, band_below 3).
Measured: the march evaluates 122,767 Hamiltonians with two_stencils (6 cells) vs 165,695 without,
the global 1,535,625 vs 1,653,750; every kernel is the exact one (667 cells).
"""
import json
from dataclasses import replace

import numpy as np
import pytest

from march_ros import (BoundaryMarch, Cruise, GlobalReachability, Grid, LocalReachability, SolverSettings,
                       certify, cruise_exact_kernel)
from march_ros.cli import main
from march_ros.dilation import near_kernel_mask

BASE = SolverSettings(scheme="weno5", rk_order=3, eps=10.5, band_below=3.0, tol=1e-3, time_step="local", halo=1)


@pytest.fixture(scope="module")
def runs():
    sysm = Cruise()
    g = Grid([-20, 20], [20, 80], [75, 75])
    l = sysm.failure_margin(g.mesh())
    out = {"full": BoundaryMarch(g, sysm, BASE).run(l)}
    for oc in ("stencil", "two_stencils"):
        st = replace(BASE, outside_cells=oc)
        out[oc] = BoundaryMarch(g, sysm, st).run(l)
        out["global_" + oc] = GlobalReachability(g, sysm, st).run(l)
    out["local_two_stencils"] = LocalReachability(g, sysm, replace(BASE, outside_cells="two_stencils")).run(l)
    return sysm, g, l, cruise_exact_kernel(sysm, *g.mesh()), out


@pytest.mark.parametrize("oc", ["stencil", "two_stencils"])
def test_tube_keeps_the_exact_kernel_with_fewer_hamiltonians(runs, oc):
    _, _, _, exact, out = runs
    full, tube, glob = out["full"], out[oc], out["global_" + oc]
    assert tube.stop_reason == "no_leaks" and glob.stop_reason == "converged"
    np.testing.assert_array_equal(tube.kernel, full.kernel)
    np.testing.assert_array_equal(glob.kernel, full.kernel)
    np.testing.assert_array_equal(full.kernel, exact)
    assert tube.hamiltonians < 0.8 * full.hamiltonians
    # the acceptance figure of issue 2, both solvers on the same band: >= 10x fewer Hamiltonians
    assert glob.hamiltonians >= 10 * tube.hamiltonians


def test_local_solver_uses_the_tube(runs):
    _, _, _, exact, out = runs
    loc = out["local_two_stencils"]
    assert loc.stop_reason == "converged"
    np.testing.assert_array_equal(loc.kernel, exact)


def test_cells_beyond_the_tube_are_frozen_and_not_judged(runs):
    """Cells further than 6 cells from the kernel keep a value the full band would still lower: the
    certificate on the tube passes, on the whole value band it finds those cells leaky."""
    sysm, g, l, _, out = runs
    tube = out["two_stencils"].values
    reach = near_kernel_mask(g, 6, tube).reshape(g.shape)
    value_band = (l < 10.5) & (l > -3.0)
    frozen = value_band & ~reach
    assert frozen.any()
    lowered_by_full = out["full"].values < l
    assert np.any(frozen & lowered_by_full & (tube == l)), "the tube froze nothing the full band moves"
    on_tube = certify(g, sysm, tube, "weno5", 10.5, 1e-3, below=3.0, outside_cells="two_stencils")
    assert on_tube.leaky_cells == 0 and on_tube.outside_cells == 6
    assert on_tube.band_cells == int(((tube < 10.5) & (tube > -3.0) & reach).sum())
    assert certify(g, sysm, tube, "weno5", 10.5, 1e-3, below=3.0).leaky_cells > 0


def test_certificate_on_the_tube_still_finds_a_planted_leak(runs):
    sysm, g, _, _, out = runs
    v = out["two_stencils"].values.copy()
    i = int(np.argmin(np.abs(g.axes[0] - 15.0)))
    j = int(np.argmin(np.abs(g.axes[1] - 45.0)))
    v[i - 1:i + 2, j - 1:j + 2] = 0.5  # claim safety closing at 15 m/s 5 m from r_min
    assert certify(g, sysm, v, "weno5", 10.5, 1e-3, below=3.0, outside_cells="two_stencils").leaky_cells > 0


@pytest.mark.parametrize("bad", [0, -2, 2.5, True, "three", "Stencil"])
def test_outside_cells_is_validated(bad):
    with pytest.raises(ValueError, match="outside_cells"):
        SolverSettings(outside_cells=bad).validate()


def test_cli_sets_clears_and_verifies_the_tube(tmp_path, capsys):
    r, n = str(tmp_path / "R.npz"), str(tmp_path / "N.npz")
    assert main(["refine", "--grid", "41,41", "--outside-cells", "stencil", "--out", r, "--json"]) == 0
    tube = json.loads(capsys.readouterr().out)
    assert tube["certificate"]["outside_cells"] == 3 and tube["leaky_cells"] == 0
    assert main(["refine", "--grid", "41,41", "--outside-cells", "none", "--out", n, "--json"]) == 0
    full = json.loads(capsys.readouterr().out)
    assert full["certificate"]["outside_cells"] is None
    assert full["certificate"]["band_cells"] > tube["certificate"]["band_cells"]
    assert main(["verify", r, "--json"]) == 0  # the file's own tube
    got = json.loads(capsys.readouterr().out)
    assert got["outside_cells"] == 3 and got["band_cells"] == tube["certificate"]["band_cells"]
    with pytest.raises(SystemExit):
        main(["refine", "--grid", "41,41", "--outside-cells", "wide"])
    assert "--outside-cells" in capsys.readouterr().err
