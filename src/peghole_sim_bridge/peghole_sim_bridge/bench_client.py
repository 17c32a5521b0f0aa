"""The subscriber/commander side of ``peghole bench bridge``, run as its own process.

``python -m peghole_sim_bridge.bench_client --duration 10`` (on the bridge's ROS_DOMAIN_ID)
streams position commands at 500 Hz to the bridge from a thread that sleeps to absolute
deadlines, records every /joint_states and wrench message with its receive time, and prints one
line ``BENCH_RESULT {json}`` with the figures (see :func:`analyse` and
:mod:`peghole_sim_bridge.bench_bridge` for their definitions).

The commanded setpoint holds the arm where it starts, except wrist_3, which steps by
``STEP_RAD`` every ``FLIP_PERIOD_S`` (alternately up and down). Each step is a distinctive command
whose effect is measurable in the joint states: the servo accelerates the joint in the step's
direction on the first physics step that applies it.
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from peghole_sim_bridge.ros_processes import apply_realtime_priority

COMMAND_RATE_HZ = 500.0
NOMINAL_STATE_HZ = 500.0
#: Size of the distinctive setpoint step on wrist_3 (rad): far below the command guard's
#: max step, large enough that the joint's speed after one 1 ms physics step is unmistakable.
STEP_RAD = 0.002
#: Time between steps (s): the servo settles (critically damped) well before the next one.
FLIP_PERIOD_S = 0.05
#: Joint speed (rad/s) in the step's direction that counts as "the arm responds": the wrist
#: reaches about 1 rad/s one physics step after a 2 mrad step and is still (< 1e-6) when settled.
RESPONSE_SPEED_RAD_S = 0.02
WRIST_3 = 5

LATENCY_DEFINITION = (
    "command_to_state latency: from publishing a command whose wrist_3 setpoint steps by "
    f"{STEP_RAD} rad (a distinctive value, every {FLIP_PERIOD_S} s) until this subscriber receives the "
    f"first /joint_states message in which wrist_3 moves in the step's direction faster than {RESPONSE_SPEED_RAD_S} "
    "rad/s, i.e. the physics has applied the command. It includes both DDS hops, the bridge's executor wake-up, "
    "the wait for the next 1 kHz physics step and for the next 500 Hz publish step. Clocks: one host, "
    "time.time_ns on both sides."
)


@dataclass
class Recording:
    """Everything the client saw and sent (nanosecond wall-clock times)."""

    js_receive: list = field(default_factory=list)
    js_stamp: list = field(default_factory=list)
    js_wrist3_velocity: list = field(default_factory=list)
    wrench_receive: list = field(default_factory=list)
    wrench_stamp: list = field(default_factory=list)
    command_publish: list = field(default_factory=list)
    steps: list = field(default_factory=list)  # (publish_ns, direction)


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _dropped(stamps: np.ndarray, period_ns: float) -> int:
    """Messages missing from a stamp sequence that should be ``period_ns`` apart."""
    if stamps.size < 2:
        return 0
    gaps = np.diff(np.sort(stamps))
    return int(np.sum(np.maximum(np.round(gaps / period_ns) - 1, 0)))


def analyse(rec: Recording, window_start_ns: int, window_end_ns: int) -> dict:
    """Rates, drops and latencies over the measurement window (receive times within it)."""
    span_s = (window_end_ns - window_start_ns) * 1e-9
    js_rx, js_st = np.array(rec.js_receive), np.array(rec.js_stamp)
    w_rx, w_st = np.array(rec.wrench_receive), np.array(rec.wrench_stamp)
    js_in = (js_rx >= window_start_ns) & (js_rx < window_end_ns)
    w_in = (w_rx >= window_start_ns) & (w_rx < window_end_ns)
    period_ns = 1e9 / NOMINAL_STATE_HZ
    velocity = np.array(rec.js_wrist3_velocity)
    latencies = []
    unanswered = 0
    for publish_ns, direction in rec.steps:
        if not window_start_ns <= publish_ns < window_end_ns:
            continue
        after = np.flatnonzero((js_rx > publish_ns) & (js_st > publish_ns)
                               & (direction * velocity > RESPONSE_SPEED_RAD_S))
        # Only a response before the next step belongs to this step.
        if after.size and js_rx[after[0]] - publish_ns < FLIP_PERIOD_S * 1e9:
            latencies.append((js_rx[after[0]] - publish_ns) * 1e-6)
        else:
            unanswered += 1
    cmd = np.array(rec.command_publish)
    cmd_in = cmd[(cmd >= window_start_ns) & (cmd < window_end_ns)]
    jitter = np.abs(np.diff(cmd_in) - 1e9 / COMMAND_RATE_HZ) * 1e-6 if cmd_in.size > 2 else np.zeros(1)
    age = (js_rx[js_in] - js_st[js_in]) * 1e-6
    lat = np.array(latencies) if latencies else np.array([np.nan])
    return {
        "joint_states_hz": round(float(js_in.sum() / span_s), 2),
        "wrench_hz": round(float(w_in.sum() / span_s), 2),
        "command_hz": round(float(cmd_in.size / span_s), 2),
        "command_to_state_latency_ms_p50": round(float(np.percentile(lat, 50)), 3),
        "command_to_state_latency_ms_p99": round(float(np.percentile(lat, 99)), 3),
        "command_to_state_latency_ms_max": round(float(np.max(lat)), 3),
        "latency_samples": len(latencies),
        "latency_steps_without_response": unanswered,
        "joint_state_age_ms_p50": round(float(np.percentile(age, 50)), 3) if age.size else None,
        "joint_state_age_ms_p99": round(float(np.percentile(age, 99)), 3) if age.size else None,
        "command_period_jitter_ms_p99": round(float(np.percentile(jitter, 99)), 3),
        "dropped_joint_states": _dropped(js_st[js_in], period_ns),
        "dropped_wrench": _dropped(w_st[w_in], period_ns),
        "commands_sent": int(cmd_in.size),
        "duration_s": round(span_s, 3),
        "nominal_hz": int(NOMINAL_STATE_HZ),
        "latency_definition": LATENCY_DEFINITION,
    }


def run(duration_s: float, warmup_s: float, discovery_timeout_s: float, realtime_priority: int = 0) -> dict:
    """Connect to the bridge, stream and record for ``warmup_s + duration_s``, analyse."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = rclpy.create_node("bench_bridge_client")
    rec = Recording()
    latest = {"q": None, "diag": None}

    recording = threading.Lock()  # the callbacks append while the main thread analyses

    def on_joint_state(msg):
        now = time.time_ns()
        with recording:
            rec.js_receive.append(now)
            rec.js_stamp.append(_stamp(msg))
            rec.js_wrist3_velocity.append(msg.velocity[WRIST_3])
        latest["q"] = msg.position

    def on_wrench(msg):
        now = time.time_ns()
        with recording:
            rec.wrench_receive.append(now)
            rec.wrench_stamp.append(_stamp(msg))

    def on_diag(msg):
        latest["diag"] = {kv.key: kv.value for kv in msg.status[0].values}

    node.create_subscription(JointState, "/joint_states", on_joint_state, 1000)
    node.create_subscription(WrenchStamped, "/force_torque_sensor_broadcaster/wrench", on_wrench, 1000)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    pub = node.create_publisher(Float64MultiArray, "/forward_position_controller/commands", 100)
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin():
        try:
            executor.spin()
        except ExternalShutdownException:
            pass

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    realtime_note = apply_realtime_priority(realtime_priority) if realtime_priority > 0 else ""
    try:
        deadline = time.monotonic() + discovery_timeout_s
        while (pub.get_subscription_count() < 1 or latest["q"] is None or latest["diag"] is None):
            if time.monotonic() > deadline:
                raise TimeoutError(f"bridge not matched within {discovery_timeout_s:g} s")
            time.sleep(0.02)
        accepted_before = int(latest["diag"]["commands_accepted"])
        hold = np.array(latest["q"], dtype=float)
        period_ns = int(1e9 / COMMAND_RATE_HZ)
        flip_every = int(round(FLIP_PERIOD_S * COMMAND_RATE_HZ))
        n_total = int((warmup_s + duration_s) * COMMAND_RATE_HZ)
        start_ns = time.monotonic_ns() + period_ns
        wall_start = time.time_ns()
        offset = 0.0
        for k in range(n_total):
            delay = start_ns + k * period_ns - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay * 1e-9)
            stepping = k > 0 and k % flip_every == 0
            if stepping:
                offset = STEP_RAD if offset == 0.0 else 0.0
            q = hold.copy()
            q[WRIST_3] += offset
            msg = Float64MultiArray(data=q.tolist())
            t_pub = time.time_ns()
            pub.publish(msg)
            rec.command_publish.append(t_pub)
            if stepping:
                rec.steps.append((t_pub, 1.0 if offset > 0 else -1.0))
        window_start = wall_start + int(warmup_s * 1e9)
        window_end = time.time_ns()
        # Let the last states arrive and a diagnostics message report the counters.
        settle = time.monotonic() + 2.0
        diag_seen = latest["diag"]
        while time.monotonic() < settle and latest["diag"] is diag_seen:
            time.sleep(0.05)
        with recording:
            frozen = Recording(*(list(getattr(rec, f)) for f in Recording.__dataclass_fields__))
        result = analyse(frozen, window_start, window_end)
        diag = latest["diag"] or {}
        result["bridge_commands_accepted"] = int(diag.get("commands_accepted", 0)) - accepted_before
        result["bridge_commands_rejected"] = int(diag.get("commands_rejected", 0))
        result["bridge_overruns"] = int(diag.get("overruns", 0))
        result["bridge_max_lag_ms"] = float(diag.get("max_lag_ms", 0.0))
        result["commands_sent_total"] = len(rec.command_publish)
        result["client_realtime_priority"] = 0 if realtime_note else int(realtime_priority)
        if realtime_note:
            result["client_realtime_note"] = realtime_note
        result["dropped_commands"] = max(0, len(rec.command_publish) - result["bridge_commands_accepted"])
        return result
    finally:
        rclpy.try_shutdown()
        spinner.join(5.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="client side of `peghole bench bridge`")
    parser.add_argument("--duration", type=float, default=10.0, help="measured seconds")
    parser.add_argument("--warmup", type=float, default=1.0, help="seconds streamed before measuring")
    parser.add_argument("--discovery-timeout", type=float, default=15.0)
    parser.add_argument("--realtime-priority", type=int, default=0, help="SCHED_FIFO priority (0: normal)")
    args = parser.parse_args(argv)
    if args.duration <= 0:
        raise SystemExit(f"--duration must be positive, got {args.duration}")
    result = run(args.duration, args.warmup, args.discovery_timeout, args.realtime_priority)
    print("BENCH_RESULT " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
