"""Starting ROS node processes safely: leased domain ids, loopback only, teardown by PID.

Used by the topic-based integration tests (tests/rosharness.py) and by the benchmarks that run
real node processes (``peghole bench bridge``). No rclpy import.

- :func:`lease_domain_id` takes an exclusive lock file under /tmp, so parallel runs (of anyone on
  this machine) never share a ROS_DOMAIN_ID;
- :func:`ros_environment` forces ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (discovery on
  loopback only);
- :class:`NodeProcess` runs a console script under ``timeout -k`` in a process group of its
  own and stops it by PID: SIGINT, then SIGTERM, then SIGKILL to the group, asserting no orphan;
- :func:`clean_fastdds_shm` / :func:`zombie_shm_files` deal with the shared-memory files that
  killed Fast DDS processes leave in /dev/shm.
"""
from __future__ import annotations

import fcntl
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

# One implementation for every node (peghole_dmp imports nothing heavy; the bridge depends on it).
from peghole_dmp.command_stream import apply_realtime_priority  # noqa: F401 - re-exported

#: The repository (where config/ lives) when running from a source checkout.
REPO_ROOT = Path(__file__).resolve().parents[3]
VENV_BIN = Path(sys.executable).parent
CONFIG_DIR = REPO_ROOT / "config"
SHM_DIR = Path("/dev/shm")
DOMAIN_LOCK_DIR = Path(os.environ.get("PEGHOLE_DOMAIN_LOCK_DIR", "/tmp/peghole-ros-domains"))
#: Domain ids leased by default ("lo-hi", inclusive). 57/58 are make demo/bench's defaults and
#: 60-99 are left for manual runs.
DOMAIN_RANGE = os.environ.get("PEGHOLE_TEST_DOMAINS", "10-56")


# ---------------------------------------------------------------------------- domain ids
@dataclass
class DomainLease:
    """An exclusively held ROS_DOMAIN_ID; released by :meth:`release` or when the process dies."""

    domain_id: int
    _fd: int | None = field(default=None, repr=False)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None


def _domain_range(spec: str) -> range:
    match = re.fullmatch(r"\s*(\d+)\s*-\s*(\d+)\s*", spec)
    if not match:
        raise ValueError(f"PEGHOLE_TEST_DOMAINS must look like 'lo-hi', got {spec!r}")
    lo, hi = int(match.group(1)), int(match.group(2))
    if not 0 <= lo <= hi <= 232:
        raise ValueError(f"domain range {spec!r} must satisfy 0 <= lo <= hi <= 232")
    return range(lo, hi + 1)


def lease_domain_id(spec: str = DOMAIN_RANGE) -> DomainLease:
    """Lease a free ROS_DOMAIN_ID from ``spec`` by taking its lock file (non-blocking flock).

    The scan starts at an offset derived from the PID so that parallel runs rarely contend; the
    lock lives as long as the returned lease (or the process), so a crashed run frees its id.

    Raises
    ------
    RuntimeError
        When every id of the range is leased.
    """
    ids = list(_domain_range(spec))
    DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
    start = os.getpid() % len(ids)
    for k in range(len(ids)):
        domain_id = ids[(start + k) % len(ids)]
        fd = os.open(DOMAIN_LOCK_DIR / f"{domain_id}.lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        return DomainLease(domain_id, fd)
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {spec}: all are leased (lock files in {DOMAIN_LOCK_DIR})")


def ros_environment(domain_id: int, log_dir: Path | None = None, extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a ROS child process: loopback only, on ``domain_id``.

    The bootstrapper's guard variable is dropped so that the child sets its own library path up.
    """
    env = dict(os.environ)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env.pop("ROS_STATIC_PEERS", None)
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; the discovery range below replaces it
    env.update(extra or {})
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # forced, whatever extra says
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONUNBUFFERED"] = "1"
    if log_dir is not None:
        env["ROS_LOG_DIR"] = str(log_dir)
    return env


# ---------------------------------------------------------------------------- processes
def _process_group_members(pgid: int) -> list[int]:
    """PIDs of live (non-zombie) processes whose process group is ``pgid``."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # Fields after the parenthesised command: state ppid pgrp ...
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            members.append(int(entry.name))
    return members


class NodeProcess:
    """A node process started under ``timeout -k`` in its own process group.

    Parameters
    ----------
    name : str
        Label for logs and errors.
    argv : sequence of str
        The command (console script first).
    env : dict
        Its environment (see :func:`ros_environment`).
    log_path : pathlib.Path
        File receiving its stdout and stderr.
    max_lifetime_s : float
        Hard limit enforced by ``timeout`` in case the harness itself dies.
    """

    def __init__(self, name: str, argv: Sequence[str], env: dict[str, str], log_path: Path,
                 max_lifetime_s: float = 900.0):
        self.name = name
        self.argv = list(argv)
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")
        # --foreground: timeout relays our signals to the node only (not twice via the group);
        # the group still exists (start_new_session) for the final SIGKILL and the orphan check.
        cmd = ["timeout", "--foreground", "-k", "5", f"{max_lifetime_s:g}", *self.argv]
        self.popen = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, cwd=REPO_ROOT if REPO_ROOT.is_dir() else None,
                                      start_new_session=True)
        self.pid = self.popen.pid  # the `timeout` process, leader of the group

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_text(self) -> str:
        if not self._log.closed:
            self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self, sigint_timeout: float = 5.0, sigterm_timeout: float = 3.0, sigkill_timeout: float = 3.0) -> int:
        """Stop by PID: SIGINT, then SIGTERM, then SIGKILL to the group; return the exit code.

        ``timeout`` relays SIGINT and SIGTERM to the node; SIGKILL cannot be relayed, so it goes
        to the whole process group (which is this process's own).

        Raises
        ------
        AssertionError
            When any process of the group is still alive afterwards (an orphan).
        """
        for sig, wait_s in ((signal.SIGINT, sigint_timeout), (signal.SIGTERM, sigterm_timeout)):
            if self.popen.poll() is not None:
                break
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.popen.wait(wait_s)
            except subprocess.TimeoutExpired:
                continue
        if self.popen.poll() is None or _process_group_members(self.pid):
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            try:
                self.popen.wait(sigkill_timeout)
            except subprocess.TimeoutExpired:
                pass
        deadline = time.monotonic() + sigkill_timeout
        while _process_group_members(self.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        self._log.close()
        orphans = _process_group_members(self.pid)
        assert not orphans, f"{self.name}: processes left behind after teardown: {orphans}"
        return self.popen.returncode


def start_node(name: str, executable: str, domain_id: int, log_dir: Path,
               params_file: str | Path | None = None, parameters: dict[str, Any] | None = None,
               extra_env: dict[str, str] | None = None, ros_args: Iterable[str] = (),
               max_lifetime_s: float = 900.0) -> NodeProcess:
    """Start a console script of the venv as a node process.

    Parameters
    ----------
    name : str
        Label (also the log file's name).
    executable : str
        Console script in the venv's bin (e.g. "sim_bridge").
    domain_id : int
        The leased ROS_DOMAIN_ID.
    log_dir : pathlib.Path
        Directory for the process's log and its ROS log files.
    params_file : path, optional
        A ``ros__parameters`` YAML (relative paths are taken from config/).
    parameters : dict, optional
        ``-p name:=value`` overrides.
    """
    exe = VENV_BIN / executable
    if not exe.exists():
        raise FileNotFoundError(f"console script not found: {exe} (run `make setup`)")
    argv = [str(exe), "--ros-args"]
    if params_file is not None:
        path = Path(params_file)
        path = path if path.is_absolute() else CONFIG_DIR / path
        if not path.exists():
            raise FileNotFoundError(f"parameter file not found: {path}")
        argv += ["--params-file", str(path)]
    for key, value in (parameters or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        argv += ["-p", f"{key}:={value}"]
    argv += list(ros_args)
    log_dir = Path(log_dir)
    return NodeProcess(name, argv, ros_environment(domain_id, log_dir / "ros", extra_env), log_dir / f"{name}.log",
                       max_lifetime_s=max_lifetime_s)


# ---------------------------------------------------------------------------- shared memory
_SEGMENT_LOCK = re.compile(r"^fastrtps_(port\d{1,5}|[0-9a-z]{16})(_el|_sl)$")


def fastdds_shm_files() -> set[str]:
    """Names of the Fast DDS shared-memory files in /dev/shm."""
    try:
        return {p.name for p in SHM_DIR.iterdir() if p.name.startswith("fastrtps_")}
    except FileNotFoundError:
        return set()


def _lock_held(path: Path) -> bool:
    """True when some process holds the flock Fast DDS keeps on a live segment's lock file."""
    try:
        with open(path, "ab") as fd:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    except OSError:
        return True


def zombie_shm_files(names: Iterable[str]) -> list[str]:
    """Those of ``names`` that are lock files of segments/ports whose owner is gone."""
    zombies = []
    for name in sorted(names):
        if _SEGMENT_LOCK.match(name) and (SHM_DIR / name).exists() and not _lock_held(SHM_DIR / name):
            zombies.append(name)
    return zombies


def _mapped_shm_files() -> set[str]:
    """Names of the /dev/shm files some live process maps (any process, not only ours)."""
    names: set[str] = set()
    for maps in Path("/proc").glob("[0-9]*/maps"):
        try:
            text = maps.read_text(errors="replace")
        except OSError:  # the process ended, or is not ours to read
            continue
        names.update(m.group(1) for m in re.finditer(r"/dev/shm/(\S+)", text))
    return names


def remove_unmapped_port_segments() -> list[str]:
    """Remove Fast DDS port segments (and their ``sem.*_mutex``) that no live process maps.

    ``fastdds shm clean`` only judges segments by their ``_el``/``_sl`` lock files; the port
    files of killed or crashed participants have none, so they accumulate. A port file that no
    process has mapped is not in use by anyone (a participant maps its port for its lifetime).
    """
    mapped = _mapped_shm_files()
    removed = []
    for path in SHM_DIR.glob("fastrtps_port*"):
        if path.name.endswith(("_el", "_sl")) or path.name in mapped:
            continue
        for victim in (path, SHM_DIR / f"sem.{path.name}_mutex"):
            try:
                victim.unlink()
                removed.append(victim.name)
            except FileNotFoundError:
                pass
    for sem in SHM_DIR.glob("sem.fastrtps_port*_mutex"):  # mutexes whose port file is already gone
        port = sem.name[len("sem."):-len("_mutex")]
        if not (SHM_DIR / port).exists() and port not in mapped:
            sem.unlink(missing_ok=True)
            removed.append(sem.name)
    return removed


def clean_fastdds_shm(timeout_s: float = 20.0) -> str:
    """Remove the shared memory of dead Fast DDS participants; return what was done.

    Runs ``fastdds shm clean`` (segments whose lock files say their owner is gone), then removes
    the port segments no live process maps (see :func:`remove_unmapped_port_segments`).
    """
    tool = VENV_BIN.parent / "tools" / "fastdds" / "fastdds.py"
    report = ""
    if tool.exists():
        done = subprocess.run(["timeout", "-k", "2", f"{timeout_s:g}", sys.executable, str(tool), "shm", "clean"],
                              capture_output=True, text=True, env=ros_environment(0))
        report = done.stdout + done.stderr
    else:
        report = f"fastdds tool not found at {tool}\n"
    removed = remove_unmapped_port_segments()
    return report + (f"removed {len(removed)} unmapped port segment files\n" if removed else "")


def main(argv: list[str] | None = None) -> int:
    """``python -m peghole_sim_bridge.ros_processes --remove-unmapped-port-segments``: what ``make
    test`` runs after the test process has exited (its own participants' port segments stay
    mapped, so in use, until then)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m peghole_sim_bridge.ros_processes")
    parser.add_argument("--remove-unmapped-port-segments", action="store_true", required=True,
                        help="remove the Fast DDS port segments in /dev/shm that no live process maps")
    parser.parse_args(argv)
    removed = remove_unmapped_port_segments()
    if removed:
        print(f"[shm] removed {len(removed)} Fast DDS port segment files no live process maps: {', '.join(removed)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
