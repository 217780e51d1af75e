"""Helpers for cross-process ROS 2 tests that stay on loopback.

* :func:`allocate_domain_id` picks a ROS_DOMAIN_ID (1..101) that no other test
  run on this machine holds (an flock per id, held for the session).
* :class:`RosTestEnv` is the loopback environment of one test session.
* :class:`NodeProcess` runs ``python -m <module> --ros-args ...`` in its own
  process (and process group) with that environment, logs stdout+stderr to a
  file and stops it with SIGINT, then SIGKILL.
* :class:`NodeLauncher` starts and tracks node processes and stops them all.

rclpy is never imported here; the generated interfaces are not needed either.
"""

from __future__ import annotations

import fcntl
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Iterable, Sequence

REPO_ROOT = Path(__file__).resolve().parent.parent
NODES_DIR = Path(__file__).resolve().parent / "nodes"

if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from march_ros.ros_env import DISCOVERY_RANGE, loopback_env  # noqa: E402

#: Variables that make up the loopback environment (checked on every process).
LOOPBACK_KEYS = (
    "ROS_AUTOMATIC_DISCOVERY_RANGE",
    "ROS_DOMAIN_ID",
    "ROS_LOG_DIR",
    "FASTDDS_DEFAULT_PROFILES_FILE",
)


def allocate_domain_id(lock_dir: str | None = None, first: int | None = None) -> tuple[int, IO]:
    """Pick a ROS domain id in 1..101 not held by another run on this machine.

    Each id is guarded by an exclusive ``flock`` on ``<lock_dir>/<id>.lock``;
    the lock lives as long as the returned file object stays open (the kernel
    drops it when the process dies, so crashed runs leave nothing stale).

    Args:
        lock_dir: directory of the lock files (default ``$TMPDIR/march_ros_domains``).
        first: id to try first (default derived from the pid), then upwards, wrapping.

    Returns:
        ``(domain_id, lock_file)``; keep ``lock_file`` open for the session.

    Raises:
        RuntimeError: if all 101 ids are taken.
    """
    lock_dir = lock_dir or os.path.join(tempfile.gettempdir(), "march_ros_domains")
    os.makedirs(lock_dir, exist_ok=True)
    start = first if first is not None else os.getpid() % 101
    for k in range(101):
        dom = 1 + (start - 1 + k) % 101
        f = open(os.path.join(lock_dir, f"{dom}.lock"), "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        return dom, f
    raise RuntimeError("no free ROS domain id in 1..101")


@dataclass
class RosTestEnv:
    """The loopback ROS environment of one test session."""

    domain_id: int
    log_dir: Path
    env: dict
    _lock: IO | None = field(default=None, repr=False)
    _saved: dict = field(default_factory=dict, repr=False)

    @classmethod
    def create(cls, base_dir: Path) -> "RosTestEnv":
        """Allocate a domain id and a ROS log dir under ``base_dir``.

        An ROS_DOMAIN_ID already in the environment (e.g. from .ci/run) is tried
        first, but only taken if no other run on this machine holds it.
        """
        first = None
        try:
            first = int(os.environ.get("ROS_DOMAIN_ID", ""))
        except ValueError:
            pass
        if first is not None and not 1 <= first <= 101:
            first = None
        dom, lock = allocate_domain_id(first=first)
        log_dir = Path(base_dir) / "ros_log"
        env = loopback_env(domain_id=dom, log_dir=str(log_dir), base=dict(os.environ))
        return cls(domain_id=dom, log_dir=log_dir, env=env, _lock=lock)

    def apply(self) -> None:
        """Put the loopback variables (and PYTHONPATH) into this process' ``os.environ``."""
        for key in LOOPBACK_KEYS + ("PYTHONPATH",):
            self._saved[key] = os.environ.get(key)
            if key in self.env:
                os.environ[key] = self.env[key]
        self._saved["ROS_STATIC_PEERS"] = os.environ.pop("ROS_STATIC_PEERS", None)

    def restore(self) -> None:
        """Undo :meth:`apply` and release the domain id."""
        for key, val in self._saved.items():
            if val is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = val
        self._saved.clear()
        if self._lock is not None:
            self._lock.close()
            self._lock = None


def proc_environ(pid: int) -> dict[str, str]:
    """Return the environment a running process was exec'd with (Linux /proc)."""
    raw = Path(f"/proc/{pid}/environ").read_bytes()
    out: dict[str, str] = {}
    for item in raw.split(b"\0"):
        if b"=" in item:
            k, v = item.split(b"=", 1)
            out[k.decode(errors="replace")] = v.decode(errors="replace")
    return out


class NodeProcess:
    """A Python module run as a ROS node in a separate process.

    Command: ``[sys.executable, "-m", module, *args, "--ros-args", *ros_args]``.
    stdout and stderr go to ``log_path``. The process gets its own process group
    so it can be stopped together with anything it spawned.
    """

    def __init__(
        self,
        module: str,
        env: dict,
        log_path: Path,
        args: Sequence[str] = (),
        ros_args: Sequence[str] = (),
        python_path: Iterable[str | os.PathLike] = (),
        cwd: str | os.PathLike | None = None,
    ) -> None:
        self.module = module
        self.log_path = Path(log_path)
        self.env = dict(env)
        extra = [str(p) for p in python_path]
        if extra:
            old = self.env.get("PYTHONPATH", "")
            self.env["PYTHONPATH"] = os.pathsep.join(extra + ([old] if old else []))
        self.cmd = [sys.executable, "-m", module, *args]
        if ros_args:
            self.cmd += ["--ros-args", *ros_args]
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")
        self.popen = subprocess.Popen(
            self.cmd,
            env=self.env,
            cwd=str(cwd or REPO_ROOT),
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.exec_env: dict[str, str] | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_text(self) -> str:
        """Current contents of the log file."""
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def wait_for_log(self, pattern: str, timeout: float = 30.0) -> re.Match:
        """Wait until ``pattern`` (a regex) appears in the log.

        Raises:
            RuntimeError: if the process exits first.
            TimeoutError: if it does not appear within ``timeout`` seconds.
        """
        rx = re.compile(pattern, re.M)
        deadline = time.monotonic() + timeout
        while True:
            m = rx.search(self.log_text())
            if m:
                return m
            if not self.alive():
                raise RuntimeError(
                    f"{self.module} exited with {self.popen.returncode} before "
                    f"/{pattern}/; log:\n{self.log_text()[-4000:]}")
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"{self.module}: no /{pattern}/ within {timeout:.0f} s; log:\n"
                    f"{self.log_text()[-4000:]}")
            time.sleep(0.05)

    def snapshot_environ(self) -> dict[str, str]:
        """Read and keep the process' exec environment (after the wheels' re-exec)."""
        self.exec_env = proc_environ(self.pid)
        return self.exec_env

    def stop(self, timeout: float = 10.0) -> int:
        """Stop the node: SIGINT, wait up to ``timeout`` s, then SIGKILL its group.

        Returns:
            The exit code (negative signal number if killed).
        """
        if self.alive():
            if self.exec_env is None:
                try:
                    self.snapshot_environ()
                except OSError:
                    pass
            try:
                self.popen.send_signal(signal.SIGINT)
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(self.popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.popen.wait(timeout=10)
        if not self._log.closed:
            self._log.close()
        return self.popen.returncode


class NodeLauncher:
    """Starts node processes with the session's loopback env; stops them all."""

    def __init__(self, ros_env: RosTestEnv, log_dir: Path) -> None:
        self.ros_env = ros_env
        self.log_dir = Path(log_dir)
        self.processes: list[NodeProcess] = []

    def start(
        self,
        module: str,
        *args: str,
        ros_args: Sequence[str] = (),
        python_path: Iterable[str | os.PathLike] = (),
        name: str | None = None,
        env: dict | None = None,
    ) -> NodeProcess:
        """Start ``python -m module`` as a node; log to ``<log_dir>/<name>.log``.

        ``env`` entries are added on top of the session env, but the loopback
        variables always come from the session.
        """
        full_env = dict(self.ros_env.env)
        if env:
            full_env.update(env)
        for key in LOOPBACK_KEYS:
            if key in self.ros_env.env:
                full_env[key] = self.ros_env.env[key]
        name = name or module.rsplit(".", 1)[-1]
        log_path = self.log_dir / f"{name}-{len(self.processes)}.log"
        proc = NodeProcess(module, full_env, log_path, args=args, ros_args=ros_args,
                           python_path=python_path)
        self.processes.append(proc)
        return proc

    def stop_all(self, timeout: float = 10.0) -> dict[str, int]:
        """Stop every started process (newest first); return name -> exit code."""
        codes: dict[str, int] = {}
        for proc in reversed(self.processes):
            codes[proc.log_path.stem] = proc.stop(timeout)
        return codes


def assert_loopback(environ: dict, expect_domain: int | None = None, who: str = "process") -> None:
    """Assert that an environment keeps DDS on loopback."""
    got = environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    assert got == DISCOVERY_RANGE, f"{who}: ROS_AUTOMATIC_DISCOVERY_RANGE={got!r}"
    assert "ROS_STATIC_PEERS" not in environ, f"{who}: ROS_STATIC_PEERS is set"
    assert environ.get("ROS_LOG_DIR"), f"{who}: ROS_LOG_DIR not set"
    prof = environ.get("FASTDDS_DEFAULT_PROFILES_FILE")
    assert prof and os.path.isfile(prof), f"{who}: FASTDDS_DEFAULT_PROFILES_FILE={prof!r}"
    if expect_domain is not None:
        assert environ.get("ROS_DOMAIN_ID") == str(expect_domain), (
            f"{who}: ROS_DOMAIN_ID={environ.get('ROS_DOMAIN_ID')!r}, expected {expect_domain}")


def matched_client(node, executor, srv_type, name: str, probe, proc: NodeProcess | None = None,
                   timeout: float = 60.0, resend_every: float = 2.0):
    """A client of service ``name`` whose answers are known to arrive.

    ``wait_for_service`` only says that this client discovered the server's endpoints. Fast DDS drops a
    response sent before the *server* discovered the client's response reader ("failed to send response
    (timeout): client will not receive response"), and a call waiting on it waits forever. ``probe`` is a
    request with no side effect (one the server rejects at once, or a query); it is sent until one answer
    arrives, after which the response path is matched and stays matched for the client's lifetime.
    """
    cli = node.create_client(srv_type, name)
    deadline = time.monotonic() + timeout

    def where() -> str:
        return proc.log_text()[-3000:] if proc is not None else ""

    assert cli.wait_for_service(timeout_sec=timeout), f"{name} not available; log:\n{where()}"
    while True:
        fut = cli.call_async(probe)
        resend_at = time.monotonic() + resend_every
        while not fut.done() and time.monotonic() < min(resend_at, deadline):
            executor.spin_once(timeout_sec=0.05)
            assert proc is None or proc.alive(), f"server died:\n{where()}"
        if fut.done():
            return cli
        cli.remove_pending_request(fut)
        assert time.monotonic() < deadline, f"no answer from {name} within {timeout} s; log:\n{where()}"
