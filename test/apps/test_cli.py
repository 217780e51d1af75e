"""The march command line end to end: refine -> verify -> compare -> plot."""
import json

import numpy as np

from march_ros.cli import main


def test_refine_verify_compare_plot(tmp_path, capsys):
    r, g = str(tmp_path / "R.npz"), str(tmp_path / "G.npz")
    assert main(["refine", "--system", "cruise", "--solver", "march", "--grid", "41,41", "--out", r, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["stop_reason"] == "no_leaks" and summary["leaky_cells"] == 0
    with np.load(r, allow_pickle=False) as z:
        assert z["values"].shape == (41, 41) and z["axis_1"][0] == 20.0
    assert main(["refine", "--solver", "global", "--grid", "41,41", "--out", g, "--json"]) == 0
    capsys.readouterr()
    assert main(["verify", r, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["leaky_cells"] == 0
    assert main(["compare", r, g, "--json"]) == 0
    cmp = json.loads(capsys.readouterr().out)
    assert cmp["iou"] >= 0.98 and cmp["iou_a_exact"] >= 0.95
    png = tmp_path / "fig.png"
    assert main(["plot", r, "--against", g, "--out", str(png)]) == 0
    assert png.stat().st_size > 10000


def test_verify_flags_a_tampered_leak(tmp_path, capsys):
    from march_ros.value_grid import ValueGrid

    r = str(tmp_path / "R.npz")
    assert main(["refine", "--grid", "41,41", "--out", r, "--json"]) == 0
    vg = ValueGrid.load(r)
    i = int(np.argmin(np.abs(vg.grid.axes[0] - 15.0)))
    j = int(np.argmin(np.abs(vg.grid.axes[1] - 45.0)))
    vg.values[i - 1:i + 2, j - 1:j + 2] = 0.5  # claim safety where closing fast near r_min
    vg.save(r)
    capsys.readouterr()
    assert main(["verify", r, "--json"]) == 3
    assert json.loads(capsys.readouterr().out)["leaky_cells"] > 0


def test_plot_rejects_unknown_axes(tmp_path, capsys):
    r = str(tmp_path / "R.npz")
    assert main(["refine", "--grid", "21,21", "--out", r, "--json"]) == 0
    capsys.readouterr()
    assert main(["plot", r, "--axes", "v,phi", "--out", str(tmp_path / "x.png")]) == 2
    assert "--axes: give two different axis names" in capsys.readouterr().err
