"""RefinementJob without ROS: cache policy, outcomes, cancel, and what is (never) served.

The refiner node wraps this job; its DDS tests (test/nodes/test_refiner_node.py) check the same rules end to end.
"""
from __future__ import annotations

import dataclasses
import logging
import os
import threading

import numpy as np
import pytest

from march_ros.problem import RefineProblem
from march_ros.refinement_job import CANCELED, FAILED, OK, RefinementJob
from march_ros.value_grid import ValueGrid

SHAPE = (31, 31)


@pytest.fixture
def problem():
    return RefineProblem.from_file("config/cruise.yaml").with_overrides(grid_shape=SHAPE)


def _job(tmp_path, **kw):
    return RefinementJob(str(tmp_path), logging.getLogger("test_refinement_job"), **kw)


def test_solves_saves_then_serves_from_the_cache(tmp_path, problem, caplog):
    job = _job(tmp_path)
    out, vg = job.run(problem)
    assert out.code == OK and not out.from_cache and vg is not None and vg.meta["certified"]
    assert out.output_path == job.cache_path(problem.problem_hash()) and os.path.isfile(out.output_path)
    assert out.kernel_cells == vg.kernel_cells > 0 and out.hamiltonians > 0
    with caplog.at_level(logging.INFO):
        again, vg2 = job.run(problem)
    assert again.code == OK and again.from_cache and vg2.kernel_cells == vg.kernel_cells
    assert np.array_equal(vg2.values, vg.values)
    assert "certified again" in caplog.text          # the file's flag is not trusted
    forced, _ = job.run(problem, force=True)
    assert forced.code == OK and not forced.from_cache


def test_a_cache_file_that_fails_its_certificate_is_recomputed(tmp_path, problem, caplog):
    job = _job(tmp_path)
    out, vg = job.run(problem)
    edited = ValueGrid.load(out.output_path)
    v = edited.values.copy()
    v[v < 0] = 1.0                                   # every failure cell made "safe": a hostile file
    dataclasses.replace(edited, values=v).save(out.output_path)   # re-checksummed, still flagged certified
    with caplog.at_level(logging.WARNING):
        assert job.load_cache(problem) is None
    assert "does not pass the certificate" in caplog.text
    again, vg2 = job.run(problem)
    assert again.code == OK and not again.from_cache and vg2.kernel_cells == vg.kernel_cells


def test_cancel_fail_and_unwritable_folder_serve_nothing(tmp_path, problem):
    abort = threading.Event()
    abort.set()
    out, vg = _job(tmp_path, abort=abort).run(problem)
    assert out.code == CANCELED and vg is None and "canceled at iteration" in out.msg
    out, vg = _job(tmp_path).run(problem.with_overrides(max_iterations=2))
    assert out.code == FAILED and vg is None and "did not converge" in out.msg
    blocked = tmp_path / "file"
    blocked.write_text("")
    out, vg = RefinementJob(str(blocked / "sub")).run(problem)
    assert out.code == FAILED and vg is None and "could not write" in out.msg
    assert not list(tmp_path.glob("*.npz"))          # no uncertified or partial result was left behind


def test_progress_returning_false_cancels(tmp_path, problem):
    seen = []
    out, vg = _job(tmp_path).run(problem, progress=lambda st: seen.append(st) or len(seen) < 3)
    assert out.code == CANCELED and vg is None and len(seen) == 3
