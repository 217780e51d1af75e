"""Per-Hamiltonian cost of the planar quadrotor (6-D) with and without the grid-sized dynamics table.

    .venv/bin/python bench/planar_quadrotor_cost.py --sizes 13,15,21 --cells 400000

For each n, the grid of config/planar_quadrotor.yaml on n^6 gets the config's V_0 (``--quad
FOLDER``: the 4-D grids ``quadcopter_<n>.npz`` written by ``march refine --config
config/quadcopter.yaml --grid n,n,n,n``; min with the braking and failure margins, built by
broadcasting), and the band cells ``|V_0| < eps`` of the middle x slices, ``--cells`` of them
(contiguous in memory, as the march's sets mostly are), are evaluated ``--rounds`` times by the
compiled serial path: with the table (when it fits in DEFAULT_MAX_BYTES; filled before timing)
and with ``table_bytes=0`` (f, g recomputed at every call). Prints CPU seconds (process time,
so the load of other processes counts less than in wall time) per Hamiltonian, the best round,
and the load average.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from march_ros.dynamics_table import DEFAULT_MAX_BYTES, DynamicsTable
from march_ros.hamiltonian import HamiltonianEvaluator
from march_ros.grid import Grid
from march_ros.problem import load_config
from march_ros.systems import make_system
from march_ros.value_grid import ValueGrid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="13,15")
    ap.add_argument("--cells", type=int, default=400_000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quad", default="out", help="folder of quadcopter_<n>.npz")
    args = ap.parse_args()
    here = os.path.dirname(os.path.abspath(__file__))
    cfg = load_config(os.path.join(here, "..", "config", "planar_quadrotor.yaml"))
    system = make_system(cfg["system"]["name"], cfg["system"]["params"])
    scheme = cfg["solver"]["scheme"]
    rows = []
    for n in (int(s) for s in args.sizes.split(",")):
        grid = Grid(cfg["grid"]["lo"], cfg["grid"]["hi"], [n] * 6, [d in system.periodic_axes for d in range(6)])
        v4 = ValueGrid.load(os.path.join(args.quad, f"quadcopter_{n}.npz")).values
        axes = grid.axes
        x, vx, z = axes[0][:, None], axes[1][None, :], axes[2]
        b = cfg["nominal"]["braking"]
        p = system.params
        two_a = 2.0 * b["accel"]
        xv = np.minimum(np.minimum(x - b["lo"] - np.maximum(0.0, -vx) ** 2 / two_a,
                                   b["hi"] - x - np.maximum(0.0, vx) ** 2 / two_a),
                        np.minimum(x - p["x_min"], p["x_max"] - x))
        v4 = np.minimum(v4, np.minimum(z - p["z_min"], p["z_max"] - z)[:, None, None, None])
        values = np.minimum(xv[:, :, None, None, None, None], v4[None, None])
        band = np.flatnonzero(np.abs(values.ravel()[grid.size // 2 - grid.size // 4:]) < cfg["solver"]["eps"])
        cells = (band[:args.cells] + grid.size // 2 - grid.size // 4).astype(np.int64)
        row = {"n": n, "cells_grid": grid.size, "cells_evaluated": int(cells.size),
               "table_bytes_needed": DynamicsTable.nbytes(grid, system),
               "table_fits": DynamicsTable.fits(grid, system, DEFAULT_MAX_BYTES)}
        for label, table_bytes in (("table", DEFAULT_MAX_BYTES), ("no_table", 0)):
            if label == "table" and not row["table_fits"]:
                continue
            ev = HamiltonianEvaluator(grid, system, scheme, cfg["solver"]["boundary"],
                                      dissipation=cfg["solver"]["dissipation"], table_bytes=table_bytes)
            ev.evaluate(values, cells, threaded=False)  # compile, fill the table
            best = float("inf")
            for _ in range(args.rounds):
                t0 = time.process_time()
                ev.evaluate(values, cells, threaded=False)
                best = min(best, time.process_time() - t0)
            row[f"{label}_us_per_H"] = 1e6 * best / cells.size
        row["load"] = os.getloadavg()
        rows.append(row)
        print(json.dumps(row))
        del values


if __name__ == "__main__":
    main()
