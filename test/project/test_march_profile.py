"""bench/march_profile.py: its counts are the march's own, for RK1 and RK3 marches."""
import importlib.util
import os

import numpy as np
import pytest

_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "bench", "march_profile.py")
_spec = importlib.util.spec_from_file_location("march_profile", _PATH)
mp = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mp)


@pytest.mark.parametrize("rk", [1, 3])
def test_the_counts_are_the_marchs_hamiltonians_and_lowered_cells(rk):
    from march_ros.problem import RefineProblem

    problem = RefineProblem.from_file("config/cruise.yaml").with_overrides(solver="march", rk_order=rk)
    m = mp.measure(problem)
    r = m["result"]
    (ev_all, ev_below), (lk_all, lk_below) = m["counts"]
    assert r.stop_reason == "no_leaks"
    assert ev_all == r.hamiltonians  # every stage's evaluations
    assert lk_all == sum(st.leaky_cells for st in r.iterations)  # the first stages' leaky cells only
    assert 0 < ev_below < ev_all and 0 < lk_below < lk_all
    v0 = problem.initial_values().reshape(-1)
    assert np.count_nonzero(v0 < 0) > 0  # cruise's l has a failure side the band holds from the start
    names = [p for p, _ in m["parts"]]
    assert names[0] == "Hamiltonian evaluations" and len(names) == len(mp.PARTS) + 1
    assert all(t >= 0 for _, t in m["parts"][:-1])
    assert m["parts"][0][1] > 0 and m["parts"][2][1] > 0  # evaluations and dilation were found in the profile
    # cruise's l holds kernel cells on the v edges at first: the grid-edge rule ran, inside the evaluations
    # (those of the later RK stages count in the RK pass)
    assert 0 < m["edge_rule"] < m["parts"][0][1] + m["parts"][1][1]
