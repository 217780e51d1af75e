"""Every node parameter is documented in its params file, and the files only name real parameters."""
import re
from pathlib import Path

import yaml

from march_ros.nodes import filter_node

ROOT = Path(__file__).resolve().parent.parent


def _documented(path: Path, node: str) -> set:
    text = path.read_text()
    params = set((yaml.safe_load(text)[node]["ros__parameters"] or {}).keys())
    # commented-out optional parameters: "    # name: value"
    params |= set(re.findall(r"^\s+#\s*([A-Za-z_]+):", text, flags=re.M))
    return params


def test_filter_params_file_documents_every_parameter():
    assert _documented(ROOT / "config" / "cbf_filter.yaml", "cbf_filter") == set(filter_node.PARAMETERS)
