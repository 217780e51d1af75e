"""Check that the version is the same everywhere it is written (run by `make lint`).

package.xml is the source; setup.py reads it; march_ros/__init__.py and the newest
release heading of CHANGELOG.md must match it.
"""
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    source = ET.parse(ROOT / "package.xml").getroot().findtext("version").strip()
    found = {}
    init = re.search(r'^__version__ = "([^"]+)"', (ROOT / "march_ros" / "__init__.py").read_text(), re.M)
    found["march_ros/__init__.py"] = init.group(1) if init else None
    release = re.search(r"^## \[?(\d+\.\d+\.\d+)\]?", (ROOT / "CHANGELOG.md").read_text(), re.M)
    found["CHANGELOG.md"] = release.group(1) if release else None
    bad = {k: v for k, v in found.items() if v != source}
    for path, version in bad.items():
        print(f"{path}: version {version!r}, package.xml says {source!r}", file=sys.stderr)
    if not bad:
        print(f"version {source}: package.xml, setup.py, march_ros/__init__.py, CHANGELOG.md")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
