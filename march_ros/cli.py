"""``march``: refine, verify, compare and plot value grids from the command line.

    march refine --system cruise --solver march --grid 75,75 --scheme weno5 --out R.npz [--json]
    march verify R.npz
    march compare A.npz B.npz
    march plot R.npz [--against G.npz] --out fig.png
    march oracle --config config/quadcopter.yaml --net config/neural/quadcopter_ncbf.npz --eps 1.0 --depth 1
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .config_files import find_config

__all__ = ["main"]

def default_config(system: str) -> str | None:
    """The shipped YAML for a built-in system (:func:`march_ros.config_files.find_config`)."""
    found = find_config(f"{system}.yaml")
    return str(found) if found is not None else None


def _ints(text: str) -> list[int]:
    """``--grid``: comma-separated grid points per axis, each >= 2."""
    try:
        shape = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers like 75,75, got {text!r}") from None
    if not shape:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers like 75,75, got {text!r}")
    bad = [v for v in shape if v < 2]
    if bad:
        raise argparse.ArgumentTypeError(f"every axis needs >= 2 grid points, got {text!r}")
    return shape


def _number(text: str, lo: float | None = None, lo_open: bool = True, hi: float | None = None,
            what: str = "") -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    low_ok = lo is None or (value > lo if lo_open else value >= lo)
    if not (np.isfinite(value) and low_ok and (hi is None or value <= hi)):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value


def _positive(text: str) -> float:
    """A finite number > 0 (``--eps``)."""
    return _number(text, 0.0, True, what="a number > 0")


def _band_below(text: str):
    """``--band-below``: a finite number > 0 or ``auto`` (the failure-side depth the certificate needs)."""
    # "auto" is solvers.base.BAND_BELOW_AUTO, spelt out: importing the solvers here would slow every command's start
    return "auto" if text.strip().lower() == "auto" else _number(text, 0.0, True, what="a number > 0 or auto")


def _non_negative(text: str) -> float:
    """A finite number >= 0 (``--tol``)."""
    return _number(text, 0.0, False, what="a number >= 0")


def _courant(text: str) -> float:
    """``--cfl`` in (0, 1]."""
    return _number(text, 0.0, True, 1.0, what="a number in (0, 1]")


def _count(minimum: int):
    """A whole number >= ``minimum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum}, got {text!r}")
        return value

    parse.__name__ = f"whole number >= {minimum}"
    return parse


def _problem(args):
    from .problem import RefineProblem, load_config

    path = args.config or default_config(args.system)
    if path is None:
        raise ValueError(f"--system: no shipped config for {args.system!r}; pass --config FILE")
    cfg = load_config(path)
    if args.config is None and args.system:
        cfg["system"] = dict(cfg.get("system") or {}, name=args.system)
    extra = {}
    if args.tol is not None:
        extra["tol"] = args.tol
    if args.rk is not None:
        extra["rk_order"] = args.rk
    if args.max_iterations is not None:
        extra["max_iterations"] = args.max_iterations
    if args.band_below is not None:
        extra["band_below"] = args.band_below
    if args.time_step is not None:
        extra["time_step"] = args.time_step
    if args.dissipation is not None:
        extra["dissipation"] = args.dissipation
    if args.halo is not None:
        extra["halo"] = args.halo
    if args.precision is not None:
        extra["precision"] = args.precision
    if args.cfl is not None:
        extra["cfl"] = args.cfl
    if args.outside_cells is not None:  # written into the config: 'none' must be able to clear it
        cfg["solver"] = dict(cfg.get("solver") or {},
                             outside_cells=None if args.outside_cells == "none" else args.outside_cells)
    if args.value_cap is not None:  # written into the config: 'none' must be able to clear it
        cfg["solver"] = dict(cfg.get("solver") or {}, value_cap=None if args.value_cap == "none" else args.value_cap)
    return RefineProblem.from_dict(cfg).with_overrides(solver=args.solver, scheme=args.scheme,
                                                       grid_shape=args.grid, eps=args.eps, **extra)


def _number_or_none(kind, ok, what: str):
    """An argparse type: ``none``, or ``kind(text)`` for which ``ok`` holds (the message says ``what``)."""
    def parse(text: str):
        if text == "none":
            return text
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise argparse.ArgumentTypeError(f"must be {what} or none, got {text!r}")
        return value
    return parse


#: ``--value-cap``: a number > 0, or ``none``
_value_cap = _number_or_none(float, lambda v: 0 < v < float("inf"), "a number > 0")
#: ``--outside-cells``: a whole number of cells >= 1, or ``none``
_outside_cells = _number_or_none(int, lambda v: v >= 1, "a number of cells >= 1")


def _oracle_mask(problem, depth: int):
    """Algorithm 1 step 2 for an MLP nominal: the certified cells C of the march's band."""
    if problem.nominal["type"] != "mlp":
        raise ValueError("--oracle: needs nominal.type mlp (the oracle bounds the network over each cell)")
    from .neural import certify_for_problem

    mask, stats = certify_for_problem(problem, problem.resolve_path(problem.nominal["path"]),
                                      values=problem.initial_values(), depth=depth)
    return mask, stats


def cmd_refine(args) -> int:
    problem = _problem(args)
    certified, oracle_stats = (None, None)
    if args.oracle is not None:
        certified, oracle_stats = _oracle_mask(problem, args.oracle)
    v0 = None
    if args.warm_start:  # the file's values joined with the configured V_0: the configured failure set stays
        from .problem import RefineProblem

        start = dict(problem.config, nominal={"type": "grid_file", "path": args.warm_start})
        v0 = np.minimum(RefineProblem.from_dict(start).initial_values(), problem.initial_values())
    result = problem.solve(show_progress=not args.json and sys.stderr.isatty() or args.progress,
                           certified=certified, initial_values=v0)
    vg = problem.value_grid(result)
    ok = result.succeeded and result.certificate.passed
    written = bool(args.out) and (ok or args.keep_uncertified)
    if written:  # a result that is not certified is not written unless asked for (and is flagged so)
        vg.save(args.out)
    summary = result.summary()
    summary["problem_hash"] = vg.meta["problem_hash"]
    summary["out"] = args.out if written else None
    summary["certified"] = ok
    if oracle_stats is not None:
        summary["oracle"] = {k: v for k, v in dict(oracle_stats).items() if isinstance(v, (int, float, str))}
    if args.json:
        print(json.dumps(summary))
    else:
        c = result.certificate
        print(f"{result.solver}/{result.scheme} on {list(result.grid.shape)}: {result.stop_reason} after "
              f"{len(result.iterations)} iterations, {result.hamiltonians} Hamiltonians, "
              f"{result.wall_time:.2f} s; kernel {result.kernel_cells} cells; certificate: "
              f"{c.leaky_cells} leaky of {c.band_cells} cells checked ({c.leaky_in_band} in the band, "
              f"{c.leaky_above_band} above it)" + (f"; wrote {args.out}" if written else "")
              + ("" if c.passed else "; NOT CERTIFIED: " + "; ".join(c.reasons())))
    if args.out and not written:
        print(f"march refine: not certified, {args.out} not written (--keep-uncertified writes it, flagged "
              "certified: false)", file=sys.stderr)
    return 0 if ok else 3


def cmd_oracle(args) -> int:
    """Certify the band ``|V_0| < eps`` of a config's grid for an MLP candidate; print JSON stats."""
    import time

    from .neural import MLP, certify_band, mlp_initial_values
    from .problem import RefineProblem

    prob = RefineProblem.from_file(args.config)
    t0 = time.perf_counter()
    v0 = mlp_initial_values(prob.grid, args.net)
    t_init = time.perf_counter() - t0
    C, stats = certify_band(MLP.load(args.net), prob.dynamics, prob.grid, v0, args.eps, gamma=args.gamma,
                            depth=args.depth, splits=args.splits, backend=args.backend)
    stats.update({"grid_shape": list(prob.grid.shape), "initial_values_seconds": t_init,
                  "v0_nonneg_fraction": float(np.mean(v0 >= 0))})
    if args.out:
        np.save(args.out, C)
    print(json.dumps(stats, indent=1))
    return 0


def _load(path):
    from .value_grid import ValueGrid

    return ValueGrid.load(path)


def _rebuild(vg):
    """The file's system (its recorded spec, parameters and disturbance box)."""
    return vg.rebuild_system()


def cmd_verify(args) -> int:
    from .certificate import certify_value_grid

    vg = _load(args.file)
    c, st = certify_value_grid(vg, _rebuild(vg), scheme=args.scheme, eps=args.eps, below=args.below, tol=args.tol,
                               dissipation=args.dissipation)
    scheme, eps, below, tol = st["scheme"], st["eps"], st["below"], st["tol"]
    dissipation, outside = st["dissipation"], st["outside_cells"]
    out = {"file": args.file, "kernel_cells": vg.kernel_cells, "checked_cells": c.band_cells,
           "leaky_cells": c.leaky_cells, "leaky_in_band": c.leaky_in_band, "leaky_above_band": c.leaky_above_band,
           "nonfinite_cells": c.nonfinite_cells, "min_hamiltonian": c.min_hamiltonian, "scheme": scheme,
           "dissipation": dissipation, "eps": eps, "below": below, "depth_needed": c.depth_needed,
           "outside_cells": outside, "tol": tol, "passed": c.passed, "reasons": c.reasons(),
           "edge_kernel_cells": c.edge_kernel_cells, "edge_exit_cells": c.edge_exit_cells,
           "forced_exit_cells": c.forced_exit_cells, "edge_unverified_cells": c.edge_unverified_cells,
           "edge_undecided": c.edge_undecided, "rate_scale": c.rate_scale,
           "flat_leaky_cells": c.flat_leaky_cells}
    region = (f"V >= 0 and -{below:g} < V < 0" + (f" within {outside} cells of the kernel" if outside is not None
                                                   else ""))
    print(json.dumps(out) if args.json else
          f"{args.file}: {'CERTIFIED' if c.passed else 'NOT CERTIFIED'}: {c.leaky_cells} leaky of {c.band_cells} "
          f"cells checked ({c.leaky_in_band} with V < {eps:g}, {c.leaky_above_band} above; {region}; scheme "
          f"{scheme}, {dissipation}, tol {tol}); kernel {vg.kernel_cells} cells"
          + ("" if c.passed else "\n  why: " + "; ".join(c.reasons())))
    return 0 if c.passed else 3


def kernel_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def cmd_compare(args) -> int:
    a, b = _load(args.a), _load(args.b)
    if a.grid.shape != b.grid.shape:
        print(f"compare: grids differ ({a.grid.shape} vs {b.grid.shape}); compare files of one grid",
              file=sys.stderr)
        return 2
    ka, kb = a.values >= 0, b.values >= 0
    out = {"a": args.a, "b": args.b, "kernel_a": int(ka.sum()), "kernel_b": int(kb.sum()),
           "iou": kernel_iou(ka, kb)}
    if a.system == "cruise":
        from .systems import cruise_exact_kernel

        exact = cruise_exact_kernel(_rebuild(a), *a.grid.mesh())
        out.update(exact_cells=int(exact.sum()), iou_a_exact=kernel_iou(ka, exact), iou_b_exact=kernel_iou(kb, exact))
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


def cmd_plot(args) -> int:
    from .plotting import plot_value_grid

    vg = _load(args.file)
    other = _load(args.against) if args.against else None
    path = plot_value_grid(vg, args.out, against=other, slice_at=args.slice, axes=args.axes)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="march", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("refine", help="refine a nominal CBF and write R.npz")
    r.add_argument("--system", default="cruise", help="cruise | quadcopter (uses config/<system>.yaml)")
    r.add_argument("--config", help="problem YAML (overrides --system's default config)")
    r.add_argument("--solver", choices=["march", "global", "local"])
    r.add_argument("--grid", type=_ints, help="grid shape, e.g. 75,75")
    r.add_argument("--scheme", choices=["first", "eno2", "weno3", "weno5"])
    r.add_argument("--rk", type=int, choices=[1, 2, 3], help="TVD-RK order")
    r.add_argument("--eps", type=_positive, help="band half-width (> 0)")
    r.add_argument("--band-below", type=_band_below, metavar="DEPTH|auto",
                   help="band depth on the failure side (> 0), or auto: the depth the certificate needs")
    r.add_argument("--time-step", choices=["uniform", "local"],
                   help="uniform CFL step per iteration, or each cell its own (steady state)")
    r.add_argument("--tol", type=_non_negative, help="leak tolerance on H (>= 0)")
    r.add_argument("--cfl", type=_courant, help="Courant number of the time step (0 < cfl <= 1)")
    r.add_argument("--max-iterations", type=_count(1), help="iteration cap (>= 1)")
    r.add_argument("--dissipation", choices=["auto", "upwind", "llf"],
                   help="numerical Hamiltonian (default auto: upwind for --scheme first, llf otherwise)")
    r.add_argument("--halo", type=_count(1), metavar="CELLS",
                   help="march: dilate(Q_k^-) radius while marching; when no leaks, check the band cells whose "
                        "stencil changed since their last evaluation (default: the stencil radius throughout)")
    r.add_argument("--precision", choices=["float64", "float32"],
                   help="march: float32 derivatives while the active sets are large, then float64 to the stop "
                        "(the stop and the certificate in float64; default float64)")
    r.add_argument("--outside-cells", type=_outside_cells, metavar="CELLS|none",
                   help="failure side of the band: only cells within CELLS of the kernel; cells the tube leaves "
                        "are lowered to the band floor (none: no tube)")
    r.add_argument("--value-cap", type=_value_cap, metavar="C|none",
                   help="start from min(V_0, C): only values below C are resolved (same kernel; none: no cap)")
    r.add_argument("--warm-start", metavar="FILE", help="start from min(the values of a .npz of the same grid, "
                   "the configured V_0); the configured nominal stays the failure set the kernel must avoid")
    r.add_argument("--oracle", type=_count(0), metavar="DEPTH",
                   help="MLP nominal only: certify band cells by interval bounds (split depth) and take them out of Q_0")
    r.add_argument("--out", help="output .npz")
    r.add_argument("--keep-uncertified", action="store_true",
                   help="write --out even when the result is not certified (flagged certified: false; the filter "
                        "refuses such a grid)")
    r.add_argument("--json", action="store_true", help="print a JSON summary")
    r.add_argument("--progress", action="store_true", help="show a progress bar even when not on a terminal")
    r.set_defaults(func=cmd_refine)
    o = sub.add_parser("oracle", help="certify the band cells of an MLP candidate on a config's grid (JSON stats)")
    o.add_argument("--config", default="config/quadcopter.yaml", help="problem YAML whose grid and system are used")
    o.add_argument("--net", default="config/neural/quadcopter_ncbf.npz", help="the MLP .npz")
    o.add_argument("--eps", type=float, default=1.0, help="band |V_0| < eps")
    o.add_argument("--gamma", type=float, default=None, help="default: the network's training gamma")
    o.add_argument("--depth", type=int, default=1, help="branch-and-bound levels")
    o.add_argument("--splits", type=int, default=1, help="sub-boxes per axis of every cell before bounding")
    o.add_argument("--backend", default="auto", help="auto | numba | numpy")
    o.add_argument("--out", default=None, help="save the certified mask (.npy)")
    o.set_defaults(func=cmd_oracle)
    v = sub.add_parser("verify", help="recompute the certificate of R.npz")
    v.add_argument("file")
    v.add_argument("--scheme")
    v.add_argument("--eps", type=float)
    v.add_argument("--below", type=float)
    v.add_argument("--tol", type=float)
    v.add_argument("--dissipation", choices=["auto", "upwind", "llf"], help="default: the file's setting")
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=cmd_verify)
    c = sub.add_parser("compare", help="kernel IoU of two results (and vs the exact cruise kernel)")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_compare)
    pl = sub.add_parser("plot", help="value function, kernel contours and Hamiltonians per iteration")
    pl.add_argument("file")
    pl.add_argument("--against", help="a second result (e.g. global) to overlay")
    pl.add_argument("--slice", help="for >2-D grids: values of the other axes, e.g. 'v_z=0,omega=0'")
    pl.add_argument("--axes", help="the two plotted axes by name, e.g. 'z,phi' (default: the first two)")
    pl.add_argument("--out", required=True)
    pl.set_defaults(func=cmd_plot)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``march``; returns the exit code (2 for invalid arguments or input, with a message on stderr)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: 2 after its message for a bad flag, 0 after --help
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"march {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
