"""A recorded demonstration bag's wrench, played into the classifier node over the topic.

The bag is one of the teaching demonstrations the fixture's library was fitted from, written by
the recorder (``DemoRecorder``, the node's writer: raw CDR bytes, rosbag2 MCAP). Its wrench
messages are read back as raw bytes and published unchanged at the recorded 500 Hz pace. What
is asserted: the node publishes exactly the classifications the classifier library computes
offline from the same messages (same stamps, same best skill, log-likelihoods to 1e-9), and at
the "auto" goal's decision time (``dwell_s`` after first contact) it names the hole search of
the demonstration's direction.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy")

from geometry_msgs.msg import WrenchStamped  # noqa: E402

from peghole_classifier.live import LiveClassifier  # noqa: E402
from peghole_classifier.online_scorer import ScorerConfig  # noqa: E402
from peghole_interfaces.msg import Classification  # noqa: E402
from peghole_learner import recorder as rec  # noqa: E402

from teaching_library import learn_teaching_library  # noqa: E402

CONFIG = Path(__file__).resolve().parents[2] / "config"
DIRECTION_DEG = 210
T0_NS = 1_700_000_000_000_000_000  # the bag's clock: the sensor's stamps, not this machine's
PLAY_S = 8.0  # approach, contact, probe and hole search of the demonstration
CONTACT_N = 3.0


def _wrench_cdr(stamp_ns: int, w: np.ndarray) -> bytes:
    t = rec.demo_typestore().types
    v = t["geometry_msgs/msg/Vector3"]
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                            nanosec=stamp_ns % 10**9),
                                      frame_id="tool0_controller")
    msg = t[rec.WRENCH_TYPE](header=header, wrench=t["geometry_msgs/msg/Wrench"](
        force=v(x=float(w[0]), y=float(w[1]), z=float(w[2])), torque=v(x=float(w[3]), y=float(w[4]), z=float(w[5]))))
    return bytes(rec.demo_typestore().serialize_cdr(msg, rec.WRENCH_TYPE))


def _record_bag(root: Path, episode) -> Path:
    """The episode's FT readings (500 Hz, the bridge's stamps) through the recorder."""
    recorder = rec.DemoRecorder(root, rec.default_topics())
    demo_id = f"rect_d{DIRECTION_DEG}_0"
    recorder.handle_marker(rec.serialize_marker("start", demo_id, T0_NS, shape="rect", direction_deg=DIRECTION_DEG,
                                                seed=1000 + DIRECTION_DEG), T0_NS)
    t = np.asarray(episode.trace["t"])
    for tk, w in zip(t, np.asarray(episode.trace["wrench"])):
        ns = T0_NS + int(round(tk * 1e9))
        recorder.handle_message(rec.WRENCH_TOPIC, _wrench_cdr(ns, w), ns + 200_000)
    end = T0_NS + int(round(t[-1] * 1e9)) + 1_000_000
    recorder.handle_marker(rec.serialize_marker("end", demo_id, end, success=bool(episode.success)), end)
    return root / demo_id


def _ns(stamp) -> int:
    return stamp.sec * 10**9 + stamp.nanosec


def _raw_wrench_messages(bag: Path) -> list[tuple[int, bytes, object]]:
    """(stamp ns, raw CDR bytes, deserialised message) of the bag's wrench topic, in order."""
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([bag], default_typestore=rec.demo_typestore()) as reader:
        connections = [c for c in reader.connections if c.topic == rec.WRENCH_TOPIC]
        for connection, _log_ns, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            out.append((_ns(msg.header.stamp), bytes(raw), msg))
    return out


def _node_parameters() -> dict:
    return yaml.safe_load((CONFIG / "classifier.yaml").read_text())["classifier"]["ros__parameters"]


@pytest.fixture(scope="module")
def taught(tmp_path_factory):
    root = tmp_path_factory.mktemp("bag_replay")
    library, episodes = learn_teaching_library(root / "lib")
    bag = _record_bag(root / "bags", episodes[DIRECTION_DEG][0])
    return library, bag


def test_a_recorded_bags_wrench_yields_the_offline_classifications_and_names_its_direction(ros_graph, taught):
    library, bag = taught
    messages = _raw_wrench_messages(bag)
    assert len(messages) > 500 * PLAY_S and rec.inspect_bag(bag).topics[rec.WRENCH_TOPIC].count == len(messages)
    messages = [m for m in messages if m[0] - messages[0][0] <= PLAY_S * 1e9]

    # Offline: the classifier library on the same messages, configured as the node's YAML.
    p = _node_parameters()
    config = ScorerConfig(window=p["window"], start=p["start"], delta=p["delta"], hysteresis=p["hysteresis"],
                          tm_variant=p["tm_variant"])
    live = LiveClassifier(str(library), config, p["skill_type"], p["rate_hz"], p["max_gap_s"])
    expected = []
    for stamp_ns, _raw, msg in messages:
        f, m = msg.wrench.force, msg.wrench.torque
        # In seconds as the node converts a stamp (the samples fall on the 20 ms bin boundaries, so
        # the rounding matters); it stamps each classification with the sample that completed it.
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        expected += [(stamp_ns, r) for r in live.push(stamp, (f.x, f.y, f.z, m.x, m.y, m.z)) if r.accepted]
    assert len(expected) >= 45 * PLAY_S

    ros_graph.start("classifier", "classifier", "classifier.yaml", parameters={"library": str(library)})
    c = ros_graph.client
    out = c.collect(Classification, "/peghole/classification", depth=500, keep=5000)
    wrench = c.publisher(WrenchStamped, rec.WRENCH_TOPIC, depth=500)
    c.wait_for_subscribers(wrench, timeout=20.0)
    c.wait_for_publishers(out, timeout=20.0)
    start = time.monotonic()
    for stamp_ns, raw, _msg in messages:  # at the recorded pace: each message when it was stamped
        delay = start + (stamp_ns - messages[0][0]) * 1e-9 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        wrench.publish(raw)  # the bag's bytes, unchanged
    out.wait_count(len(expected), timeout=20.0)
    time.sleep(0.5)  # not a wait for matching: any surplus classification would arrive in it
    got = out.snapshot()

    assert len(got) == len(expected)
    for node, (stamp_ns, offline) in zip(got, expected):
        assert _ns(node.header.stamp) == stamp_ns
        assert node.best_skill_id == offline.best_skill and node.familiar == bool(offline.familiar)
        assert list(node.skill_ids) == list(offline.skill_ids)
        assert np.allclose(node.log_likelihoods, offline.skill_logliks, rtol=1e-9, atol=1e-9)
        assert node.tm_log_likelihood == pytest.approx(offline.tm_loglik, rel=1e-9, abs=1e-9)

    # The "auto" goal's decision: the best hole search in the first classification stamped at
    # least dwell_s after the first contact.
    dwell = yaml.safe_load((CONFIG / "skill_executor.yaml").read_text())["skill_executor"]["ros__parameters"]["dwell_s"]
    contact_ns = next(s for s, _raw, m in messages
                      if np.linalg.norm((m.wrench.force.x, m.wrench.force.y, m.wrench.force.z)) > CONTACT_N)
    decision = next(n for n in got if _ns(n.header.stamp) >= contact_ns + dwell * 1e9)
    searches = [(ll, s) for s, ll in zip(decision.skill_ids, decision.log_likelihoods) if s.startswith("hole_search_")]
    assert max(searches)[1] == f"hole_search_d{DIRECTION_DEG:03d}", searches
