"""``peghole bench bridge``: rates and command-to-state latency of the sim bridge over real topics.

Two processes, as on a real cell: the bridge node (``sim_bridge`` with config/sim_bridge.yaml,
camera on) and a client process (:mod:`peghole_sim_bridge.bench_client`) that streams position
commands at 500 Hz and subscribes to the joint states and the wrench. Both run on loopback only,
on one leased ROS_DOMAIN_ID, and are torn down by PID.
"""
from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

from peghole_sim_bridge.ros_processes import (
    CONFIG_DIR,
    NodeProcess,
    clean_fastdds_shm,
    lease_domain_id,
    ros_environment,
    start_node,
)

RESULT_PREFIX = "BENCH_RESULT "


def bench_bridge(duration: float = 10.0, domain_id: int | None = None, realtime_priority: int = 10) -> dict:
    """Measure the bridge's publishing rates and command-to-state latency.

    Parameters
    ----------
    duration : float
        Measured seconds (after a 1 s warm-up of the command stream), > 0.
    domain_id : int, optional
        ROS_DOMAIN_ID to run on; by default a free one is leased (lock file under /tmp).
    realtime_priority : int
        SCHED_FIFO priority of both processes' threads (as the UR driver's control thread runs
        on a real robot PC); 0 measures with normal scheduling. Where the kernel refuses it,
        both run normally and the result says so (``realtime_priority_effective``).

    Returns
    -------
    dict
        ``joint_states_hz``, ``wrench_hz``: messages received per second by the client (nominal
        500); ``command_to_state_latency_ms_p50`` / ``_p99`` / ``_max``: see
        ``latency_definition`` in the result (publish of a distinctive command until receipt of
        the first joint state that shows the physics applying it); ``dropped``: joint states plus
        wrench messages missing from the received stamp sequences (stamps are the physics
        step times, exactly 2 ms apart) plus commands the bridge did not accept;
        ``dropped_detail``; ``joint_state_age_ms_p50/p99`` (receipt minus stamp);
        ``command_period_jitter_ms_p99``; the bridge's own ``bridge_overruns`` and
        ``bridge_max_lag_ms``; ``goals`` with pass/fail per goal; ``duration_s``;
        ``nominal_hz`` (500); ``ok`` (all goals met).

    Raises
    ------
    ValueError
        When ``duration`` is not positive.
    RuntimeError
        When a process fails or the client prints no result (its log tail is included).
    """
    if not duration > 0:
        raise ValueError(f"duration must be positive, got {duration!r}")
    lease = None
    if domain_id is None:
        lease = lease_domain_id()
        domain_id = lease.domain_id
    log_dir = Path(tempfile.mkdtemp(prefix="peghole-bench-bridge-"))
    bridge: NodeProcess | None = None
    client: NodeProcess | None = None
    try:
        bridge = start_node("sim_bridge", "sim_bridge", domain_id, log_dir, CONFIG_DIR / "sim_bridge.yaml",
                            parameters={"realtime_priority": int(realtime_priority)},
                            max_lifetime_s=duration + 300.0)
        argv = [sys.executable, "-m", "peghole_sim_bridge.bench_client", "--duration", f"{duration:g}",
                "--realtime-priority", str(int(realtime_priority))]
        client = NodeProcess("bench_client", argv, ros_environment(domain_id, log_dir / "ros"),
                             log_dir / "bench_client.log", max_lifetime_s=duration + 60.0)
        client.popen.wait(timeout=duration + 45.0)
        text = client.log_text()
        lines = [line for line in text.splitlines() if line.startswith(RESULT_PREFIX)]
        if client.popen.returncode != 0 or not lines:
            raise RuntimeError(
                f"bench client failed (exit {client.popen.returncode}):\n{text[-3000:]}\n"
                f"--- bridge log ---\n{bridge.log_text()[-3000:]}"
            )
        result = json.loads(lines[-1][len(RESULT_PREFIX):])
        bridge_refused = "SCHED_FIFO not permitted" in bridge.log_text()
        result["realtime_priority"] = int(realtime_priority)
        result["realtime_priority_effective"] = (
            0 if bridge_refused or result.get("client_realtime_priority", 0) == 0 else int(realtime_priority))
    finally:
        for proc in (client, bridge):
            if proc is not None:
                proc.stop()
        if lease is not None:
            lease.release()
        clean_fastdds_shm()
    result = _with_goals(result, domain_id, log_dir)
    if result["ok"]:
        shutil.rmtree(log_dir, ignore_errors=True)  # logs are kept only when a goal is missed
        result["logs"] = ""
    return result


def _with_goals(result: dict, domain_id: int, log_dir: Path) -> dict:
    nominal = float(result["nominal_hz"])
    dropped_detail = {
        "joint_states": result.pop("dropped_joint_states"),
        "wrench": result.pop("dropped_wrench"),
        "commands": result.pop("dropped_commands"),
    }
    goals = {
        "joint_states_hz_within_2_percent": abs(result["joint_states_hz"] - nominal) <= 0.02 * nominal,
        "wrench_hz_within_2_percent": abs(result["wrench_hz"] - nominal) <= 0.02 * nominal,
        "latency_p99_below_5_ms": result["command_to_state_latency_ms_p99"] < 5.0,
    }
    ordered = {
        "joint_states_hz": result.pop("joint_states_hz"),
        "wrench_hz": result.pop("wrench_hz"),
        "command_to_state_latency_ms_p50": result.pop("command_to_state_latency_ms_p50"),
        "command_to_state_latency_ms_p99": result.pop("command_to_state_latency_ms_p99"),
        "dropped": sum(dropped_detail.values()),
        "dropped_detail": dropped_detail,
        "duration_s": result.pop("duration_s"),
        "nominal_hz": result.pop("nominal_hz"),
    }
    ordered.update(result)
    ordered.update(goals=goals, ok=all(goals.values()), domain_id=domain_id, logs=str(log_dir))
    return ordered


if __name__ == "__main__":
    print(json.dumps(bench_bridge(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0), indent=1))
