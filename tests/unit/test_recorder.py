"""Demonstration bags without ROS: writing raw CDR with DemoRecorder, reading back, loading at 50 Hz.

Covers peghole_learner.recorder (bag writing/reading with rosbags) and the loader of
peghole_learner.demos (50 Hz resampling, Table 1 state spaces, rotation vectors).
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from peghole_dmp.rotations import quaternion_from_rotvec, quaternion_multiply
from peghole_learner import recorder as rec
from peghole_learner.demos import (
    DEMO_RATE_HZ,
    load_demonstration,
    load_demonstrations,
    resample_boxcar,
)

T0_NS = 1_800_000_000_000_000_000  # an arbitrary wall-clock epoch for the synthetic streams


# ---------------------------------------------------------------------------- synthetic messages
def _types():
    return rec.demo_typestore().types


def _header(stamp_ns: int, frame: str = "base"):
    t = _types()
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                     frame_id=frame)


def _joint_state(stamp_ns: int, q: np.ndarray, names=rec.UR_JOINT_NAMES) -> bytes:
    t = _types()
    msg = t[rec.JOINT_STATE_TYPE](header=_header(stamp_ns), name=list(names), position=np.asarray(q, dtype=float),
                                  velocity=np.zeros(len(names)), effort=np.array([], dtype=float))  # effort=[]
    return bytes(rec.demo_typestore().serialize_cdr(msg, rec.JOINT_STATE_TYPE))


def _wrench(stamp_ns: int, w: np.ndarray) -> bytes:
    t = _types()
    v = t["geometry_msgs/msg/Vector3"]
    msg = t[rec.WRENCH_TYPE](header=_header(stamp_ns, "tool0_controller"),
                             wrench=t["geometry_msgs/msg/Wrench"](force=v(x=w[0], y=w[1], z=w[2]),
                                                                  torque=v(x=w[3], y=w[4], z=w[5])))
    return bytes(rec.demo_typestore().serialize_cdr(msg, rec.WRENCH_TYPE))


def _pose(stamp_ns: int, p: np.ndarray, q_wxyz: np.ndarray) -> bytes:
    t = _types()
    msg = t[rec.POSE_TYPE](header=_header(stamp_ns), pose=t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=t["geometry_msgs/msg/Quaternion"](w=q_wxyz[0], x=q_wxyz[1], y=q_wxyz[2], z=q_wxyz[3])))
    return bytes(rec.demo_typestore().serialize_cdr(msg, rec.POSE_TYPE))


# Tool pointing down (180 deg about x): the absolute rotation vector sits at |r| = pi, where a
# naive representation jumps between +pi and -pi.
Q_DOWN = np.array([0.0, 1.0, 0.0, 0.0])
SEARCH = (1.0, 3.0)   # hole search from 1 s to 3 s after the start
INSERT = (3.0, 5.0)   # peg insertion until the end marker at 5 s
DURATION = 5.2


def tilt_about_tool_x(t: float) -> float:
    """Tilt (rad) about the tool's x axis: ramps to 10 deg during the search, back upright after."""
    if t < SEARCH[0]:
        return 0.0
    if t < SEARCH[1]:
        return math.radians(10.0) * (t - SEARCH[0]) / (SEARCH[1] - SEARCH[0])
    return math.radians(10.0) * max(0.0, 1.0 - (t - INSERT[0]) / 1.0)


def tcp_z(t: float) -> float:
    return 0.10 - 0.004 * max(0.0, t - INSERT[0])  # pushed 8 mm down during the insertion


def wrench_at(t: float) -> np.ndarray:
    """Contact from the search start on: fz 6 N plus a moment growing with the tilt."""
    if t < SEARCH[0]:
        return np.zeros(6)
    return np.array([0.5, -0.2, 6.0, 0.3 * tilt_about_tool_x(t), 0.05, 0.0])


def write_synthetic_demo(root: Path, demo_id: str = "rect_d30_0", js_rate: float = 500.0, w_rate: float = 500.0,
                         pose_rate: float = 100.0, end: bool = True, direction: float = 30.0,
                         stall: tuple[float, float] | None = None, lose_every: int = 0,
                         receive_delay=lambda t: 0.0) -> Path:
    """A demonstration bag with known motion, written through DemoRecorder like the node does.
    ``stall``: (start, end) s in which the publishers publish nothing (a stalled machine);
    ``lose_every``: every n-th joint state is lost; ``receive_delay(t)``: s by which the message
    stamped ``t`` s is received later than the 0.2 ms transport latency."""
    recorder = rec.DemoRecorder(root, rec.default_topics(js_rate, w_rate, pose_rate))
    recorder.handle_marker(rec.serialize_marker("start", demo_id, T0_NS, shape="rect", direction_deg=direction,
                                                seed=3), T0_NS)
    events = [(0.0, "approach", ""), (SEARCH[0], "press", "hole_search"), (1.5, "tilt", "hole_search"),
              (INSERT[0], "two_point", "peg_insertion"), (4.0, "push", "peg_insertion")]
    streams = []
    for rate, kind in ((js_rate, "js"), (w_rate, "w"), (pose_rate, "pose")):
        streams += [(k / rate, kind) for k in range(int(DURATION * rate) + 1)]
    streams += [(t, ("marker", phase, skill)) for t, phase, skill in events]
    streams.sort(key=lambda item: item[0])
    for t, kind in streams:
        ns = T0_NS + int(round(t * 1e9))
        received = ns + 200_000 + int(round(receive_delay(t) * 1e9))
        if stall is not None and stall[0] <= t < stall[1] and kind in ("js", "w", "pose"):
            continue
        if lose_every and kind == "js" and round(t * js_rate) % lose_every == lose_every - 1:
            continue
        if kind == "js":
            recorder.handle_message(rec.JOINT_STATES_TOPIC, _joint_state(ns, np.full(6, t)), received)
        elif kind == "w":
            recorder.handle_message(rec.WRENCH_TOPIC, _wrench(ns, wrench_at(t)), received)
        elif kind == "pose":
            q = quaternion_multiply(Q_DOWN, quaternion_from_rotvec(np.array([tilt_about_tool_x(t), 0.0, 0.0])))
            recorder.handle_message(rec.TCP_POSE_TOPIC, _pose(ns, np.array([0.3, 0.1, tcp_z(t)]), q), received)
        else:
            _, phase, skill = kind
            recorder.handle_marker(rec.serialize_marker("phase", demo_id, ns, phase=phase, skill=skill), received)
    if end:
        ns = T0_NS + int(INSERT[1] * 1e9)
        recorder.handle_marker(rec.serialize_marker("end", demo_id, ns, success=True), ns + 200_000)
    else:
        recorder.close()
    return root / demo_id


@pytest.fixture(scope="module")
def demo_bag(tmp_path_factory) -> Path:
    return write_synthetic_demo(tmp_path_factory.mktemp("demos"))


# ---------------------------------------------------------------------------- bag format
def test_bag_is_rosbag2_v9_mcap_with_standard_types_hashes_and_qos(demo_bag):
    import yaml

    meta = yaml.safe_load((demo_bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == [f"{demo_bag.name}.mcap"] and (demo_bag / f"{demo_bag.name}.mcap").is_file()
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert {n: t["topic_metadata"]["type"] for n, t in topics.items()} == {
        "/joint_states": "sensor_msgs/msg/JointState",
        "/force_torque_sensor_broadcaster/wrench": "geometry_msgs/msg/WrenchStamped",
        "/tcp_pose_broadcaster/pose": "geometry_msgs/msg/PoseStamped",
        "/peghole/demo_marker": "peghole_interfaces/msg/DemoMarker"}
    for t in topics.values():
        assert t["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
        assert t["topic_metadata"]["serialization_format"] == "cdr"
        (qos,) = t["topic_metadata"]["offered_qos_profiles"]
        assert qos["reliability"] == "reliable" and qos["history"] == "keep_last"
    assert meta["custom_data"]["complete"] == "true" and meta["custom_data"]["shape"] == "rect"


def test_type_hashes_equal_rosidls(demo_bag):
    """rosbags' RIHS01 hashes must equal what rosidl generated for the running ROS 2 (ros2 bag
    play refuses mismatched types); the venv's share/ holds rosidl's type descriptions."""
    report = rec.inspect_bag(demo_bag)
    checked = 0
    for stats in report.topics.values():
        pkg, _, name = stats.msgtype.split("/")
        described = Path(sys.prefix) / "share" / pkg / "msg" / f"{name}.json"
        if not described.is_file():
            continue
        assert stats.type_hash == json.loads(described.read_text())["type_hashes"][0]["hash_string"], stats.msgtype
        checked += 1
    if checked == 0:
        pytest.skip("no rosidl type descriptions installed in this prefix")


def test_demo_marker_definition_matches_the_interface_package():
    source = Path(__file__).resolve().parents[2] / "src" / "peghole_interfaces" / "msg" / "DemoMarker.msg"
    assert rec.marker_definition() == source.read_text()


def test_round_trip_every_message_deserialises_with_counts_and_rates(demo_bag):
    report = rec.inspect_bag(demo_bag)
    n_js = int(DURATION * 500) + 1
    assert report.deserialised == sum(s.count for s in report.topics.values())
    assert report.topics["/joint_states"].count == n_js
    assert report.topics["/force_torque_sensor_broadcaster/wrench"].count == n_js
    assert report.topics["/tcp_pose_broadcaster/pose"].count == int(DURATION * 100) + 1
    assert report.topics["/peghole/demo_marker"].count == 1 + 5 + 1
    assert report.topics["/joint_states"].header_rate_hz == pytest.approx(500.0, rel=1e-6)
    assert report.topics["/joint_states"].period_rate_hz == pytest.approx(500.0, rel=1e-6)
    assert report.topics["/joint_states"].gap_s == 0.0
    assert report.topics["/joint_states"].lag_growth_s == pytest.approx(0.0, abs=1e-9)
    assert report.topics["/tcp_pose_broadcaster/pose"].rate_hz == pytest.approx(100.0, rel=1e-6)
    assert report.rate_problems() == []


def test_a_stalled_publisher_is_a_gap_not_a_rate_problem(tmp_path):
    """A third of a second with no message (CI machines stall so): the span rate drops 10 %, the
    stream's period rate does not, and the missing time is reported as a gap."""
    report = rec.inspect_bag(write_synthetic_demo(tmp_path, stall=(2.0, 2.334)))
    js = report.topics["/joint_states"]
    assert js.count == int(DURATION * 500) + 1 - 167
    assert js.header_rate_hz == pytest.approx(500.0 * (1 - 167 / (DURATION * 500)), rel=1e-3)
    assert js.period_rate_hz == pytest.approx(500.0, rel=1e-6)
    assert js.gap_s == pytest.approx(0.334, abs=1e-6)
    assert report.topics["/tcp_pose_broadcaster/pose"].gap_s == pytest.approx(0.34, abs=1e-6)
    assert js.stream_rate_hz == pytest.approx(500.0, rel=1e-6)
    assert report.rate_problems() == []
    assert rec.topic_rates([report])["/joint_states"]["gap_s_max"] == pytest.approx(0.334, abs=1e-4)


def test_messages_lost_here_and_there_are_a_rate_problem(tmp_path):
    """Every 4th joint state lost: no interval is a gap and the median period stays 2 ms, but the
    stream carries 375 messages per second."""
    report = rec.inspect_bag(write_synthetic_demo(tmp_path, lose_every=4))
    js = report.topics["/joint_states"]
    assert js.period_rate_hz == pytest.approx(500.0, rel=1e-6) and js.gap_s == 0.0
    assert js.stream_rate_hz == pytest.approx(375.0, rel=2e-3)
    (problem,) = report.rate_problems()
    assert problem.startswith("/joint_states: 375")


def test_a_backlog_delivered_in_a_burst_is_not_falling_behind(tmp_path):
    """The first 158 ms of messages received together at 158 ms (a recorder opening its file, as
    CI measured): the receive span is 5 % short of the stamp span, yet nothing lags at the end."""
    report = rec.inspect_bag(write_synthetic_demo(tmp_path, receive_delay=lambda t: max(0.0, 0.158 - t)))
    js = report.topics["/joint_states"]
    assert js.rate_hz > 1.02 * js.header_rate_hz
    assert js.lag_growth_s == pytest.approx(0.0, abs=1e-9)


def test_a_receiver_that_cannot_keep_up_lags_more_and_more(tmp_path):
    """Receiving 5 % slower than the stream is published: behind by 5 % of the recording at the end."""
    report = rec.inspect_bag(write_synthetic_demo(tmp_path, receive_delay=lambda t: 0.05 * t))
    assert report.topics["/joint_states"].lag_growth_s == pytest.approx(0.05 * DURATION, rel=1e-3)
    assert report.topics["/tcp_pose_broadcaster/pose"].lag_growth_s == pytest.approx(0.05 * DURATION, rel=1e-3)


def test_joint_state_with_empty_effort_round_trips(demo_bag):
    bag = rec.read_demo_bag(demo_bag)
    assert bag.joint_names == rec.UR_JOINT_NAMES
    np.testing.assert_allclose(bag.joint_positions[:, 0], bag.joint_t - bag.joint_t[0], atol=1e-9)


def test_rclpy_serialize_message_pitfall_is_why_raw_bytes_are_recorded():
    """ros2.md: rclpy's serialize_message() adds trailing bytes for empty arrays, which rosbags
    rejects; the raw bytes of a subscription are what the publisher sent and deserialise."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    msg = JointState(name=list(rec.UR_JOINT_NAMES), position=[0.0] * 6, velocity=[0.0] * 6, effort=[])
    data = serialize_message(msg)
    store = rec.demo_typestore()
    try:
        store.deserialize_cdr(data, rec.JOINT_STATE_TYPE)
    except Exception:
        pass  # the pitfall, as documented
    else:
        pytest.skip("this rclpy/rosbags pair no longer shows the trailing-bytes pitfall")
    # What a raw subscription hands over is the publisher's own CDR, as produced here.
    assert store.deserialize_cdr(_joint_state(T0_NS, np.zeros(6)), rec.JOINT_STATE_TYPE).effort.size == 0


# ---------------------------------------------------------------------------- recorder logic
def test_messages_outside_a_demonstration_are_not_recorded(tmp_path):
    recorder = rec.DemoRecorder(tmp_path, rec.default_topics())
    recorder.handle_message(rec.WRENCH_TOPIC, _wrench(T0_NS, np.zeros(6)), T0_NS)
    assert recorder.dropped[rec.WRENCH_TOPIC] == 1 and recorder.recording is None
    recorder.handle_marker(rec.serialize_marker("start", "a", T0_NS), T0_NS)
    assert recorder.recording == "a"
    recorder.handle_message(rec.WRENCH_TOPIC, _wrench(T0_NS + 1, np.zeros(6)), T0_NS + 1)
    recorder.handle_marker(rec.serialize_marker("end", "a", T0_NS + 2), T0_NS + 2)
    recorder.handle_message(rec.WRENCH_TOPIC, _wrench(T0_NS + 3, np.zeros(6)), T0_NS + 3)
    assert recorder.recording is None and recorder.dropped[rec.WRENCH_TOPIC] == 2
    assert rec.inspect_bag(tmp_path / "a").topics[rec.WRENCH_TOPIC].count == 1


def test_start_without_end_closes_the_previous_bag_as_incomplete(tmp_path):
    recorder = rec.DemoRecorder(tmp_path, rec.default_topics())
    recorder.handle_marker(rec.serialize_marker("start", "first", T0_NS), T0_NS)
    recorder.handle_marker(rec.serialize_marker("start", "second", T0_NS + 10), T0_NS + 10)
    assert recorder.recording == "second"
    custom = rec.inspect_bag(tmp_path / "first").custom_data
    assert custom["complete"] == "false" and "no end marker" in custom["reason"]
    assert recorder.close() == tmp_path / "second"
    assert rec.inspect_bag(tmp_path / "second").custom_data["complete"] == "false"


@pytest.mark.parametrize("bad_id", ["../escape", "a/b", ".hidden", "with space"])
def test_unsafe_demo_ids_are_refused(tmp_path, bad_id):
    recorder = rec.DemoRecorder(tmp_path / "out", rec.default_topics())
    note = recorder.handle_marker(rec.serialize_marker("start", bad_id, T0_NS), T0_NS)
    assert "not recording" in note and recorder.recording is None
    assert list((tmp_path / "out").iterdir()) == []


def test_existing_bags_are_never_overwritten(tmp_path, demo_bag):
    recorder = rec.DemoRecorder(demo_bag.parent, rec.default_topics())
    note = recorder.handle_marker(rec.serialize_marker("start", demo_bag.name, T0_NS), T0_NS)
    assert "exists already" in note and recorder.recording is None


def test_recorder_rejects_bad_configuration(tmp_path):
    with pytest.raises(ValueError, match="storage"):
        rec.DemoRecorder(tmp_path, rec.default_topics(), storage="zip")
    with pytest.raises(ValueError, match="marker topic"):
        rec.DemoRecorder(tmp_path, rec.default_topics()[:3])
    with pytest.raises(ValueError, match="wrench_rate_hz"):
        rec.default_topics(wrench_rate_hz=0.0)


# ---------------------------------------------------------------------------- broken bags
def test_missing_bag_incomplete_bag_and_corrupt_bag_raise_clear_errors(tmp_path, demo_bag):
    with pytest.raises(rec.BagError, match="does not exist"):
        load_demonstration(tmp_path / "nowhere")
    unfinished = write_synthetic_demo(tmp_path / "partial", "rect_d30_1")
    (unfinished / "metadata.yaml").unlink()  # what a killed recorder leaves
    with pytest.raises(rec.BagError, match="incomplete"):
        load_demonstration(unfinished)
    corrupt = tmp_path / "corrupt"
    import shutil

    shutil.copytree(demo_bag, corrupt / demo_bag.name)
    mcap = corrupt / demo_bag.name / f"{demo_bag.name}.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(rec.BagError, match=r"corrupt|cannot be opened|deserialise|inconsistent"):
        load_demonstration(corrupt / demo_bag.name)
    (corrupt / demo_bag.name / f"{demo_bag.name}.mcap").unlink()
    with pytest.raises(rec.BagError, match="missing"):
        load_demonstration(corrupt / demo_bag.name)


def test_bag_without_a_sensor_topic_is_rejected(tmp_path):
    recorder = rec.DemoRecorder(tmp_path, rec.default_topics())
    recorder.handle_marker(rec.serialize_marker("start", "nopose", T0_NS), T0_NS)
    for k in range(10):
        ns = T0_NS + k * 2_000_000
        recorder.handle_message(rec.WRENCH_TOPIC, _wrench(ns, np.zeros(6)), ns)
        recorder.handle_message(rec.JOINT_STATES_TOPIC, _joint_state(ns, np.zeros(6)), ns)
    recorder.handle_marker(rec.serialize_marker("end", "nopose", T0_NS + 10**8), T0_NS + 10**8)
    with pytest.raises(rec.BagError, match="tcp_pose"):
        load_demonstration(tmp_path / "nopose")


# ---------------------------------------------------------------------------- 50 Hz resampling
def test_resampling_is_exact_for_linear_signals_at_any_source_rate():
    for rate in (500.0, 125.0, 30.0):
        t = np.arange(0.0, 2.0 + 1e-9, 1.0 / rate)
        grid = np.arange(0.0, 2.0 + 1e-9, 1.0 / DEMO_RATE_HZ)
        values = np.column_stack([3.0 * t - 1.0, np.full_like(t, 2.5)])
        out = resample_boxcar(t, values, grid, 1.0 / DEMO_RATE_HZ)
        np.testing.assert_allclose(out[:, 0], 3.0 * grid - 1.0, atol=1e-9)
        np.testing.assert_allclose(out[:, 1], 2.5, atol=1e-12)


def test_resampling_suppresses_what_50_hz_cannot_represent():
    """A 225 Hz ripple at 500 Hz would alias to 25 Hz if every tenth sample were picked."""
    t = np.arange(0.0, 2.0, 1.0 / 500.0)
    ripple = np.sin(2 * np.pi * 225.0 * t + 1.2)
    grid = np.arange(0.1, 1.9, 1.0 / DEMO_RATE_HZ)
    picked = np.interp(grid, t, ripple)
    averaged = resample_boxcar(t, ripple, grid, 1.0 / DEMO_RATE_HZ)
    assert np.abs(picked).max() > 0.5
    assert np.abs(averaged).max() < 0.1
    slow = np.sin(2 * np.pi * 1.0 * t)  # and keeps what it can: a 1 Hz motion loses < 0.1 %
    np.testing.assert_allclose(resample_boxcar(t, slow, grid, 0.02), np.sin(2 * np.pi * grid), atol=2e-3)


def test_resampling_validates_its_inputs():
    t = np.linspace(0.0, 1.0, 11)
    with pytest.raises(ValueError, match="width_s"):
        resample_boxcar(t, t, t, 0.0)
    with pytest.raises(ValueError, match="outside"):
        resample_boxcar(t, t, np.array([1.5]), 0.02)
    with pytest.raises(ValueError, match="non-decreasing"):
        resample_boxcar(t[::-1], t, t, 0.02)
    with pytest.raises(ValueError, match="two distinct"):
        resample_boxcar(np.zeros(3), np.zeros(3), np.zeros(1), 0.02)
    with pytest.raises(ValueError, match="same length"):
        resample_boxcar(t, t[:-1], t, 0.02)


# ---------------------------------------------------------------------------- the loader
def test_demonstration_comes_back_at_50_hz_in_table_1_state_spaces(demo_bag):
    demo = load_demonstration(demo_bag)
    assert demo.rate_hz == 50.0 and np.allclose(np.diff(demo.t), 0.02)
    assert demo.wrench.shape == (len(demo.t), 6) and demo.joint_positions.shape == (len(demo.t), 6)
    assert demo.tcp_quaternion.shape == (len(demo.t), 4)
    assert (demo.shape, demo.direction_deg, demo.seed, demo.success) == ("rect", 30.0, 3, True)
    assert [s.phase for s in demo.phase_spans] == ["approach", "press", "tilt", "two_point", "push"]
    search, insertion = demo.skill("hole_search"), demo.skill("peg_insertion")
    assert search.phases == ("press", "tilt") and insertion.phases == ("two_point", "push")
    m = len(search.t)
    assert search.t[0] == pytest.approx(SEARCH[0], abs=0.02) and search.t[-1] == pytest.approx(SEARCH[1], abs=0.021)
    assert search.hmm_features.shape == (m, 6) and search.dmp_states.shape == (m, 3)
    assert search.reward_states.shape == (m, 9)
    assert search.dmp_state_names == ("rx", "ry", "rz")
    assert search.reward_state_names == ("fx", "fy", "fz", "mx", "my", "mz", "rx", "ry", "rz")
    k = len(insertion.t)
    assert insertion.dmp_states.shape == (k, 6) and insertion.reward_states.shape == (k, 7)
    assert insertion.reward_state_names[-1] == "pz"
    assert insertion.t[-1] < INSERT[1]
    with pytest.raises(KeyError, match="has no 'x'"):
        demo.skill("x")


def test_hole_search_rotation_is_the_tilt_relative_to_the_skill_start_without_wraps(demo_bag):
    """The TCP points down (|absolute rotation vector| = pi); the DMP state must still be the
    small tilt about the tool's x axis, measured from the search start, with no jumps."""
    search = load_demonstration(demo_bag).skill("hole_search")
    expected_tilt = np.array([tilt_about_tool_x(t) for t in search.t]) - tilt_about_tool_x(search.t[0])
    # The 20 ms boxcar of a ramp is the ramp; only the pose's own 100 Hz sampling remains.
    np.testing.assert_allclose(search.dmp_states[:, 0], expected_tilt, atol=2e-3)
    np.testing.assert_allclose(search.dmp_states[:, 1:], 0.0, atol=1e-6)
    assert search.dmp_states[0] == pytest.approx(np.zeros(3), abs=1e-12)
    assert np.abs(np.diff(search.dmp_states, axis=0)).max() < math.radians(1.0)
    np.testing.assert_allclose(search.reward_states[:, 6:], search.dmp_states)


def test_insertion_states_are_force_and_rotation_and_pz_from_the_goal(demo_bag):
    insertion = load_demonstration(demo_bag).skill("peg_insertion")
    np.testing.assert_allclose(insertion.dmp_states[:, :3], insertion.hmm_features[:, :3])
    pz = insertion.reward_states[:, 6]
    assert pz[-1] == pytest.approx(0.0, abs=1e-12)  # P^g = 0: measured from where it ended
    expected = np.array([tcp_z(t) for t in insertion.t]) - tcp_z(insertion.t[-1])
    np.testing.assert_allclose(pz, expected, atol=1e-4)
    # Uprighting from the tilt: rotation about tool x goes back by about 10 degrees.
    assert np.degrees(insertion.dmp_states[-1, 3]) == pytest.approx(-10.0, abs=0.3)


def test_initial_contact_reaction_is_the_wrench_just_after_contact(demo_bag):
    demo = load_demonstration(demo_bag)
    window = np.arange(SEARCH[0], SEARCH[0] + 0.1, 1 / 500.0)
    expected = np.mean([wrench_at(t) for t in window], axis=0)
    np.testing.assert_allclose(demo.initial_contact_reaction, expected, atol=1e-3)
    search = demo.skill("hole_search")
    window = np.arange(search.t[-1] - 0.1 + 0.002, search.t[-1] + 1e-9, 1 / 500.0)
    expected = np.mean([wrench_at(t) for t in window], axis=0)
    np.testing.assert_allclose(demo.tilted_contact_reaction, expected, atol=1e-3)


def test_loader_resamples_other_recording_rates_to_the_same_grid(tmp_path):
    """A real cell's FT300 publishes at 125 Hz: the arrays still come back at 50 Hz."""
    demo = load_demonstration(write_synthetic_demo(tmp_path, "ft300", js_rate=500.0, w_rate=125.0, pose_rate=125.0))
    assert np.allclose(np.diff(demo.t), 0.02)
    assert demo.skill("hole_search").dmp_states.shape[1] == 3
    np.testing.assert_allclose(demo.wrench[demo.t > SEARCH[0] + 0.05][:, 2], 6.0, atol=1e-9)


def test_load_demonstrations_reads_the_index(tmp_path):
    for k, direction in enumerate((30.0, 120.0)):
        write_synthetic_demo(tmp_path, f"rect_d{direction:g}_0", direction=direction)
    index = {"demos": [{"demo_id": "rect_d30_0", "path": "rect_d30_0", "success": True},
                       {"demo_id": "rect_d120_0", "path": "rect_d120_0", "success": False}]}
    (tmp_path / "index.json").write_text(json.dumps(index))
    demos = load_demonstrations(tmp_path)
    assert [d.direction_deg for d in demos] == [30.0, 120.0]
    assert [d.demo_id for d in load_demonstrations(tmp_path, successful_only=True)] == ["rect_d30_0"]
    index["demos"].append({"demo_id": "gone", "path": "gone"})
    (tmp_path / "index.json").write_text(json.dumps(index))
    with pytest.raises(rec.BagError, match="gone"):
        load_demonstrations(tmp_path)
    with pytest.raises(FileNotFoundError, match="index.json"):
        load_demonstrations(tmp_path / "rect_d30_0")
