"""Compile the numba kernels into their on-disk caches, so the first run after set-up does not wait for them.

    .venv/bin/python scripts/compile_kernels.py            # the copy of march_ros this interpreter imports
    .venv/bin/python scripts/compile_kernels.py --installed  # the copy installed in the venv (what `march` runs)

Every shipped problem file is refined on two small grids: one below and one above the size where the
threaded builds take over (``PARALLEL_MIN_CELLS``), each with its certificate, and, where its scheme has
one, with the march's float32 phase (``precision: float32``; on the larger grid its sets are large enough for
it); then by the global solver
on the small one, and the filter answers one state of each. The kernels are compiled with ``cache=True`` (next to their modules), so this runs once per
installed copy; ``scripts/setup.sh`` calls it for the installed copy and for the source tree. A second run
finds every kernel in the cache and takes a few seconds.
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ("cruise.yaml", "quadcopter.yaml", "quadcopter_neural.yaml", "unicycle.yaml")


def _shape(n_axes: int, cells: int) -> list[int]:
    side = max(5, math.ceil(cells ** (1.0 / n_axes)))
    return [side] * n_axes


def compile_all() -> None:
    import numpy as np

    import march_ros
    from march_ros.config_files import find_config
    from march_ros.dilation import PARALLEL_MIN_CELLS
    from march_ros.filter import FilterConfig, SafetyFilter
    from march_ros.hamiltonian import HamiltonianEvaluator
    from march_ros.problem import RefineProblem

    print(f"compiling the numba kernels of {Path(march_ros.__file__).parent}", flush=True)
    t0 = time.perf_counter()
    for name in CONFIGS:
        base = RefineProblem.from_file(str(find_config(name)))
        n = base.dynamics.state_dim
        for cells in (4 ** n, int(1.3 * PARALLEL_MIN_CELLS)):
            t = time.perf_counter()
            problem = base.with_overrides(grid_shape=_shape(n, cells), max_iterations=30)
            result = problem.solve()
            vg = problem.value_grid(result)
            s = problem.settings
            if HamiltonianEvaluator(problem.grid, problem.dynamics, s.scheme, s.boundary,
                                    dissipation=s.dissipation).float32_capable:
                # the float32 phase runs on sets of FLOAT32_MIN_CELLS and more: the threaded builds
                problem.with_overrides(solver="march", precision="float32").solve()
            print(f"  {name} {list(problem.grid.shape)}: {time.perf_counter() - t:.1f} s", flush=True)
        # the global solver's own passes (its RK1 step or, with the config's RK order, the kernel update)
        base.with_overrides(solver="global", grid_shape=_shape(n, 4 ** n), max_iterations=3).solve()
        sf = SafetyFilter(FilterConfig(system=base.dynamics.name, system_params=dict(base.dynamics.params)))
        try:
            sf.set_grid(vg)
        except ValueError:  # a 30-iteration grid need not be certified; the kernels ran either way
            continue
        x = np.asarray(vg.grid.lo) + 0.5 * (np.asarray(vg.grid.hi) - np.asarray(vg.grid.lo))
        sf.filter(list(x), list(0.5 * (vg.control_lo + vg.control_hi)), 0.0)
    print(f"kernels compiled and cached in {time.perf_counter() - t0:.1f} s", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--installed", action="store_true",
                    help="compile the copy installed in the venv (run from outside the source tree)")
    args = ap.parse_args()
    if args.installed:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        env["_MARCH_COMPILE_INSTALLED"] = "1"
        return subprocess.call([sys.executable, str(Path(__file__).resolve())], cwd="/", env=env)
    if not os.environ.get("_MARCH_COMPILE_INSTALLED"):
        sys.path.insert(0, str(ROOT))  # the source tree's copy
    compile_all()
    return 0


if __name__ == "__main__":
    sys.exit(main())
