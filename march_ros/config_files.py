"""Where the shipped configuration files are: the one finder every part uses.

The package ships ``config/`` (problem files, node parameter files, the
loopback Fast DDS profile, the neural candidate). A name is looked up in

1. the source tree's ``config/`` (when running from a checkout),
2. ``share/march_ros/config/`` of every prefix in ``AMENT_PREFIX_PATH``,
3. ``share/march_ros/config/`` of the running interpreter's prefix (the venv
   the package is installed into) and of the prefix derived from this file's
   install location.

No ROS imports.
"""
from __future__ import annotations

import os
import sys
import sysconfig
from pathlib import Path

__all__ = ["source_root", "config_dirs", "find_config", "resolve_config"]

_PACKAGE = "march_ros"
_PACKAGE_DIR = Path(__file__).resolve().parent


def source_root() -> Path | None:
    """The repository root if this module runs from the source tree (``package.xml`` and ``config/`` next to
    the ``march_ros/`` package directory; an installed copy in site-packages has neither), else None."""
    root = _PACKAGE_DIR.parent
    if (root / "package.xml").is_file() and (root / "config").is_dir():
        return root
    return None


def config_dirs() -> list[Path]:
    """The folders searched for shipped files, in order (they need not exist)."""
    dirs: list[Path] = []
    root = source_root()
    if root is not None:
        dirs.append(root / "config")
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share" / _PACKAGE / "config")
    dirs.append(Path(sys.prefix) / "share" / _PACKAGE / "config")
    try:  # <prefix>/lib/pythonX.Y/site-packages/march_ros/config_files.py -> <prefix>
        purelib = Path(sysconfig.get_paths()["purelib"]).resolve()
        if _PACKAGE_DIR.parent == purelib:
            dirs.append(_PACKAGE_DIR.parents[3] / "share" / _PACKAGE / "config")
    except (KeyError, IndexError):
        pass
    return list(dict.fromkeys(dirs))  # in order, each once


def find_config(name: str) -> Path | None:
    """The first shipped file ``name`` (e.g. ``cruise.yaml``, ``neural/quadcopter_ncbf.npz``), resolved; None
    if no folder of :func:`config_dirs` has it."""
    for d in config_dirs():
        if (d / name).is_file():
            return (d / name).resolve()
    return None


def resolve_config(path: str) -> str:
    """``path`` as given if it is a file, else a shipped file: ``config/cruise.yaml`` and ``cruise.yaml`` both
    name the shipped ``cruise.yaml``. FileNotFoundError says where it was looked for."""
    p = Path(path)
    if p.is_file():
        return str(p.resolve())
    if not p.is_absolute():
        parts = p.parts[1:] if p.parts and p.parts[0] == "config" else p.parts
        found = find_config(str(Path(*parts))) if parts else None
        if found is not None:
            return str(found)
    raise FileNotFoundError(f"{path!r} not found (looked in . and {[str(d) for d in config_dirs()]})")
