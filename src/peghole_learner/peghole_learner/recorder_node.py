"""The demo recorder node: the wrench, joint states, TCP pose and demo markers into rosbag2.

Run it as ``demo_recorder --ros-args --params-file config/recorder.yaml -p output_dir:=DEMOS``
(``ros2 run peghole_learner demo_recorder ...`` on a full ROS 2 install). Each
``/peghole/demo_marker`` "start" opens ``<output_dir>/<demo_id>/`` (rosbag2 v9, MCAP), "end"
closes it; see :mod:`peghole_learner.recorder`, which holds all the logic. This node only
subscribes with ``raw=True`` (the CDR bytes as published; ros2.md on why not
``serialize_message``), passes the receive time and the publishers' offered QoS on, and closes
an open bag (marked incomplete) when it is stopped.

The same node records a real cell: point the topic parameters at the UR driver's (and, for a
Robotiq FT300, ``/robotiq_force_torque_sensor_broadcaster/wrench`` at 125 Hz) and publish the
markers from a pedal or GUI while the person guides the arm in freedrive.
"""
from __future__ import annotations

import signal
import threading
import time

import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from peghole_interfaces.msg import DemoMarker
from peghole_sim_bridge.ros_processes import apply_realtime_priority
from peghole_learner.recorder import (
    JOINT_STATES_TOPIC,
    MARKER_TOPIC,
    TCP_POSE_TOPIC,
    WRENCH_TOPIC,
    DemoRecorder,
    default_topics,
    make_qos,
)

#: Parameters: name -> (default, description). config/recorder.yaml documents the same.
PARAMETERS: dict[str, tuple[object, str]] = {
    "output_dir": ("demos", "directory receiving one bag directory per demonstration"),
    "storage": ("mcap", "rosbag2 storage plugin: mcap or sqlite3"),
    "joint_states_topic": (JOINT_STATES_TOPIC, "sensor_msgs/JointState topic"),
    "wrench_topic": (WRENCH_TOPIC, "geometry_msgs/WrenchStamped topic (the F/T sensor)"),
    "tcp_pose_topic": (TCP_POSE_TOPIC, "geometry_msgs/PoseStamped topic of the TCP (base frame)"),
    "marker_topic": (MARKER_TOPIC, "peghole_interfaces/DemoMarker topic that opens and closes bags"),
    "joint_states_rate_hz": (500.0, "expected rate of the joint states (stored, checked on verification)"),
    "wrench_rate_hz": (500.0, "expected rate of the wrench"),
    "tcp_pose_rate_hz": (100.0, "expected rate of the TCP pose"),
    "queue_depth": (500, "subscription queue depth of the sensor topics (500 Hz needs well over 10)"),
    "realtime_priority": (0, "0: normal scheduling; 1-99: SCHED_FIFO priority for the recorder's threads"),
}

#: Most messages taken from one subscription per executor wake-up (see _forwarder).
MAX_BATCH = 1000


def _rclpy_qos_to_bag(qos: QoSProfile):
    """An offered rclpy QoS profile as the bag's metadata stores it."""
    return make_qos(history=int(qos.history), depth=int(qos.depth), reliability=int(qos.reliability),
                    durability=int(qos.durability), deadline_ns=qos.deadline.nanoseconds,
                    lifespan_ns=qos.lifespan.nanoseconds, liveliness=int(qos.liveliness),
                    liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
                    avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))


class DemoRecorderNode(Node):
    """Subscribes raw to the demonstration topics and feeds :class:`DemoRecorder`."""

    def __init__(self):
        super().__init__("demo_recorder")
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=description))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        depth = int(p["queue_depth"])
        if depth < 1:
            raise ValueError(f"queue_depth must be at least 1, got {depth}")
        topics = default_topics(float(p["joint_states_rate_hz"]), float(p["wrench_rate_hz"]),
                                float(p["tcp_pose_rate_hz"]), p["joint_states_topic"], p["wrench_topic"],
                                p["tcp_pose_topic"], p["marker_topic"])
        self.recorder = DemoRecorder(p["output_dir"], topics, marker_topic=p["marker_topic"], storage=p["storage"],
                                     qos_lookup=self._offered_qos, log=self._log)
        sensor_qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                                durability=DurabilityPolicy.VOLATILE)
        # Markers are events: volatile, so a restarted recorder does not replay old "start"s.
        marker_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                                durability=DurabilityPolicy.VOLATILE)
        types = {p["joint_states_topic"]: JointState, p["wrench_topic"]: WrenchStamped,
                 p["tcp_pose_topic"]: PoseStamped}
        self._subscriptions_by_topic = {}
        for topic, msg_type in types.items():
            self._subscriptions_by_topic[topic] = self.create_subscription(
                msg_type, topic, self._forwarder(topic), sensor_qos, raw=True)
        self.create_subscription(DemoMarker, p["marker_topic"], self._on_marker, marker_qos, raw=True)
        self.get_logger().info(f"recording {sorted(types)} on markers of {p['marker_topic']} into {p['output_dir']}")

    def _log(self, level: str, text: str) -> None:
        # One call site per severity: rclpy refuses a call site whose severity changes.
        logger = self.get_logger()
        if level == "error":
            logger.error(text)
        elif level == "warn":
            logger.warning(text)
        else:
            logger.info(text)

    def _offered_qos(self, topic: str) -> list:
        return [_rclpy_qos_to_bag(info.qos_profile) for info in self.get_publishers_info_by_topic(topic)]

    @staticmethod
    def _receive_ns(info) -> int:
        # The middleware's receive time (system clock), as ros2 bag record stores; fall back to now.
        stamp = info.get("received_timestamp", 0) if isinstance(info, dict) else 0
        return int(stamp) if stamp else time.time_ns()

    def _forwarder(self, topic: str):
        def forward(raw: bytes, info) -> None:
            self.recorder.handle_message(topic, raw, self._receive_ns(info))
            # One executor wake-up costs about 0.25 ms of rclpy overhead (measured: 27 % of a
            # core for 1100 messages/s), a message about 0.02 ms: after a stall (CPU contention)
            # drain what is queued in one go, or the recorder never catches up and the
            # publishers' history (100 deep on the bridge) overwrites what it has not taken.
            sub = self._subscriptions_by_topic[topic]
            for _ in range(MAX_BATCH):
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                self.recorder.handle_message(topic, taken[0], self._receive_ns(taken[1]))
        return forward

    def _on_marker(self, raw: bytes, info) -> None:
        self.get_logger().info(self.recorder.handle_marker(raw, self._receive_ns(info)))


def _spin(executor: SingleThreadedExecutor, stop: threading.Event) -> None:
    try:
        executor.spin()
    except (ExternalShutdownException, KeyboardInterrupt):
        pass
    finally:
        stop.set()  # however spinning ended, the main thread cleans up


def main(args: list[str] | None = None) -> int:
    """Entry point of the ``demo_recorder`` console script.

    SIGINT/SIGTERM only set an event; the main thread then stops the executor, closes any open
    bag and shuts rclpy down, in that order. rclpy's own signal handlers are not installed:
    with them (KeyboardInterrupt in the main thread while the executor thread runs) the
    process aborted at exit in about a third of the stops with traffic on the topics
    ("terminate called without an active exception", measured), and a second signal could
    cut the closing of a bag short, leaving an MCAP without its summary.
    """
    stop = threading.Event()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node: DemoRecorderNode | None = None
    executor = SingleThreadedExecutor()
    spin_thread: threading.Thread | None = None
    code = 0
    try:
        node = DemoRecorderNode()
        executor.add_node(node)
        spin_thread = threading.Thread(target=_spin, args=(executor, stop), name="executor", daemon=True)
        spin_thread.start()
        priority = int(node.get_parameter("realtime_priority").value)
        if priority > 0:
            # As the UR driver on a real-time robot PC: keeps up with 500 Hz under CPU load.
            why_not = apply_realtime_priority(priority)
            node.get_logger().info(why_not or f"threads run under SCHED_FIFO priority {priority}")
        while not stop.wait(0.2):
            pass
    except Exception as exc:  # bad parameters: say why, exit non-zero
        print(f"demo_recorder: {exc}", flush=True)
        code = 1
    finally:
        executor.shutdown(timeout_sec=2.0)
        if spin_thread is not None:
            spin_thread.join(5.0)  # before the node is destroyed, or the process aborts at exit
        if node is not None:
            path = node.recorder.close()
            if path is not None:
                print(f"demo_recorder: closed {path} early (marked incomplete)", flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
