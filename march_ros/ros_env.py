"""Loopback-only ROS 2 environment for every process of this project.

DDS must never leave the loopback interface. With ROS 2 Kilted that takes
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (``ROS_LOCALHOST_ONLY`` is ignored);
as a second guard ``FASTDDS_DEFAULT_PROFILES_FILE`` points at
``config/fastdds_localhost.xml``, a Fast DDS profile with only 127.0.0.1 UDP and
shared-memory transports. Each run also gets its own ``ROS_DOMAIN_ID`` (so
parallel runs don't cross-talk) and a ``ROS_LOG_DIR`` in a temp dir (so logs
don't pile up in ``~/.ros/log``).

The product nodes never call this module: they take the ROS environment they
are given. The test harness, the launcher, the demos and the benchmarks use
:func:`loopback_env` for the environment of their child processes and
:func:`apply_loopback_env` for their own process. This module does not import
rclpy.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .config_files import find_config, source_root

__all__ = [
    "DISCOVERY_RANGE",
    "PROFILE_NAME",
    "default_domain_id",
    "find_fastdds_profile",
    "source_root",
    "loopback_env",
    "apply_loopback_env",
]

#: Value of ROS_AUTOMATIC_DISCOVERY_RANGE that keeps discovery on loopback.
DISCOVERY_RANGE = "LOCALHOST"
#: File name of the loopback-only Fast DDS profile (in config/ resp. share/march_ros/config/).
PROFILE_NAME = "fastdds_localhost.xml"

def find_fastdds_profile() -> Path | None:
    """Locate ``fastdds_localhost.xml`` among the shipped files (:func:`march_ros.config_files.find_config`)."""
    return find_config(PROFILE_NAME)


def default_domain_id(pid: int | None = None) -> int:
    """Derive a ROS domain id in 1..101 from a process id (default: this process).

    1..101 stays inside the range that Fast DDS maps to valid UDP ports on
    Linux (0..101) and avoids the default domain 0.
    """
    if pid is None:
        pid = os.getpid()
    return 1 + pid % 101


def _pythonpath_with(root: Path | None, current: str | None) -> str | None:
    """Return PYTHONPATH with ``root`` first (deduplicated), or ``current`` if root is None."""
    if root is None:
        return current
    parts = [p for p in (current or "").split(os.pathsep) if p]
    rs = str(root)
    parts = [rs] + [p for p in parts if os.path.abspath(p) != rs]
    return os.pathsep.join(parts)


def loopback_env(
    domain_id: int | None = None,
    log_dir: str | None = None,
    base: dict | None = None,
) -> dict:
    """Return an environment dict for a loopback-only ROS 2 process.

    Args:
        domain_id: ROS_DOMAIN_ID to use; default derived from this process'
            pid into 1..101 (see :func:`default_domain_id`).
        log_dir: ROS_LOG_DIR to use; default a fresh temp dir.
        base: environment to start from (copied, not modified); default
            ``os.environ``.

    Returns:
        A new dict with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
        ``ROS_DOMAIN_ID``, ``ROS_LOG_DIR``, ``FASTDDS_DEFAULT_PROFILES_FILE``
        (when the profile is found) and, when running from the source tree,
        ``PYTHONPATH`` with the repository root first. ``ROS_STATIC_PEERS`` is
        removed (it would add non-loopback peers).

    Raises:
        ValueError: if ``domain_id`` is outside 0..232.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None:
        domain_id = default_domain_id()
    domain_id = int(domain_id)
    if not 0 <= domain_id <= 232:
        raise ValueError(f"ROS domain id {domain_id} outside 0..232")
    if log_dir is None:
        log_dir = tempfile.mkdtemp(prefix="march_ros_log_")
    else:
        os.makedirs(log_dir, exist_ok=True)

    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = DISCOVERY_RANGE
    env.pop("ROS_STATIC_PEERS", None)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_LOG_DIR"] = str(log_dir)
    profile = find_fastdds_profile()
    if profile is not None:
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)
    pythonpath = _pythonpath_with(source_root(), env.get("PYTHONPATH"))
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath
    return env


def apply_loopback_env() -> dict:
    """Set the loopback ROS environment in ``os.environ`` where not already set.

    Call at the start of every node's ``main()``, before ``rclpy.init()``.
    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is always forced to ``LOCALHOST`` (the
    network rule is not negotiable) and ``ROS_STATIC_PEERS`` is removed; an
    existing ``ROS_DOMAIN_ID``, ``ROS_LOG_DIR`` or
    ``FASTDDS_DEFAULT_PROFILES_FILE`` (e.g. set by a test harness or launcher)
    is kept. ``PYTHONPATH`` is not touched (this process is already running).

    Returns:
        The dict of variables that were set or changed.
    """
    changed: dict = {}
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != DISCOVERY_RANGE:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = DISCOVERY_RANGE
        changed["ROS_AUTOMATIC_DISCOVERY_RANGE"] = DISCOVERY_RANGE
    if "ROS_STATIC_PEERS" in os.environ:
        del os.environ["ROS_STATIC_PEERS"]
        changed["ROS_STATIC_PEERS"] = None
    need_log = not os.environ.get("ROS_LOG_DIR")
    env = loopback_env(
        domain_id=int(os.environ["ROS_DOMAIN_ID"]) if os.environ.get("ROS_DOMAIN_ID") else None,
        log_dir=None if need_log else os.environ["ROS_LOG_DIR"],
        base={},
    )
    for key in ("ROS_DOMAIN_ID", "ROS_LOG_DIR", "FASTDDS_DEFAULT_PROFILES_FILE"):
        if key in env and not os.environ.get(key):
            os.environ[key] = env[key]
            changed[key] = env[key]
    return changed
