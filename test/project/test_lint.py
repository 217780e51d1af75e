"""The repository's own checks, in the test run (so CI runs them): ruff (ruff.toml) and one version.

Same commands as ``make lint``. ruff is pinned in requirements.txt and installed by scripts/setup.sh.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_ruff_finds_nothing():
    ruff = Path(sys.executable).parent / "ruff"
    assert ruff.is_file(), f"{ruff} missing: run 'bash scripts/setup.sh' (ruff is in requirements.txt)"
    res = subprocess.run([str(ruff), "check", "."], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]


def test_version_is_written_once():
    res = subprocess.run([sys.executable, "scripts/check_version.py"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
