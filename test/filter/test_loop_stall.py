"""A loop that stalls: no new command reaches the plant for a while, and the plant keeps the last one
until its watchdog brakes (the cruise_plant node's ``command_timeout`` and ``timeout_action: brake``).

In process, the real SafetyFilter, the exact plant step and the aggressive nominal law, from the kernel's
edge start of the DDS loop test (full braking keeps r >= 41.39; the nominal accelerates). A stall of 6 to
30 periods, starting in the first 8 steps, is what a CI run of that DDS test met at start-up (r fell to
39.926 m). With ``hold_time`` covering the plant's hold (``hold_time_for``: command_timeout + 3 periods)
no stall loses the start, also with 2 periods of latency; with the 3-period hold of a loop that never
stalls, stalls do. (A state older than the 2 periods the hold budgets is not compensated: docs/filter.md.)
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from march_ros.filter.safety_filter import FilterConfig, SafetyFilter, hold_time_for
from march_ros.nominal_controllers.cruise import nominal_control
from march_ros.plants.cruise import brake_command, cruise_step
from march_ros.problem import RefineProblem
from march_ros.systems import Cruise, cruise_exact_kernel

EDGE_START = (10.404677, 59.784181)
DT = 0.01
STEPS = 300
COMMAND_TIMEOUT = 0.2                 # the cruise plant's default
STALLS = list(itertools.product([0, 2, 4, 6, 8, 10, 15, 20, 30], [0, 1, 2, 3, 5, 8]))   # (periods, first step)


@pytest.fixture(scope="module")
def grid():
    problem = RefineProblem.from_file("config/cruise.yaml")
    return problem.value_grid(problem.solve())


def run_with_stall(vg, hold_time: float, stall: int, first: int, latency: int = 0,
                   predict_state: bool = True) -> tuple[int, int, float]:
    """(steps outside the exact kernel, steps outside 40 <= r <= 60, min r) of one run: the commands of
    steps ``first .. first + stall - 1`` never arrive; the plant brakes once its last command is older
    than COMMAND_TIMEOUT (measured from its arrival, as the node does). ``latency``: each command is
    computed from the state that many periods old (and the filter is told its age and the time)."""
    sf = SafetyFilter(FilterConfig(hold_time=hold_time, predict_state=predict_state), vg)
    x, last_u, arrived = EDGE_START, None, 0.0
    seen = [x] * (latency + 1)
    v, r = np.empty(STEPS), np.empty(STEPS)
    for k in range(STEPS):
        t = k * DT
        if not first <= k < first + stall:
            xs = seen[0]
            # (before step ``latency`` the plant held its start: that state is ``k`` periods old)
            d = sf.filter(np.array(xs), np.array([nominal_control(xs, t, {})]), min(k, latency) * DT, now=t)
            last_u, arrived = float(d.u_safe[0]), t
        stale = last_u is None or t - arrived > COMMAND_TIMEOUT + 1e-9
        x = cruise_step(x, brake_command(x[0], DT) if stale else last_u, DT)
        seen = seen[1:] + [x]
        v[k], r[k] = x
    outside = ~cruise_exact_kernel(Cruise(), v, r)
    return int(outside.sum()), int(((r < 40.0) | (r > 60.0)).sum()), float(r.min())


@pytest.mark.parametrize("latency", [0, 2])
def test_a_hold_that_covers_the_plant_s_hold_keeps_the_edge_start_through_every_stall(grid, latency):
    """Also with each command computed from the state 2 periods old, the latency the hold budgets."""
    hold = hold_time_for(COMMAND_TIMEOUT, 1.0 / DT)
    assert hold == pytest.approx(0.23)
    lost = [(s, k0, *run_with_stall(grid, hold, s, k0, latency)) for s, k0 in STALLS]
    lost = [row for row in lost if row[2] or row[3]]
    print(f"\nhold_time {hold:g} s, latency {latency}: {len(lost)} of {len(STALLS)} stalls lose the start "
          f"{lost[:5]}")
    assert not lost


def test_a_three_period_hold_loses_the_edge_start_when_the_loop_stalls(grid):
    """The check above can fail: with the hold of a loop that never stalls (3 periods), stalls of 60 ms
    and more lose the start, and the trajectory leaves the band."""
    rows = [(s, k0, *run_with_stall(grid, 3 * DT, s, k0)) for s, k0 in STALLS]
    lost = [row for row in rows if row[2]]
    print(f"\nhold_time 0.03 s: {len(lost)} of {len(STALLS)} stalls lose the start, e.g. {lost[:3]}")
    assert all(row[2] == 0 for row in rows if row[0] == 0)      # no stall: kept
    assert len(lost) >= 10 and any(row[3] > 0 and row[4] < 40.0 for row in lost)


def test_a_state_that_arrives_late_is_carried_to_the_present(grid):
    """Every command computed from the state 30 or 45 periods old (a loop whose state messages arrive late;
    the filter accepts states up to state_timeout 0.5 s): filtering the measured state as it is loses the
    edge start and r falls below 40 m at 45 periods; carried to the present with the commands the filter
    returned since (predict_state, the default), no run loses it."""
    vg = grid
    hold = hold_time_for(COMMAND_TIMEOUT, 1.0 / DT)
    as_is = {lat: run_with_stall(vg, hold, 0, 0, lat, predict_state=False) for lat in (30, 45)}
    carried = {(lat, s, k0): run_with_stall(vg, hold, s, k0, lat) for lat in (10, 30, 45)
               for s, k0 in ((0, 0), (10, 3))}
    print(f"\nmeasured state as it is {as_is}; carried to the present {carried}")
    assert as_is[30][0] > 0 and as_is[45][1] > 0 and as_is[45][2] < 40.0
    assert all(out == 0 and viol == 0 for out, viol, _ in carried.values()), carried
