"""Write config/refiner.yaml, config/cbf_filter.yaml and the parameter tables of docs/nodes.md from the nodes'
parameter schemas (march_ros/nodes/parameter_docs.py).

    .venv/bin/python scripts/generate_parameter_docs.py           # write the files
    .venv/bin/python scripts/generate_parameter_docs.py --check   # exit 1 if one is out of date
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from march_ros.nodes.parameter_docs import rendered_files  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 if a file is out of date")
    args = ap.parse_args()
    stale = []
    for path, text in rendered_files(ROOT).items():
        current = path.read_text() if path.exists() else None
        if current != text:
            stale.append(path.relative_to(ROOT))
            if not args.check:
                path.write_text(text)
    if args.check and stale:
        print("out of date (run scripts/generate_parameter_docs.py): " + ", ".join(map(str, stale)))
        return 1
    print(("wrote " if stale else "up to date: ") + (", ".join(map(str, stale)) if stale else "all files"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
