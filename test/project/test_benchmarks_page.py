"""docs/benchmarks.md's result blocks are written from bench/results/*.json, and each file names its run."""
from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _renderer():
    spec = importlib.util.spec_from_file_location("render_benchmarks", ROOT / "scripts" / "render_benchmarks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_results_file_names_its_command_commit_and_machine():
    files = sorted((ROOT / "bench" / "results").glob("*.json"))
    assert files, "no bench/results/*.json"
    for path in files:
        doc = json.loads(path.read_text())
        assert doc["name"] == path.stem
        assert doc["command"].startswith(".venv/bin/python bench/"), path
        assert re.fullmatch(r"[0-9a-f]{7,40}", doc["commit"]), path
        assert doc["machine"] and "cores" in doc["machine"], path
        for name, table in doc["tables"].items():
            assert table["rows"] and all(len(r) == len(table["columns"]) for r in table["rows"]), (path, name)


def test_the_page_blocks_are_what_the_results_files_give():
    mod = _renderer()
    text = mod.PAGE.read_text()
    blocks = mod.BLOCK.findall(text)
    assert blocks, "docs/benchmarks.md has no result blocks"
    used = {name for _, name, _, _, _ in blocks}
    assert used == {p.stem for p in (ROOT / "bench" / "results").glob("*.json")}, "a results file is not shown"
    assert mod.rendered_page(text) == text, "out of date: run scripts/render_benchmarks.py"
