"""Write the result blocks of docs/benchmarks.md from bench/results/*.json (bench/results.py).

A block is::

    <!-- results: filter_compute/calls -->
    ...generated: the command, commit, machine, load, then the table...
    <!-- end results -->

or, for a table whose file records the commands of each row (``commands``, bench/refine_table.py)::

    <!-- results: refine_tube/cells:commands -->
    ...generated: a collapsed list, per row, of the exact commands that measured it...
    <!-- end results -->

    .venv/bin/python scripts/render_benchmarks.py           # rewrite the blocks
    .venv/bin/python scripts/render_benchmarks.py --check   # exit 1 if a block is out of date
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.results import load_results  # noqa: E402

PAGE = ROOT / "docs" / "benchmarks.md"
BLOCK = re.compile(r"(<!-- results: ([\w.-]+)/([\w.-]+)(?::(commands))? -->\n)(.*?)(<!-- end results -->)", re.S)


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.5g}" if abs(v) < 1 else f"{v:,.4g}" if abs(v) < 1e4 else f"{v:,.0f}"
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,d}"
    return str(v).replace("|", "\\|")


def _load(doc: dict) -> str:
    if "load_average_start" in doc:
        return f"load average {doc['load_average_start']:g} at the start and {doc['load_average']:g} at the end"
    return f"load average {doc['load_average']:g} at the end"


def render_commands(name: str, table: str) -> str:
    """The Markdown of a ``:commands`` block: per row of the table, the commands that measured it."""
    t = load_results(name)["tables"][table]
    if "commands" not in t:
        raise KeyError(f"bench/results/{name}.json: table {table!r} records no commands")
    lines = ["<details><summary>The command of every cell</summary>", ""]
    lines += [f"- {_cell(row[0])}: " + "; ".join(f"`{c}`" for c in cmds) for row, cmds in zip(t["rows"], t["commands"])]
    return "\n".join(lines + ["", "</details>"]) + "\n"


def render_block(name: str, table: str, kind: str | None = None) -> str:
    """The Markdown of one block (without its markers); ``kind`` ``commands``: the commands of its rows."""
    if kind == "commands":
        return render_commands(name, table)
    doc = load_results(name)
    t = doc["tables"][table]
    head = (f"`{doc['command']}` at commit {doc['commit']}{' (with local changes)' if doc['dirty'] else ''}, "
            f"{doc['date'][:10]}, {doc['machine']}, {_load(doc)}"
            + (f". {doc['notes']}" if doc.get("notes") else "") + ":")
    lines = [head, "", "| " + " | ".join(t["columns"]) + " |", "|" + "---|" * len(t["columns"])]
    lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in t["rows"]]
    return "\n".join(lines) + "\n"


START = re.compile(r"^<!-- results: [^>]*-->", re.M)  # markers start a line (prose may quote them)
END = "<!-- end results -->"


def check_markers(text: str) -> None:
    """Every start marker has its end marker before the next block starts (else a rewrite would swallow the
    text up to a later block's end); ValueError names the line."""
    marks = sorted([(m.start(), "start") for m in START.finditer(text)] +
                   [(m.start(), "end") for m in re.finditer("^" + re.escape(END), text, re.M)])
    open_at = None
    for pos, kind in marks:
        line = text.count("\n", 0, pos) + 1
        if kind == "start":
            if open_at is not None:
                raise ValueError(f"docs/benchmarks.md:{open_at}: a results block without '{END}' before the next "
                                 "block; close it")
            if not BLOCK.match(text, pos):
                raise ValueError(f"docs/benchmarks.md:{line}: malformed results marker; write "
                                 "'<!-- results: <file>/<table>[:commands] -->'")
            open_at = line
        else:
            if open_at is None:
                raise ValueError(f"docs/benchmarks.md:{line}: '{END}' without a results block before it")
            open_at = None
    if open_at is not None:
        raise ValueError(f"docs/benchmarks.md:{open_at}: a results block without '{END}'; close it")


def rendered_page(text: str) -> str:
    """``text`` with every block rewritten from its results file (ValueError for unbalanced markers)."""
    check_markers(text)
    return BLOCK.sub(lambda m: m.group(1) + render_block(m.group(2), m.group(3), m.group(4)) + m.group(6), text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    text = PAGE.read_text()
    new = rendered_page(text)
    if new == text:
        print("docs/benchmarks.md: result blocks up to date")
        return 0
    if args.check:
        print("docs/benchmarks.md: result blocks out of date; run scripts/render_benchmarks.py")
        return 1
    PAGE.write_text(new)
    print("docs/benchmarks.md: result blocks rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
