"""``peghole graph up``: start the node graph, supervise it, show its logs, stop it cleanly.

Profiles (parameter files from config/):

* ``sim``: the sim bridge (stands in for ur_robot_driver, the FT300 and the camera) and, when a
  library is given, the classifier and (for a skill library, with library.json) the skill
  executor, on a leased ROS_DOMAIN_ID, discovery on loopback only;
* ``real``: no bridge; the classifier and the skill executor use the topics ur_robot_driver
  publishes (start the driver yourself and switch it to forward_position_controller, see the
  README), on the ROS_DOMAIN_ID of your environment.

Every node's output is printed with its name as prefix. Ctrl-C (or SIGTERM) stops every node by
PID (SIGINT, then SIGTERM, then SIGKILL); if one node dies the others are stopped too and the
command exits non-zero naming it. ``realtime_priority`` (1-99) runs every node's threads under
SCHED_FIFO, as the UR driver's recommended real-time setup does (needs CAP_SYS_NICE; a node that
may not logs why and runs at normal priority). The equivalent on a full ROS 2 install::

    ros2 run peghole_sim_bridge sim_bridge --ros-args --params-file config/sim_bridge.yaml
    ros2 run peghole_classifier classifier --ros-args --params-file config/classifier.yaml -p library:=LIB
    ros2 run peghole_dmp skill_executor --ros-args --params-file config/skill_executor.yaml -p library:=LIB
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

PROFILES = {
    "sim": [("sim_bridge", "sim_bridge", "sim_bridge.yaml"), ("classifier", "classifier", "classifier.yaml"),
            ("skill_executor", "skill_executor", "skill_executor.yaml")],
    "real": [("classifier", "classifier", "classifier.yaml"),
             ("skill_executor", "skill_executor", "skill_executor.yaml")],
}


def _follow(name: str, path: Path, stop: threading.Event, out) -> None:
    """Print new lines of a node's log file, prefixed with its name."""
    pos = 0
    width = 12
    while True:
        try:
            with open(path, "rb") as f:
                f.seek(pos)
                chunk = f.read()
                pos = f.tell()
        except OSError:
            chunk = b""
        for line in chunk.decode(errors="replace").splitlines():
            out.write(f"[{name:<{width}}] {line}\n")
        out.flush()
        if stop.is_set() and not chunk:
            return
        time.sleep(0.1)


def graph_up(profile: str, library: str | None = None, duration: float | None = None, out=sys.stdout,
             realtime_priority: int = 0, log_root: str | Path = Path("runs") / "graph") -> dict:
    """Run the graph of ``profile`` until Ctrl-C, a node dies, or ``duration`` seconds pass.

    Every node's log goes to ``log_root/<YYYYmmdd-HHMMSS>/<node>.log``.
    """
    from peghole_sim_bridge.ros_processes import clean_fastdds_shm, lease_domain_id, start_node

    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose from {', '.join(PROFILES)}")
    if isinstance(realtime_priority, bool) or not isinstance(realtime_priority, int) \
            or not 0 <= realtime_priority <= 99:
        raise ValueError(f"realtime_priority must be an int within 0-99 (0: normal scheduling), "
                         f"got {realtime_priority!r}")
    if library is not None and not Path(library).is_dir():
        raise FileNotFoundError(f"library not found: {library}")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    lease = None
    if profile == "sim":
        lease = lease_domain_id(os.environ.get("PEGHOLE_GRAPH_DOMAINS", "57-59"))
        domain = lease.domain_id
    else:
        domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    log_dir = Path(log_root) / time.strftime("%Y%m%d-%H%M%S")
    nodes, followers, stop_logs = [], [], threading.Event()
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    died = None
    try:
        out.write(f"peghole graph up --profile {profile}: ROS_DOMAIN_ID={domain}, loopback only, logs in {log_dir}/\n")
        for name, exe, params in PROFILES[profile]:
            if exe == "classifier" and library is None:
                out.write(f"[{name:<12}] not started: give --library LIB to classify\n")
                continue
            if exe == "skill_executor" and (library is None or not (Path(library) / "library.json").exists()):
                out.write(f"[{name:<12}] not started: give --library LIB (a skill library) to execute skills\n")
                continue
            extra = {"library": str(Path(library).resolve())} if exe in ("classifier", "skill_executor") else {}
            if realtime_priority:
                extra["realtime_priority"] = realtime_priority
            node = start_node(name, exe, domain, log_dir, params_file=params, parameters=extra or None,
                              max_lifetime_s=7 * 24 * 3600.0)
            nodes.append(node)
            t = threading.Thread(target=_follow, args=(name, node.log_path, stop_logs, out), daemon=True)
            t.start()
            followers.append(t)
        if not nodes:
            raise ValueError(f"profile {profile!r} has nothing to start without --library")
        t_end = None if duration is None else time.monotonic() + duration
        while not stop.is_set():
            dead = [n for n in nodes if not n.alive()]
            if dead:
                died = dead[0].name
                break
            if t_end is not None and time.monotonic() > t_end:
                break
            stop.wait(0.2)
    finally:
        codes = {}
        for node in reversed(nodes):  # consumers first, the bridge last
            codes[node.name] = node.stop()
        stop_logs.set()
        for t in followers:
            t.join(2.0)
        for s, h in previous.items():
            signal.signal(s, h)
        if lease is not None:
            lease.release()
            clean_fastdds_shm()
    summary = {"profile": profile, "ros_domain_id": domain, "realtime_priority": realtime_priority,
               "nodes": [n.name for n in nodes],
               "exit_codes": codes, "died": died, "logs": str(log_dir), "ok": died is None}
    out.write(f"graph down: {', '.join(f'{k} exit {v}' for k, v in codes.items())}"
              + (f"; {died} died first" if died else "") + "\n")
    return summary
