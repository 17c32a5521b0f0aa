"""Demonstration recording on the live node graph: real bridge and recorder processes.

1. The recorder node alone under the bridge's 500 Hz streams, markers from the test client:
   bag topics, rates, the publishers' offered QoS in the metadata, and a stop mid-demonstration
   leaving a readable bag marked incomplete.
2. ``peghole demos record`` end to end for one demonstration (rect, one direction): the
   command starts its own bridge and recorder on a leased test domain, runs the teaching
   stand-in in real time; the bag is checked and loaded back at 50 Hz.

Rates are checked within 4 % (the bridge itself drops physics steps when it falls behind real
time on a loaded machine; those show in its /diagnostics, not as recorder losses).
"""
from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from peghole_interfaces.msg import DemoMarker  # noqa: E402
from peghole_learner.demos import load_demonstration, load_demonstrations  # noqa: E402
from peghole_learner.recorder import inspect_bag  # noqa: E402

import rosharness  # noqa: E402

JOINT_STATES = "/joint_states"
WRENCH = "/force_torque_sensor_broadcaster/wrench"
TCP_POSE = "/tcp_pose_broadcaster/pose"
MARKER = "/peghole/demo_marker"
RATE_TOLERANCE = 0.04


def _marker(event: str, demo_id: str, **fields) -> DemoMarker:
    msg = DemoMarker(event=event, demo_id=demo_id, shape="rect", direction_deg=30.0, **fields)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
    return msg


def _wait_for_file(path: Path, timeout_s: float, proc) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert proc.alive(), f"demo_recorder died:\n{proc.log_text()[-2000:]}"
        assert time.monotonic() < deadline, f"{path} did not appear within {timeout_s} s:\n{proc.log_text()[-2000:]}"
        time.sleep(0.02)


def test_recorder_node_records_the_bridge_streams_at_their_rates(ros_graph, tmp_path):
    out = tmp_path / "bags"
    ros_graph.start("sim_bridge", "sim_bridge", "sim_bridge.yaml",
                    parameters={"camera_enabled": False, "realtime_priority": 10})
    recorder = ros_graph.start("demo_recorder", "demo_recorder", "recorder.yaml",
                               parameters={"output_dir": str(out), "realtime_priority": 10})
    client = ros_graph.client
    markers = client.publisher(DemoMarker, MARKER, depth=100)
    client.wait_for_subscribers(markers, timeout=15.0)
    for topic in (JOINT_STATES, WRENCH, TCP_POSE):
        client.wait_for_publishers(topic, timeout=15.0)
    rosharness._wait_until(lambda: client.node.count_subscribers(JOINT_STATES) >= 1
                           and client.node.count_subscribers(TCP_POSE) >= 1, 15.0, "the recorder's subscriptions")

    markers.publish(_marker("start", "rec_a", demo_index=0))
    _wait_for_file(out / "rec_a" / "rec_a.mcap", 10.0, recorder)
    time.sleep(1.5)  # a recording of known length: time is what is measured here, not a wait
    markers.publish(_marker("phase", "rec_a", phase="press", skill="hole_search"))
    time.sleep(1.5)
    markers.publish(_marker("end", "rec_a", success=True))
    _wait_for_file(out / "rec_a" / "metadata.yaml", 10.0, recorder)

    report = inspect_bag(out / "rec_a")
    assert report.version == 9 and report.storage == "mcap"
    assert set(report.topics) == {JOINT_STATES, WRENCH, TCP_POSE, MARKER}
    assert report.topics[MARKER].count == 3
    for topic, rate in ((JOINT_STATES, 500.0), (WRENCH, 500.0), (TCP_POSE, 100.0)):
        stats = report.topics[topic]
        assert stats.count > 2.5 * rate, f"{topic}: only {stats.count} messages in about 3 s"
        # The stream's rate outside its gaps: a stall of the machine (CI's measured 334 ms) is a
        # gap, bounded below, not a different rate; messages lost here and there would lower it ...
        assert abs(stats.stream_rate_hz / rate - 1.0) < RATE_TOLERANCE, f"{topic}: {stats.stream_rate_hz:.1f} Hz"
        assert stats.gap_s < 0.5, f"{topic}: {stats.gap_s:.3f} s missing of about 3 s"
        # ... and the recorder kept up with it: by the end it had not fallen behind the stamps. Not
        # the receive span against the stamp span: a backlog queued while the recorder opened its
        # file arrives in a burst (CI measured 158 ms: stamps over 3.116 s, received over 2.958 s),
        # and a stall of the machine delays messages without losing them; neither is falling behind.
        assert stats.lag_growth_s < 0.3, \
            f"{topic}: the recorder was {stats.lag_growth_s:.3f} s behind the stamps at the end"
    # The bag stores the QoS the bridge's publishers offer, as the ROS graph reports it (the
    # graph carries no history depth: rosbag2 records "unknown"/0 the same way).
    (offered,) = report.topics[JOINT_STATES].offered_qos
    assert offered["reliability"] == "reliable" and offered["durability"] == "volatile"

    # Stopped mid-demonstration (Ctrl-C on a real cell): the bag is closed, readable, incomplete.
    markers.publish(_marker("start", "rec_b", demo_index=1))
    _wait_for_file(out / "rec_b" / "rec_b.mcap", 10.0, recorder)
    time.sleep(0.5)
    code = recorder.stop()
    assert code == 0, f"exit code {code}: {recorder.log_text()[-2000:]}"
    partial = inspect_bag(out / "rec_b")
    assert partial.custom_data["complete"] == "false" and partial.topics[JOINT_STATES].count > 100


def test_peghole_demos_record_one_demonstration_end_to_end(tmp_path):
    out = tmp_path / "demos"
    env = rosharness.ros_environment(0)
    # The command leases its own domain; from the test range so parallel runs never share one.
    env["PEGHOLE_DEMOS_DOMAINS"] = rosharness.DOMAIN_RANGE
    cmd = ["timeout", "-k", "5", "90", str(rosharness.VENV_BIN / "peghole"), "demos", "record", "--shape", "rect",
           "--per-direction", "1", "--directions", "30", "--seed", "3", "--out", str(out), "--json", "--quiet"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=rosharness.REPO_ROOT, stdin=subprocess.DEVNULL)
    assert done.returncode in (0, 1), f"exit {done.returncode}\n{done.stderr[-3000:]}"
    summary = json.loads(done.stdout)
    assert summary["demos"] == 1 and summary["bags_verified"] == 1, summary
    assert summary["per_direction"]["30"]["demos"] == 1
    # The recorder must exit cleanly (its bags are closed then). The bridge's exit code is not
    # checked here: it sometimes aborts at exit (its own shutdown, see the bridge's tests).
    assert summary["recorder_exit_codes"]["demo_recorder"] == 0
    rates = summary["recording_rates_hz"]
    for topic, rate in ((JOINT_STATES, 500.0), (WRENCH, 500.0), (TCP_POSE, 100.0)):
        assert abs(rates[topic]["stream_rate_hz_mean"] / rate - 1.0) < RATE_TOLERANCE, (topic, rates[topic])

    bag = out / "rect_d30_0"
    assert (bag / "metadata.yaml").is_file() and (bag / "rect_d30_0.mcap").is_file()
    index = json.loads((out / "index.json").read_text())
    (entry,) = index["demos"]
    assert entry["direction_deg"] == 30.0 and entry["seed"] == 3 and entry["path"] == "rect_d30_0"
    assert entry["topics"][JOINT_STATES]["count"] > 500 * 5  # a demonstration takes 8-15 s
    # The recorder lost nothing the bridge published: what is missing from the 500 Hz streams is
    # what the bridge skipped to stay in real time (half a message per 1 kHz step).
    skipped = entry["bridge_skipped_steps"]
    for topic in (JOINT_STATES, WRENCH):
        assert entry["topics"][topic]["missing"] <= (skipped or 0) / 2 + 3, (topic, entry["topics"][topic], skipped)
    phases = [p["phase"] for p in entry["phases"]]
    assert phases[0] == "approach" and phases[-1] in ("done", "failed")

    demo = load_demonstration(bag)
    assert demo.rate_hz == 50.0 and np.allclose(np.diff(demo.t), 0.02)
    assert demo.wrench.shape == (len(demo.t), 6) and demo.joint_positions.shape == (len(demo.t), 6)
    assert len(demo.t) == pytest.approx(entry["bag_duration_s"] * 50, abs=5)
    if entry["success"]:
        search, insertion = demo.skill("hole_search"), demo.skill("peg_insertion")
        assert search.dmp_states.shape == (len(search.t), 3) and search.reward_states.shape == (len(search.t), 9)
        assert insertion.dmp_states.shape == (len(insertion.t), 6)
        assert insertion.reward_states.shape == (len(insertion.t), 7)
        assert demo.initial_contact_reaction.shape == (6,)
        # A tilt search tilts the peg (toward a corner: about two axes at once) until the corner
        # drops into the hole, a few degrees up to about 10: the rotation states must show it.
        tilt_deg = np.degrees(np.linalg.norm(search.dmp_states[:, :2], axis=1).max())
        assert 2.5 < tilt_deg < 20.0
    assert [d.demo_id for d in load_demonstrations(out)] == ["rect_d30_0"]
