"""Figures like thesis 5.2-5.5: value function, kernel contours, Hamiltonians per iteration."""
from __future__ import annotations

import os

import numpy as np

__all__ = ["plot_value_grid", "slice_2d"]


def _names(vg) -> list[str]:
    return [vg.axis_names[d] if d < len(vg.axis_names) else f"x{d}" for d in range(vg.grid.ndim)]


def plot_axes(vg, axes: str | None = None) -> tuple[int, int]:
    """Indices of the two plotted axes, by name (``'z,phi'``); default the first two."""
    names = _names(vg)
    if not axes:
        return 0, 1
    parts = [a.strip() for a in axes.split(",")]
    if len(parts) != 2 or any(p not in names for p in parts) or parts[0] == parts[1]:
        raise ValueError(f"--axes: give two different axis names of {names}, e.g. '{names[0]},{names[-1]}'")
    return names.index(parts[0]), names.index(parts[1])


def slice_2d(vg, slice_at: str | None = None, axes: str | None = None):
    """A 2-D slice of a value grid over two axes; the others at the nearest given values (default 0).

    Returns the two axes' coordinates and the values with shape (len(a0), len(a1)).
    """
    want = {}
    for part in (slice_at or "").split(","):
        if "=" in part:
            k, val = part.split("=")
            want[k.strip()] = float(val)
    names = _names(vg)
    unknown = sorted(set(want) - set(names))
    if unknown:
        raise ValueError(f"--slice: unknown axis {unknown}; axes are {names}")
    i, j = plot_axes(vg, axes)
    coords = vg.grid.axes
    idx = [slice(None) if d in (i, j) else int(np.argmin(np.abs(coords[d] - want.get(names[d], 0.0))))
           for d in range(vg.grid.ndim)]
    vals = vg.values[tuple(idx)]
    return coords[i], coords[j], (vals if i < j else vals.T)


def plot_value_grid(vg, out: str, against=None, slice_at: str | None = None, axes: str | None = None) -> str:
    """Write a PNG: value map with the zero contour (and ``against``'s), exact cruise kernel, Hamiltonians."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a0, a1, vals = slice_2d(vg, slice_at, axes)
    i, j = plot_axes(vg, axes)
    fig, axs = plt.subplots(1, 2, figsize=(12, 4.8))
    ax = axs[0]
    lim = np.percentile(np.abs(vals), 99) or 1.0
    im = ax.pcolormesh(a0, a1, vals.T, cmap="RdBu", vmin=-lim, vmax=lim, shading="auto")
    fig.colorbar(im, ax=ax, label="V")
    ax.contour(a0, a1, vals.T, levels=[0], colors="k", linewidths=2)
    handles = [plt.Line2D([], [], color="k", lw=2, label=f"{vg.meta.get('solver', '')} kernel")]
    if against is not None:
        b0, b1, bv = slice_2d(against, slice_at, axes)
        ax.contour(b0, b1, bv.T, levels=[0], colors="orange", linewidths=1.5, linestyles="--")
        handles.append(plt.Line2D([], [], color="orange", ls="--", label=f"{against.meta.get('solver', '')} kernel"))
    if vg.system == "cruise" and (i, j) == (0, 1):
        from .systems import cruise_exact_kernel, make_system

        V, R = np.meshgrid(a0, a1, indexing="ij")
        ex = cruise_exact_kernel(make_system("cruise", vg.system_params), V, R)
        ax.contour(a0, a1, ex.T.astype(float), levels=[0.5], colors="lime", linewidths=1, linestyles=":")
        handles.append(plt.Line2D([], [], color="lime", ls=":", label="exact kernel"))
    ax.legend(handles=handles, loc="upper right", fontsize=8)
    names = _names(vg)
    units = list(vg.axis_units) + [""] * vg.grid.ndim
    ax.set_xlabel(f"{names[i]} [{units[i]}]")
    ax.set_ylabel(f"{names[j]} [{units[j]}]")
    ax.set_title(f"{vg.system}: V and zero level" + (f" ({slice_at})" if slice_at else ""))
    ax = axs[1]
    for item, style in ((vg, "-"), (against, "--")):
        if item is None or "hamiltonians" not in item.stats:
            continue
        h = np.asarray(item.stats["hamiltonians"])
        ax.plot(np.arange(h.size), h, style, label=f"{item.meta.get('solver', '')}: {int(h.sum()):,} total")
    ax.set_xlabel("iteration")
    ax.set_ylabel("Hamiltonians evaluated")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("Hamiltonians per iteration")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
