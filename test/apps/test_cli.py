"""The march command line end to end: refine -> verify -> compare -> plot."""
import json

import numpy as np
import pytest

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
    verified = json.loads(capsys.readouterr().out)
    assert verified["leaky_cells"] == 0
    # the file's certificate recomputed: the same rate scale and flat-leak count as the refinement's
    assert verified["flat_leaky_cells"] == summary["certificate"]["flat_leaky_cells"]
    assert verified["rate_scale"] == pytest.approx(summary["certificate"]["rate_scale"], rel=1e-12)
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


_BOXES = """system: {name: double_integrator, params: {u_max: 1.0, d_max: 0.25, x_max: 1.0}}
grid: {lo: [-1.5, -2.5], hi: [1.5, 2.5], shape: [31, 31]}
nominal:
  type: boxes
  boxes:
    - {lo: [1.0, -3.0], hi: [2.0, 3.0]}
    - {lo: [-2.0, -3.0], hi: [-1.0, 3.0]}
%s
solver: {name: march}
"""


def test_a_warm_start_keeps_the_configured_failure_set(tmp_path, capsys):
    """``--warm-start`` starts from min(file, configured V_0): a file refined without the middle box,
    given to a config with it, ends with no kernel cell in the box (a review found 42 there when the
    file replaced the nominal)."""
    without, with_box = tmp_path / "without.yaml", tmp_path / "with.yaml"
    without.write_text(_BOXES % "")
    with_box.write_text(_BOXES % "    - {lo: [-0.3, -0.6], hi: [0.3, 0.6]}")
    first = str(tmp_path / "first.npz")
    assert main(["refine", "--config", str(without), "--out", first, "--json"]) == 0
    from march_ros.value_grid import ValueGrid

    vg = ValueGrid.load(first)
    v, x = np.meshgrid(vg.grid.axes[1], vg.grid.axes[0])
    box = (np.abs(x) <= 0.3) & (np.abs(v) <= 0.6)
    assert np.count_nonzero((vg.values >= 0) & box) > 0  # the first kernel covers the box
    capsys.readouterr()
    out = str(tmp_path / "warm.npz")
    assert main(["refine", "--config", str(with_box), "--warm-start", first, "--out", out, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["certified"] and summary["certificate"]["unsafe_kernel_cells"] == 0
    assert np.count_nonzero((ValueGrid.load(out).values >= 0) & box) == 0


def test_refine_and_verify_agree_when_the_boxes_leave_out_the_systems_failure_set(tmp_path, capsys):
    """``nominal: boxes`` with only a middle box: the system's own failure set (|x| > 1) is part of the
    constraint in refine as in verify (a review found refine certifying what verify refused)."""
    cfg = tmp_path / "only.yaml"
    cfg.write_text(_BOXES.replace("""    - {lo: [1.0, -3.0], hi: [2.0, 3.0]}
    - {lo: [-2.0, -3.0], hi: [-1.0, 3.0]}
""", "    - {lo: [-0.3, -0.6], hi: [0.3, 0.6]}\n") % "")
    out = str(tmp_path / "only.npz")
    assert main(["refine", "--config", str(cfg), "--out", out, "--keep-uncertified", "--json"]) == 3
    summary = json.loads(capsys.readouterr().out)
    assert summary["certificate"]["unsafe_kernel_cells"] > 0
    assert main(["verify", out, "--json"]) == 3
    assert json.loads(capsys.readouterr().out)["passed"] is False
