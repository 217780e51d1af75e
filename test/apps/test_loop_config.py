"""LoopConfig: the filter's hold follows the plant's watchdog (no processes are started)."""
from __future__ import annotations

import pytest

from march_ros.launcher import LoopConfig, node_parameters


def _filter_hold(cfg: LoopConfig) -> float:
    return node_parameters(cfg, "config/cruise.yaml", "/tmp", "/tmp/t.csv")["cbf_filter"]["hold_time"]


def test_the_filter_s_hold_covers_the_plant_s_watchdog():
    assert _filter_hold(LoopConfig()) == pytest.approx(0.23)                          # 0.2 s + 3 periods
    assert _filter_hold(LoopConfig(command_timeout=0.1, rate=50.0)) == pytest.approx(0.16)
    assert _filter_hold(LoopConfig(hold_time=0.05)) == 0.05                           # given: used as is


def test_a_watchdog_longer_than_the_filter_can_check_is_refused_naming_the_fix():
    with pytest.raises(ValueError, match=r"^command_timeout: .* = 1\.03 s, more than its 1 s limit; give "
                                         r"command_timeout <= 0\.97 s or hold_time$"):
        LoopConfig(command_timeout=1.0).validate()
    LoopConfig(command_timeout=1.0, hold_time=0.5).validate()                         # a hold given: accepted
