"""DirectIntake: a subscription taken on a thread of its own (classifier wrench, bridge commands)."""
from __future__ import annotations

import threading
import time

import pytest
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64MultiArray

from peghole_dmp.direct_intake import DirectIntake


def test_every_message_arrives_in_order_a_failing_handler_does_not_stop_the_intake(ros_graph):
    c = ros_graph.client
    seen, errors = [], []
    done = threading.Event()

    def on_message(msg, info):
        received_ns = info["received_timestamp"]
        value = int(msg.data[0])
        if value == 7:
            raise RuntimeError("bad sample 7")
        seen.append((value, received_ns, threading.current_thread().name))
        if value == 199:
            done.set()

    intake = DirectIntake(c.node, Float64MultiArray, "/intake_test", QoSProfile(depth=500), on_message,
                          errors.append, poll_s=0.05, name="intake-under-test")
    intake.start()
    pub = c.publisher(Float64MultiArray, "/intake_test", depth=500)
    try:
        c.wait_for_subscribers(pub)
        sent_ns = time.time_ns()
        for k in range(200):  # a burst: the intake takes the queue in batches
            pub.publish(Float64MultiArray(data=[float(k)]))
        assert done.wait(10.0), f"only {len(seen)} of 199 messages handled"
        values = [v for v, _, _ in seen]
        assert values == [k for k in range(200) if k != 7]
        assert all(name == "intake-under-test" for _, _, name in seen)  # not the client's executor
        assert all(received >= sent_ns - 1_000_000 for _, received, _ in seen)  # middleware receive times
        assert intake.errors == 1 and len(errors) == 1 and "bad sample 7" in errors[0]
        assert intake.taken == 200 and intake.alive and intake.failure == ""
    finally:
        assert intake.close(2.0), "the intake thread did not stop"
    assert not intake.alive and intake.subscription not in c.node.subscriptions


def test_raw_messages_and_their_infos(ros_graph):
    c = ros_graph.client
    got = []
    done = threading.Event()

    def on_message(serialized, info):
        got.append((serialized, info["publication_sequence_number"], info["source_timestamp"]))
        if len(got) == 20:
            done.set()

    intake = DirectIntake(c.node, Float64MultiArray, "/intake_raw_test", QoSProfile(depth=100), on_message,
                          poll_s=0.05, raw=True)
    intake.start()
    pub = c.publisher(Float64MultiArray, "/intake_raw_test", depth=100)
    try:
        c.wait_for_subscribers(pub)
        for k in range(20):
            pub.publish(Float64MultiArray(data=[float(k), 1.0]))
        assert done.wait(10.0), f"only {len(got)} of 20 messages"
        assert all(isinstance(b, bytes) and len(b) > 16 for b, _, _ in got)  # CDR bytes, not messages
        sequence = [n for _, n, _ in got]
        assert sequence == list(range(sequence[0], sequence[0] + 20))  # in order, none lost
        assert all(t > 0 for _, _, t in got)
    finally:
        assert intake.close(2.0)


def test_bad_poll_period_is_refused(ros_graph):
    with pytest.raises(ValueError, match="poll_s"):
        DirectIntake(ros_graph.client.node, Float64MultiArray, "/intake_test", QoSProfile(depth=10),
                     lambda *_: None, poll_s=0.0)
    # (refused before anything was created: no subscription left on the client's node)
    assert all(s.topic_name != "/intake_test" for s in ros_graph.client.node.subscriptions)
