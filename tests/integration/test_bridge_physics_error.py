"""The bridge's PhysicsError path over real topics: a bridge process running the real MuJoCo cell
with one injected fault (tests/integration/faulty_cell.py), since the real cell's own guards keep
it from failing on command."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from peghole_interfaces.srv import ResetEpisode  # noqa: E402

HERE = Path(__file__).resolve().parent


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _values(msg) -> dict:
    return {kv.key: kv.value for kv in msg.status[0].values}


def test_physics_error_stops_the_cell_loudly_until_a_reset(ros_graph):
    process = ros_graph.start(
        "sim_bridge", "sim_bridge", "sim_bridge.yaml",
        parameters={"cell_class": "faulty_cell:FaultyCell", "camera_enabled": False},
        extra_env={"PYTHONPATH": str(HERE)})
    c = ros_graph.client
    states = c.collect(JointState, "/joint_states", keep=3000)
    diagnostics = c.collect(DiagnosticArray, "/diagnostics", depth=10, keep=50)
    commands = c.publisher(Float64MultiArray, "/forward_position_controller/commands")
    reset = c.client(ResetEpisode, "/peghole/reset_episode", timeout=15.0)
    c.wait_for_subscribers(commands)
    c.wait_for_publishers(diagnostics)
    q0 = np.array(states.wait_for(timeout=10.0, what="first joint state").position)

    # Walk wrist_3 past the injected fault (0.05 rad) in steps the guard accepts.
    for k in range(1, 60):
        q = q0.copy()
        q[5] += 0.002 * k
        commands.publish(Float64MultiArray(data=q.tolist()))
        time.sleep(0.002)  # a 500 Hz command stream
    faulted = diagnostics.wait_for(lambda m: _values(m)["fault"] != "", timeout=5.0, what="a reported fault")
    assert faulted.status[0].level == faulted.status[0].ERROR
    assert "injected instability" in _values(faulted)["fault"]
    assert "PHYSICS ERROR" in process.log_text()

    # Stopped and held: states keep coming but do not change; commands are refused and counted.
    t0 = time.time_ns()
    commands.publish(Float64MultiArray(data=q0.tolist()))
    states.wait_for(lambda m: _stamp_ns(m) > t0 + 300_000_000, timeout=5.0, what="states while faulted")
    frozen = np.array([m.position for m in states.snapshot() if _stamp_ns(m) > t0])
    assert len(frozen) > 50 and np.ptp(frozen, axis=0).max() == 0.0
    diagnostics.wait_for(lambda m: _stamp_ns(m) > t0 and int(_values(m)["rejected_faulted"]) >= 1,
                         timeout=5.0, what="the refused command counted")

    # A reset clears the fault; the arm takes commands again.
    response = c.call(reset, ResetEpisode.Request(shape="rect", seed=3))
    assert response.success, response.message
    t1 = time.time_ns()
    cleared = diagnostics.wait_for(lambda m: _stamp_ns(m) > t1, timeout=5.0, what="diagnostics after reset")
    assert _values(cleared)["fault"] == "" and cleared.status[0].level == cleared.status[0].OK
    q1 = np.array(states.wait_for(lambda m: _stamp_ns(m) > t1, timeout=5.0).position)
    target = q1.copy()
    target[5] += 0.02
    t2 = time.time_ns()
    for _ in range(150):
        commands.publish(Float64MultiArray(data=target.tolist()))
        time.sleep(0.002)
    moved = states.wait_for(lambda m: _stamp_ns(m) > t2 + 250_000_000, timeout=5.0)
    assert moved.position[5] == pytest.approx(target[5], abs=2e-3)
