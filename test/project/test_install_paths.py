"""Shipped configs resolve from any directory; interrupted saves leave no temp files behind."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from march_ros.grid import Grid
from march_ros import config_files
from march_ros.value_grid import ValueGrid, remove_stale_temps


def test_shipped_config_resolves_outside_the_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert os.path.isfile(config_files.resolve_config("config/cruise.yaml"))
    assert config_files.resolve_config("cruise.yaml") == config_files.resolve_config("config/cruise.yaml")
    # as an installed package (no source tree): share/march_ros of the interpreter's prefix
    monkeypatch.setattr(config_files, "source_root", lambda: None)
    monkeypatch.setenv("AMENT_PREFIX_PATH", "")
    path = config_files.resolve_config("config/quadcopter.yaml")
    assert path.startswith(os.path.realpath(sys.prefix)) and path.endswith("share/march_ros/config/quadcopter.yaml")
    # every finder goes through config_files: the refiner's default, the CLI's, the DDS profile
    from march_ros.cli import default_config
    from march_ros.nodes.refiner_node import default_config_file
    from march_ros.ros_env import find_fastdds_profile

    assert default_config("quadcopter") == path
    assert default_config_file().startswith(os.path.realpath(sys.prefix))
    assert str(find_fastdds_profile()).startswith(os.path.realpath(sys.prefix))
    try:
        config_files.resolve_config("config/nowhere.yaml")
    except FileNotFoundError as exc:
        assert "nowhere.yaml" in str(exc) and "share/march_ros/config" in str(exc)
    else:
        raise AssertionError("a missing file must raise")


def test_save_removes_temps_of_dead_writers(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".tmp-{dead.pid}-abc.npz"
    live = tmp_path / f".tmp-{os.getpid()}-def.npz"
    stale.write_bytes(b"partial")
    live.write_bytes(b"being written")
    g = Grid([0.0, 0.0], [1.0, 1.0], [3, 3])
    vg = ValueGrid(grid=g, values=np.ones((3, 3)), system="cruise", system_params={}, axis_names=["v", "r"],
                   axis_units=["m/s", "m"], control_lo=[-1.0], control_hi=[1.0])
    vg.save(str(tmp_path / "grid.npz"))
    assert not stale.exists() and live.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, "grid.npz"])
    assert remove_stale_temps(str(tmp_path)) == []
    assert ValueGrid.load(str(tmp_path / "grid.npz")).values.sum() == 9.0
