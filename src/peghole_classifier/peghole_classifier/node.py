"""Classifier node: WrenchStamped at any rate in, 50 Hz HMM/threshold-model classification out.

Thin: parameters and topics here, the loop in :mod:`peghole_classifier.live`; the wrench is
taken on a thread of its own (:mod:`peghole_dmp.direct_intake`), timers and services run
on the executor. Publishes
``peghole_interfaces/Classification`` on /peghole/classification, reloads the library when its
index changes on disk (polled) or on /peghole/classifier/reload (std_srvs/Trigger), and reports
its health on /diagnostics (samples, classifications, skipped inputs by reason, stale input).
"""
from __future__ import annotations

import signal
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from peghole_classifier.live import LiveClassifier
from peghole_classifier.online_scorer import ScorerConfig
from peghole_dmp.command_stream import apply_realtime_priority
from peghole_dmp.direct_intake import DirectIntake
from peghole_interfaces.msg import Classification


class ClassifierNode(Node):
    def __init__(self):
        super().__init__("classifier")
        p = {
            "library": self.declare_parameter("library", "").value,
            "skill_type": self.declare_parameter("skill_type", "").value,
            "wrench_topic": self.declare_parameter("wrench_topic", "/force_torque_sensor_broadcaster/wrench").value,
            "rate_hz": float(self.declare_parameter("rate_hz", 50.0).value),
            "window": int(self.declare_parameter("window", 50).value),
            "delta": float(self.declare_parameter("delta", 0.0).value),
            "hysteresis": float(self.declare_parameter("hysteresis", 2.0).value),
            "tm_variant": self.declare_parameter("tm_variant", "uniform").value,
            "start": self.declare_parameter("start", "uniform").value,
            "max_gap_s": float(self.declare_parameter("max_gap_s", 0.1).value),
            "stale_after_s": float(self.declare_parameter("stale_after_s", 0.5).value),
            "reload_poll_s": float(self.declare_parameter("reload_poll_s", 1.0).value),
            "realtime_priority": int(self.declare_parameter("realtime_priority", 0).value),
        }
        if not p["library"]:
            raise ValueError("parameter 'library' (a skill or HMM library directory) is required")
        config = ScorerConfig(window=p["window"], start=p["start"], delta=p["delta"], hysteresis=p["hysteresis"],
                              tm_variant=p["tm_variant"])
        self.live = LiveClassifier(p["library"], config, p["skill_type"], p["rate_hz"], p["max_gap_s"])
        self.params = p
        self.samples = 0
        self.published = 0
        self.last_sample = time.monotonic()
        self.reload_error = ""
        self.pub = self.create_publisher(Classification, "/peghole/classification", 50)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # Deep queue (1 s at the UR driver's 500 Hz), taken on a thread of its own (see direct_intake).
        self.intake = DirectIntake(self, WrenchStamped, p["wrench_topic"], QoSProfile(depth=500),
                                   self._on_wrench, self._on_intake_error, name="wrench-intake")
        self.create_service(Trigger, "/peghole/classifier/reload", self._on_reload)
        self.create_timer(p["reload_poll_s"], self._poll_library)
        self.create_timer(1.0, self._publish_diagnostics)
        self.get_logger().info(f"classifying {len(self.live.skill_ids)} skills from {p['library']} at {p['rate_hz']} Hz")

    def _on_intake_error(self, text: str) -> None:
        self.get_logger().error(f"wrench sample not classified:\n{text}", throttle_duration_sec=5.0)

    def _on_wrench(self, msg: WrenchStamped, _info: dict | None = None) -> None:
        f, t = msg.wrench.force, msg.wrench.torque
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.samples += 1
        self.last_sample = time.monotonic()
        for r in self.live.push(stamp, (f.x, f.y, f.z, t.x, t.y, t.z)):
            if not r.accepted:
                continue
            out = Classification()
            out.header.stamp = msg.header.stamp
            out.header.frame_id = msg.header.frame_id
            out.best_skill_id = r.best_skill
            out.skill_ids = list(r.skill_ids)
            out.log_likelihoods = [float(x) for x in r.skill_logliks]
            out.tm_log_likelihood = float(r.tm_loglik)
            out.familiar = bool(r.familiar)
            out.margin = float(r.margin)
            out.window_length = int(r.n_window)
            self.pub.publish(out)
            self.published += 1

    def _reload(self) -> tuple[bool, str]:
        try:
            ids = self.live.reload()
        except Exception as exc:  # corrupt or half-written library: keep classifying with the old one
            self.reload_error = str(exc)
            self.get_logger().error(f"library reload failed, keeping the current models: {exc}")
            return False, f"reload failed: {exc}"
        self.reload_error = ""
        self.get_logger().info(f"library reloaded: {len(ids)} skills")
        return True, f"reloaded {len(ids)} skills: {', '.join(ids)}"

    def _poll_library(self) -> None:
        if self.live.changed_on_disk():
            self._reload()

    def _on_reload(self, request, response):
        response.success, response.message = self._reload()
        return response

    def _publish_diagnostics(self) -> None:
        age = time.monotonic() - self.last_sample
        entry = DiagnosticStatus(name="classifier", hardware_id="peghole_classifier")
        if self.intake.failed:
            entry.level = DiagnosticStatus.ERROR
            entry.message = f"wrench intake ended ({self.intake.failure or 'see the log'}): not classifying"
        elif self.reload_error:
            entry.level, entry.message = DiagnosticStatus.WARN, f"last reload failed: {self.reload_error}"
        elif age > self.params["stale_after_s"]:
            entry.level, entry.message = DiagnosticStatus.WARN, f"stale input: no wrench for {age:.1f} s"
        else:
            entry.level, entry.message = DiagnosticStatus.OK, "classifying"
        values = {"samples": self.samples, "classifications": self.published, "reloads": self.live.reloads,
                  "intake_alive": self.intake.alive, "intake_errors": self.intake.errors,
                  "skills": len(self.live.skill_ids), "input_age_s": round(age, 3), **self.live.counters}
        entry.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [entry]
        self.pub_diag.publish(msg)


def main(args: list[str] | None = None) -> int:
    """Entry point of the ``classifier`` console script (ordered shutdown, as the sim bridge)."""
    stop = threading.Event()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    executor = SingleThreadedExecutor()
    node = None
    code = 0
    thread = None
    try:
        node = ClassifierNode()
        executor.add_node(node)

        def spin():
            try:
                executor.spin()
            except (ExternalShutdownException, KeyboardInterrupt):
                pass
            finally:
                stop.set()

        thread = threading.Thread(target=spin, name="executor", daemon=True)
        thread.start()
        node.intake.start()
        priority = node.params["realtime_priority"] if hasattr(node, "params") else 0
        if priority > 0:
            # As the bridge and the skill executor: under competing load the wrench callbacks
            # otherwise queue behind other processes (measured: p99 wrench-to-classification
            # 134 ms on this shared 2-core machine with normal scheduling).
            try:
                why_not = apply_realtime_priority(priority)
            except ValueError as exc:  # outside 1-99
                why_not = f"SCHED_FIFO not applied ({exc}); normal scheduling"
            if why_not:
                node.get_logger().warning(why_not)
            else:
                node.get_logger().info(f"threads run under SCHED_FIFO priority {priority}")
        while not stop.wait(0.2):
            pass
    except Exception as exc:
        print(f"classifier: {exc}", flush=True)
        code = 1
    finally:
        if node is not None:
            node.intake.stop()
        executor.shutdown(timeout_sec=2.0)
        if thread is not None:
            thread.join(5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
