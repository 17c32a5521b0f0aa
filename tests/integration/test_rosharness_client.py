"""The test client's own rclpy node: subscriptions come and go while it spins."""
import threading

from std_msgs.msg import String

import rosharness


def test_collectors_stopped_while_messages_flow_leave_the_client_spinning(tmp_path):
    with rosharness.RosGraph(tmp_path / "ros") as graph:
        client = graph.client
        pub = client.publisher(String, "/harness_check", depth=10)
        keep = client.collect(String, "/harness_check")
        client.wait_for_subscribers(pub, timeout=10.0)
        stop = threading.Event()

        def publish():
            while not stop.is_set():
                pub.publish(String(data="tick"))
                stop.wait(0.001)

        publisher = threading.Thread(target=publish, daemon=True)
        publisher.start()
        try:
            for _ in range(100):  # each destroyed while the executor rebuilds its wait set at ~1 kHz
                client.stop_collecting(client.collect(String, "/harness_check"))
        finally:
            stop.set()
            publisher.join(2.0)
        pub.publish(String(data="after"))
        keep.wait_for(lambda m: m.data == "after", timeout=5.0, what="a message after the collectors were stopped")
