"""docs/benchmarks.md's result blocks are written from bench/results/*.json, and each file names its run."""
from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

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
            if "commands" in table:  # one list of commands per row, each a command line
                assert len(table["commands"]) == len(table["rows"]), (path, name)
                assert all(c and all(isinstance(x, str) and x.startswith(".venv/bin/") for x in c)
                           for c in table["commands"]), (path, name)


def test_the_page_blocks_are_what_the_results_files_give():
    mod = _renderer()
    text = mod.PAGE.read_text()
    blocks = mod.BLOCK.findall(text)
    assert blocks, "docs/benchmarks.md has no result blocks"
    used = {b[1] for b in blocks}
    assert used == {p.stem for p in (ROOT / "bench" / "results").glob("*.json")}, "a results file is not shown"
    for _, name, table, kind, _, _ in blocks:  # every block type renders from its file
        assert mod.render_block(name, table, kind or None).strip(), (name, table, kind)
    assert mod.rendered_page(text) == text, "out of date: run scripts/render_benchmarks.py"


@pytest.fixture
def fake_results(tmp_path, monkeypatch):
    mod = _renderer()
    doc = {"name": "fake", "command": ".venv/bin/python bench/refine_table.py fake --results", "commit": "abc1234",
           "dirty": False, "machine": "CPU, 2 cores, Linux", "load_average": 1.5, "load_average_start": 0.5,
           "date": "2026-12-21T18:00:00Z", "notes": "one run each",
           "tables": {"cells": {"columns": ["grid", "H", "IoU"], "rows": [["75x75", 139455, 0.998764], ["a|b", 2, 1.0]],
                                "commands": [[".venv/bin/march refine --grid 75,75 --json"],
                                             [".venv/bin/march refine --json", ".venv/bin/march compare a b --json"]]},
                      "plain": {"columns": ["x"], "rows": [[1.5]]}}}
    (tmp_path / "fake.json").write_text(json.dumps(doc))
    monkeypatch.setattr(mod, "load_results", lambda name: json.loads((tmp_path / f"{name}.json").read_text()))
    return mod


def test_a_table_block_gives_the_run_and_the_table(fake_results):
    mod = fake_results
    page = "x\n<!-- results: fake/cells -->\nold\n<!-- end results -->\n"
    out = mod.rendered_page(page)
    assert ("`.venv/bin/python bench/refine_table.py fake --results` at commit abc1234, 2026-12-21, CPU, 2 cores, "
            "Linux, load average 0.5 at the start and 1.5 at the end. one run each:") in out
    assert "| 75x75 | 139,455 | 0.99876 |" in out and "| a\\|b | 2 | 1 |" in out
    assert mod.rendered_page(out) == out


def test_a_commands_block_lists_the_commands_of_every_row(fake_results):
    mod = fake_results
    out = mod.rendered_page("<!-- results: fake/cells:commands -->\n<!-- end results -->\n")
    assert "- 75x75: `.venv/bin/march refine --grid 75,75 --json`\n" in out
    assert "- a\\|b: `.venv/bin/march refine --json`; `.venv/bin/march compare a b --json`\n" in out
    assert out.startswith("<!-- results: fake/cells:commands -->\n<details>") and "</details>\n<!-- end" in out
    with pytest.raises(KeyError, match="records no commands"):
        mod.rendered_page("<!-- results: fake/plain:commands -->\n<!-- end results -->\n")


@pytest.mark.parametrize("text, where", [
    ("x\n<!-- results: a/b -->\nold\n<!-- /results -->\n\n<!-- results: c/d -->\n<!-- end results -->\n", ":2: "),
    ("<!-- results: a/b -->\nnever closed\n", ":1: "),
    ("text\n<!-- end results -->\n", ":2: "),
    ("<!-- results: a b -->\n<!-- end results -->\n", "malformed"),
])
def test_unbalanced_markers_are_refused_not_rewritten(text, where):
    """A block without its end marker would otherwise swallow the page up to the next block's end."""
    mod = _renderer()
    with pytest.raises(ValueError, match=where):
        mod.rendered_page(text)
