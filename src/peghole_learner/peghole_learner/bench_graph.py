"""``peghole bench graph``: figures of the live node graph (sim profile) while it executes skills.

Processes, as ``peghole graph up --profile sim`` starts them (parameter files from config/), on
one leased ROS_DOMAIN_ID, loopback only: the sim bridge, the classifier and the skill executor
(both on the given skill library), plus a client process (``python -m
peghole_learner.bench_graph --client``) that resets episodes staged from the four directions
and sends ExecuteSkill goals back to back for ``duration`` seconds while it records:

- every /peghole/classification message with its middleware receive time: the latency
  ``wrench_to_classification_ms`` = receipt minus header.stamp (the stamp of the newest wrench
  sample in the scored window, i.e. when the sensor measured it) and ``classification_hz``;
- every /forward_position_controller/commands message with its source timestamp (when the
  skill executor published it), taken straight from the rcl queue on a thread of its own (no
  executor overhead): ``setpoint_hz`` and ``setpoint_jitter_ms_p99`` (|interval - 2 ms|, over the
  intervals inside goals; the stream is silent between goals by design);
- the nodes' /diagnostics counters: setpoints the executor published against commands the
  bridge accepted, wrench samples the bridge produced against those the classifier took.

The launcher samples /proc/<pid> of every node (CPU time and RSS) during the client's window.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

RESULT_PREFIX = "BENCH_GRAPH_RESULT "
DIRECTIONS_DEG = (30.0, 120.0, 210.0, 300.0)
COMMAND_PERIOD_S = 0.002
NODES = (("sim_bridge", "sim_bridge", "sim_bridge.yaml"), ("classifier", "classifier", "classifier.yaml"),
         ("skill_executor", "skill_executor", "skill_executor.yaml"))


# ---------------------------------------------------------------------------- /proc sampling
def _proc_members(pgid: int) -> list[int]:
    from peghole_sim_bridge.ros_processes import _process_group_members

    return _process_group_members(pgid)


def _proc_sample(pgid: int) -> tuple[float, float]:
    """(CPU seconds, RSS MB) summed over the process group (the node under `timeout`)."""
    import os

    ticks, rss_kb = 0, 0
    for pid in _proc_members(pgid):
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            ticks += int(fields[11]) + int(fields[12])
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    rss_kb += int(line.split()[1])
        except (OSError, IndexError, ValueError):
            continue
    return ticks / os.sysconf("SC_CLK_TCK"), rss_kb / 1024.0


class _ProcSampler:
    def __init__(self, processes: dict, period_s: float = 0.5):
        self.processes = processes
        self.samples: dict[str, list] = {name: [] for name in processes}
        self._stop = threading.Event()
        self._period = period_s
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            now = time.time()
            for name, proc in self.processes.items():
                cpu, rss = _proc_sample(proc.pid)
                self.samples[name].append((now, cpu, rss))
            self._stop.wait(self._period)

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(5.0)

    def figures(self, t0: float, t1: float) -> dict:
        out = {}
        for name, rows in self.samples.items():
            inside = [r for r in rows if t0 <= r[0] <= t1]
            if len(inside) < 2:
                out[name] = {"cpu_percent": None, "rss_mb": None}
                continue
            dt = inside[-1][0] - inside[0][0]
            out[name] = {"cpu_percent": round(100.0 * (inside[-1][1] - inside[0][1]) / dt, 1),
                         "rss_mb": round(max(r[2] for r in inside), 1)}
        return out


# ---------------------------------------------------------------------------- the launcher
def bench_graph(library: str | Path, duration: float = 30.0, skill_id: str = "auto",
                realtime_priority: int = 10, domain_id: int | None = None) -> dict:
    """Run the sim graph with ``library``, execute goals for ``duration`` s, return the figures.

    Parameters
    ----------
    library : path
        A skill library (library.json, with HMMs for the classifier).
    duration : float
        Seconds of goals measured (the last goal started may run past it), > 0.
    skill_id : str
        Goal sent each time: "auto" (default), "pair:<tag>" or a skill id; "pair:auto" sends
        pair:<tag> of the direction staged.
    realtime_priority : int
        SCHED_FIFO priority of the bridge's and the skill executor's threads, as on a real-time
        robot PC (default 10, as ``peghole bench bridge``); 0: normal scheduling, as config/
        sets them. Measured on this shared 2-core machine with 0: the bridge falls up to 90 ms
        behind real time now and then, and the executor's 50 ms input timeouts stop goals.
    domain_id : int, optional
        ROS_DOMAIN_ID; by default one is leased.

    Returns
    -------
    dict
        ``wrench_to_classification_ms_p50`` / ``_p99``, ``classification_hz``, ``setpoint_hz``,
        ``setpoint_jitter_ms_p99``, ``dropped`` (with ``dropped_detail``), ``nodes`` (per node
        ``cpu_percent``, ``rss_mb``), ``goals`` (results of the goals run), ``targets`` (the
        issue's goals, pass/fail), ``ok``, ``definitions``, ``duration_s``, ``logs``.
    """
    from peghole_sim_bridge.ros_processes import (
        CONFIG_DIR,
        NodeProcess,
        clean_fastdds_shm,
        lease_domain_id,
        ros_environment,
        start_node,
    )

    library = Path(library).resolve()
    if not (library / "library.json").exists():
        raise FileNotFoundError(f"not a skill library (no library.json): {library}")
    if not duration > 0:
        raise ValueError(f"duration must be positive, got {duration!r}")
    lease = None
    if domain_id is None:
        lease = lease_domain_id()
        domain_id = lease.domain_id
    log_dir = Path(tempfile.mkdtemp(prefix="peghole-bench-graph-"))
    procs: dict = {}
    client = None
    sampler = None
    try:
        for name, exe, params in NODES:
            parameters = {}
            if name != "sim_bridge":
                parameters["library"] = str(library)
            if realtime_priority:
                parameters["realtime_priority"] = int(realtime_priority)
            procs[name] = start_node(name, exe, domain_id, log_dir, CONFIG_DIR / params, parameters=parameters,
                                     max_lifetime_s=duration + 300.0)
        sampler = _ProcSampler(procs)
        sampler.start()
        argv = [sys.executable, "-m", "peghole_learner.bench_graph", "--client", "--duration", f"{duration:g}",
                "--skill-id", skill_id, "--realtime-priority", str(int(realtime_priority))]
        client = NodeProcess("bench_client", argv, ros_environment(domain_id, log_dir / "ros"),
                             log_dir / "bench_client.log", max_lifetime_s=duration + 240.0)
        client.popen.wait(timeout=duration + 200.0)
        text = client.log_text()
        lines = [line for line in text.splitlines() if line.startswith(RESULT_PREFIX)]
        if client.popen.returncode != 0 or not lines:
            logs = "\n".join(f"--- {n} ---\n{p.log_text()[-2000:]}" for n, p in procs.items())
            raise RuntimeError(f"bench client failed (exit {client.popen.returncode}):\n{text[-3000:]}\n{logs}")
        result = json.loads(lines[-1][len(RESULT_PREFIX):])
        t0, t1 = result.pop("window_wall")
        sampler.stop()
        result["nodes"] = sampler.figures(t0, t1)
    finally:
        if sampler is not None:
            sampler.stop()
        for proc in [client, *reversed(list(procs.values()))]:
            if proc is not None:
                proc.stop()
        if lease is not None:
            lease.release()
        clean_fastdds_shm()
    targets = {
        "wrench_to_classification_p99_below_5_ms": (result["wrench_to_classification_ms_p99"] or math.inf) < 5.0,
        "classification_hz_within_1_percent_of_50": abs(result["classification_hz"] - 50.0) <= 0.5,
        "setpoint_hz_within_1_percent_of_500": abs(result["setpoint_hz"] - 500.0) <= 5.0,
        "setpoint_jitter_p99_below_2_ms": (result["setpoint_jitter_ms_p99"] or math.inf) < 2.0,
        "no_dropped_messages": result["dropped"] == 0,
    }
    result.update(targets=targets, ok=all(targets.values()), realtime_priority=int(realtime_priority),
                  domain_id=domain_id, logs="" if all(targets.values()) else str(log_dir))
    if result["ok"]:
        shutil.rmtree(log_dir, ignore_errors=True)
    return result


# ---------------------------------------------------------------------------- the client
def _prioritise_middleware_threads(priority: int) -> list[str]:
    """SCHED_FIFO ``priority`` for this process's Fast DDS threads (names ``dds.*``); their names
    ([] without CAP_SYS_NICE: measured at normal priority)."""
    from peghole_dmp.command_stream import apply_realtime_priority, thread_name

    if apply_realtime_priority(priority, name_prefix="dds."):
        return []
    names = []
    for tid in os.listdir("/proc/self/task"):
        try:
            names.append(thread_name(int(tid)))
        except OSError:
            continue  # ended meanwhile
    return sorted(n for n in names if n.startswith("dds."))


def _diag_values(msg, prefix: str) -> dict | None:
    for status in msg.status:
        if status.name.startswith(prefix):
            return {kv.key: kv.value for kv in status.values}
    return None


def run_client(duration: float, skill_id: str = "auto", discovery_timeout: float = 20.0,
               realtime_priority: int = 0) -> dict:
    """The client side (run in its own process on the graph's domain): goals + recording.

    With ``realtime_priority``, the middleware's receive threads (``dds.*``, which take the
    receive timestamps) run under SCHED_FIFO as the nodes' threads do, so that the latency is
    the one a real-time consumer of the classifications (the skill executor) sees, not this
    process's wait for a core the nodes keep busy; its Python threads stay normal.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.action import ActionClient
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from geometry_msgs.msg import WrenchStamped
    from std_msgs.msg import Float64MultiArray

    from peghole_dmp.direct_intake import DirectIntake
    from peghole_learner.graph_rollout import in_executor
    from peghole_learner.recorder import WRENCH_TOPIC
    from peghole_learner.stream_settle import SETTLE_TIMEOUT_S, SETTLE_WINDOW_S, StreamSettle

    from peghole_interfaces.action import ExecuteSkill
    from peghole_interfaces.msg import Classification
    from peghole_interfaces.srv import ResetEpisode

    rclpy.init()
    node = rclpy.create_node("bench_graph_client")
    lock = threading.Lock()
    classifications: list = []  # (stamp ns, received ns, publication seq)
    commands: list = []  # (source ns, received ns, publication seq)
    diag: dict = {}

    def on_classification(msg, info):
        received = info["received_timestamp"] if isinstance(info, dict) else info.received_timestamp
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with lock:
            classifications.append((stamp, received, None))

    def on_diag(msg):
        for prefix in ("skill_executor", "sim_bridge", "classifier"):
            values = _diag_values(msg, prefix)
            if values is not None:
                values["_stamp_s"] = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                diag[prefix] = values

    node.create_subscription(Classification, "/peghole/classification", on_classification, 200)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)

    def on_command(_serialized, info):
        with lock:
            commands.append((info["source_timestamp"], info["received_timestamp"],
                             info.get("publication_sequence_number")))

    # The commands' infos (source times, sequence numbers) at 500 Hz, taken raw on a thread of
    # their own: the executor's dispatch would cost this client a third of a core.
    command_intake = DirectIntake(node, Float64MultiArray, "/forward_position_controller/commands",
                                  QoSProfile(depth=1000), on_command, poll_s=0.05, name="commands", raw=True)
    reset = node.create_client(ResetEpisode, "/peghole/reset_episode")
    action = ActionClient(node, ExecuteSkill, "/peghole/execute_skill")
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin():
        try:
            executor.spin()
        except ExternalShutdownException:
            pass

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    command_intake.start()
    receive_threads = _prioritise_middleware_threads(realtime_priority) if realtime_priority > 0 else []

    def wait_future(future, timeout):
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            raise TimeoutError("no answer")
        return future.result()

    try:
        if not reset.wait_for_service(timeout_sec=discovery_timeout) or not action.wait_for_server(
                timeout_sec=discovery_timeout):
            raise TimeoutError("reset service or execute_skill action not available")
        deadline = time.monotonic() + discovery_timeout
        while not all(k in diag for k in ("skill_executor", "sim_bridge", "classifier")) or command_intake.subscription.get_publisher_count() < 1:
            if time.monotonic() > deadline:
                raise TimeoutError(f"nodes not all seen within {discovery_timeout:g} s (diagnostics from {sorted(diag)})")
            time.sleep(0.05)
        # The first goal waits for the freshly started graph to settle (see stream_settle); the
        # wait also lets every node's diagnostics refresh after discovery. The wrench is watched
        # only until then (its 500 Hz callbacks would cost this client CPU during the goals).
        settle = StreamSettle()
        watch = node.create_subscription(WrenchStamped, WRENCH_TOPIC, lambda _msg: settle.arrived(), 100)
        settle.wait(SETTLE_WINDOW_S, SETTLE_TIMEOUT_S)
        # Destroyed on the spinning thread: from this one it races the executor's wait set, and
        # rclpy's InvalidHandle kills the spin thread (tests/rosharness.py stop_collecting).
        wait_future(executor.create_task(lambda: node.destroy_subscription(watch)), 10.0)
        before = {k: dict(v) for k, v in diag.items()}
        t_start, wall_start = time.monotonic(), time.time()
        goals = []
        k = 0
        while time.monotonic() - t_start < duration:
            direction = DIRECTIONS_DEG[k % len(DIRECTIONS_DEG)]
            request = ResetEpisode.Request(shape="rect", seed=100 + k, use_start_offset=True,
                                           start_azimuth=math.radians(direction), start_radius=0.0075)
            # Requests are sent from the executor's thread (ros2/rclpy#1123: a response handled
            # between sending and registering the future is lost).
            wait_future(in_executor(executor, lambda: reset.call_async(request)), 10.0)
            goal_id = f"pair:d{int(direction):03d}" if skill_id == "pair:auto" else skill_id
            goal = ExecuteSkill.Goal(skill_id=goal_id)
            handle = wait_future(in_executor(executor, lambda: action.send_goal_async(goal)), 10.0)
            if not handle.accepted:
                raise RuntimeError(f"goal {goal_id!r} rejected")
            outcome = wait_future(in_executor(executor, handle.get_result_async), 120.0)
            goals.append({"goal": goal_id, "direction_deg": direction, "success": bool(outcome.result.success),
                          "steps": int(outcome.result.steps), "reason": outcome.result.reason,
                          "chosen_skill": outcome.result.chosen_skill})
            k += 1
        wall_end = time.time()
        time.sleep(1.5)  # the last messages and a fresh diagnostics message from every node
        after = {k: dict(v) for k, v in diag.items()}
        with lock:
            cls = list(classifications)
            cmd = list(commands)
    finally:
        command_intake.stop(2.0)
        rclpy.try_shutdown()
        spinner.join(5.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()

    w0, w1 = int(wall_start * 1e9), int(wall_end * 1e9)
    cls = [c for c in cls if w0 <= c[1] <= w1]
    latency = np.array([(r - s) * 1e-6 for s, r, _ in cls])
    stamps = np.array([s for s, _, _ in cls], dtype=float)
    cls_hz = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9) if len(stamps) > 1 else 0.0
    src = np.array(sorted(c[0] for c in cmd if w0 <= c[0] <= w1 + 200_000_000), dtype=float)
    intervals = np.diff(src) * 1e-9 if len(src) > 1 else np.zeros(0)
    inside = intervals[intervals < 0.05]  # between goals the stream is silent
    setpoint_hz = 1.0 / inside.mean() if len(inside) else 0.0
    jitter = np.abs(inside - COMMAND_PERIOD_S) * 1e3

    def delta(node_name, key):
        try:
            return int(after[node_name][key]) - int(before[node_name][key])
        except (KeyError, ValueError):
            return None

    published = delta("skill_executor", "setpoints")
    accepted = delta("sim_bridge", "commands_accepted")
    rejected = delta("sim_bridge", "commands_rejected") or 0
    samples = delta("classifier", "samples")
    try:
        span = float(after["classifier"]["_stamp_s"]) - float(before["classifier"]["_stamp_s"])
    except (KeyError, ValueError):
        span = None
    seqs = sorted(c[2] for c in cmd if c[2] is not None)
    client_missed = int(sum(max(0, b - a - 1) for a, b in zip(seqs, seqs[1:]))) if seqs else 0
    # Samples the bridge never published (its physics fell behind and skipped steps) are the
    # bridge's real-time miss (bridge_overruns), not messages lost on the way to the classifier.
    never_published = delta("sim_bridge", "skipped_wrench_samples") or 0
    detail = {
        "setpoints_not_accepted_by_bridge": None if published is None or accepted is None
        else max(0, published - accepted),
        "bridge_rejected_setpoints": rejected,
        # The bridge publishes the wrench at 500 Hz: the classifier's sample count against 500 Hz
        # over the interval between its two diagnostics messages (+-2 in flight at the ends),
        # less the samples the bridge skipped meanwhile.
        "wrench_samples_missed_by_classifier": None if span is None or samples is None
        else max(0, int(round(500.0 * span)) - never_published - samples - 2),
        "setpoints_missed_by_this_client": client_missed,
    }
    executor_diag = after.get("skill_executor", {})
    return {
        "wrench_to_classification_ms_p50": round(float(np.percentile(latency, 50)), 3) if len(latency) else None,
        "wrench_to_classification_ms_p99": round(float(np.percentile(latency, 99)), 3) if len(latency) else None,
        "classification_hz": round(float(cls_hz), 3),
        "setpoint_hz": round(float(setpoint_hz), 3),
        "setpoint_jitter_ms_p99": round(float(np.percentile(jitter, 99)), 3) if len(jitter) else None,
        "setpoint_jitter_ms_max": round(float(jitter.max()), 3) if len(jitter) else None,
        "dropped": int(sum(v for v in detail.values() if v)),
        "dropped_detail": detail,
        "executor_reported": {k: executor_diag.get(k) for k in (
            "stream_rate_hz", "stream_jitter_ms_p99", "stream_jitter_ms_max", "stream_tick_ms_p99",
            "stream_overruns", "stream_skipped_deadlines", "stream_stalls", "stream_busy_stalls",
            "stream_urgent_ticks")},
        "bridge_overruns": delta("sim_bridge", "overruns"),
        "bridge_skipped_wrench_samples": never_published,
        "goals": goals,
        "insertions": f"{sum(g['success'] for g in goals)}/{len(goals)}",
        "duration_s": round(wall_end - wall_start, 2),
        "window_wall": [wall_start, wall_end],
        "client_receive_threads_fifo": receive_threads,
        "definitions": {
            "wrench_to_classification_ms": "middleware receive time of a Classification at this client minus its "
                                           "header.stamp (stamp of the newest wrench sample in the scored window); "
                                           + ("the client's receive threads (client_receive_threads_fifo) run at the "
                                              "nodes' SCHED_FIFO priority, as a real-time consumer's would"
                                              if receive_threads else "the client's threads run at normal priority"),
            "setpoint_hz": "1 / mean interval between consecutive command source timestamps inside goals",
            "setpoint_jitter_ms": "|interval - 2 ms| between consecutive command source timestamps inside goals",
            "dropped": "setpoints the executor published that the bridge did not accept (counters, exact: the "
                       "stream is silent before and after) + wrench samples the classifier did not take (its "
                       "sample counter against 500 Hz between two of its diagnostics stamps, +-2, less the samples the "
                       "bridge skipped publishing in a physics overrun: bridge_skipped_wrench_samples) + setpoints "
                       "this client missed (publication sequence gaps)",
        },
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="peghole bench graph (client side with --client)")
    parser.add_argument("--client", action="store_true", help="run the recording client (on the graph's domain)")
    parser.add_argument("--library", help="skill library (launcher)")
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--skill-id", default="auto")
    parser.add_argument("--realtime-priority", type=int, default=10)
    args = parser.parse_args(argv)
    if args.client:
        result = run_client(args.duration, args.skill_id, realtime_priority=args.realtime_priority)
        print(RESULT_PREFIX + json.dumps(result), flush=True)
        return 0
    if not args.library:
        parser.error("--library is required")
    print(json.dumps(bench_graph(args.library, args.duration, args.skill_id, args.realtime_priority), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
