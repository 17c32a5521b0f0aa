"""The sim bridge node: the MuJoCo cell behind the UR driver's, FT300's and camera's topics.

Run it as ``sim_bridge --ros-args --params-file config/sim_bridge.yaml`` (``ros2 run
peghole_sim_bridge sim_bridge ...`` on a full ROS 2 install). Topics and services:

- publishes ``/joint_states``, ``/force_torque_sensor_broadcaster/wrench`` (frame
  tool0_controller), ``/tcp_pose_broadcaster/pose``, ``/speed_scaling_state_broadcaster/speed_scaling``
  (percent), ``/wrist_camera/image_raw`` (rgb8) + ``/wrist_camera/camera_info``,
  ``/hole_pose_estimate`` (the vision stand-in, transient local) and ``/diagnostics``;
- subscribes ``/forward_position_controller/commands`` (6 joint positions) and
  ``/scaled_joint_trajectory_controller/joint_trajectory``;
- serves ``/io_and_status_controller/zero_ftsensor`` (tare) and ``/peghole/reset_episode``.

Threads: the physics runs at the cell's step (1 kHz) in real time on a dedicated thread that
sleeps to absolute deadlines (an rclpy timer drops ticks at these rates) and publishes the
high-rate topics itself; the 500 Hz joint commands are taken on a thread of their own
(:class:`~peghole_dmp.direct_intake.DirectIntake`: an executor callback per command cost about a
quarter of a core); a SingleThreadedExecutor on its own thread serves the other callbacks; a camera
thread hands state snapshots to a render process (MuJoCo's renderer holds the GIL for a whole
frame) so that rendering never delays a physics step. One
lock serialises everything that touches the cell or the setpoint logic.

Joint states and wrench are stamped with the wall-clock time the physics step stands for (its
deadline); consecutive stamps are exactly one publish period apart, so a gap means a lost
message or a skipped step.
"""
from __future__ import annotations

import importlib
import math
import signal
import threading
import time
import traceback
from pathlib import Path
from dataclasses import dataclass

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose as PoseMsg
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from peghole_dmp.direct_intake import DirectIntake
from peghole_interfaces.srv import ResetEpisode
from peghole_sim_bridge.camera import CameraSnapshot, CameraWorker, capture
from peghole_sim_bridge.command_guard import CommandGuard, CommandWatchdog, LogThrottle
from peghole_sim_bridge.motion import HOLD_MODES, SetpointArbiter
from peghole_sim_bridge.ros_processes import apply_realtime_priority
from peghole_sim_bridge.trajectory import (
    TrajectoryPoint,
    TrajectoryRejected,
    plan_joint_trajectory,
    validate_plan,
)

#: Depth of the high-rate topics' queues: at 500 Hz a depth of 10 loses messages (ros2.md).
HIGH_RATE_DEPTH = 100

#: Parameters: name -> (default, description). config/sim_bridge.yaml documents the same.
PARAMETERS: dict[str, tuple[object, str]] = {
    "cell_class": ("peghole_sim_bridge.cell:Cell", "module:Class of the simulated cell (tests may inject a drop-in)"),
    "cell_config": ("", "cell YAML (CellConfig.from_yaml); empty: the package's config/cell.yaml defaults"),
    "initial_shape": ("rect", "shape loaded at start"),
    "initial_seed": (0, "seed of the episode loaded at start"),
    "joint_state_rate_hz": (500.0, "rate of /joint_states (UR driver: 500)"),
    "wrench_rate_hz": (500.0, "rate of the wrench topic (UR driver: 500)"),
    "tcp_pose_rate_hz": (100.0, "rate of /tcp_pose_broadcaster/pose"),
    "speed_scaling_rate_hz": (10.0, "rate of the speed scaling topic"),
    "speed_scaling_percent": (100.0, "speed scaling reported and applied to trajectories (percent, (0, 100])"),
    "hole_estimate_rate_hz": (1.0, "rate of /hole_pose_estimate (also published after every reset)"),
    "camera_enabled": (True, "publish the wrist camera"),
    "camera_rate_hz": (5.0, "rate of /wrist_camera/image_raw and camera_info"),
    "diagnostics_rate_hz": (2.0, "rate of /diagnostics"),
    "command_timeout_s": (0.1, "watchdog: silence of the command stream after which the arm holds (s)"),
    "watchdog_hold": ("current_position", "how the arm holds on timeout: current_position or last_setpoint"),
    "max_command_step_rad": (0.05, "largest allowed jump of a streamed setpoint from the previous one (rad)"),
    "max_joint_velocity_rad_s": ([math.pi, math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi],
                                 "joint speed limits checked on JointTrajectory goals (rad/s)"),
    "reject_log_period_s": (1.0, "at most one log line per rejection reason per period (s)"),
    "realtime_priority": (0, "0: normal scheduling; 1-99: SCHED_FIFO priority for the bridge's threads"),
    "max_lag_s": (0.05, "a physics thread behind its deadlines by more than this drops the lag (s)"),
    "wrench_frame_id": ("tool0_controller", "frame_id of the wrench (as the UR driver)"),
    "base_frame_id": ("base", "frame_id of poses (the UR3 base)"),
}


def _time_msg(stamp_ns: int) -> TimeMsg:
    return TimeMsg(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def _pose_msg(pose) -> PoseMsg:
    """geometry_msgs Pose from a cell Pose (quaternion w, x, y, z)."""
    msg = PoseMsg()
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in pose.pos)
    w, x, y, z = (float(v) for v in pose.quat)
    msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z = w, x, y, z
    return msg


def _yaw_of(orientation) -> float:
    """Yaw about z (rad) of a geometry_msgs Quaternion."""
    o = orientation
    return math.atan2(2.0 * (o.w * o.z + o.x * o.y), 1.0 - 2.0 * (o.y * o.y + o.z * o.z))


def _load_cell_class(spec: str):
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise ValueError(f"cell_class must be 'module:Class', got {spec!r}")
    module = importlib.import_module(module_name)
    return module, getattr(module, class_name)


class RateDivider:
    """Decides at which physics steps a topic of a lower rate is due (no drift, any ratio)."""

    def __init__(self, rate_hz: float, name: str):
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"{name} must be a finite positive rate, got {rate_hz!r}")
        self.period_ns = int(round(1e9 / rate_hz))
        self._next_ns: int | None = None

    def due(self, now_ns: int) -> bool:
        if self._next_ns is None or now_ns - self._next_ns > 10 * self.period_ns:
            self._next_ns = now_ns  # first call, or re-base after a long stall
        if now_ns >= self._next_ns:
            self._next_ns += self.period_ns
            return True
        return False


@dataclass
class _Sample:
    """State read under the lock at one physics step, published after releasing it."""

    stamp_ns: int
    q: np.ndarray | None = None
    qd: np.ndarray | None = None
    effort: np.ndarray | None = None
    wrench: np.ndarray | None = None
    tcp_pose: object = None


class SimBridgeNode(Node):
    """The cell on the UR driver's topics (see the module docstring)."""

    def __init__(self):
        super().__init__("sim_bridge")
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=description))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.params = p
        if p["watchdog_hold"] not in HOLD_MODES:
            raise ValueError(f"watchdog_hold must be one of {HOLD_MODES}, got {p['watchdog_hold']!r}")
        if not (0.0 < float(p["speed_scaling_percent"]) <= 100.0):
            raise ValueError(f"speed_scaling_percent must be in (0, 100], got {p['speed_scaling_percent']!r}")

        module, cell_class = _load_cell_class(p["cell_class"])
        config = self._cell_config(module, p["cell_config"])
        self._physics_error = getattr(module, "PhysicsError", RuntimeError)
        self._command_rejected = getattr(module, "CommandRejected", ValueError)
        self.cell = cell_class(config, shape=p["initial_shape"], seed=int(p["initial_seed"]))
        self.joint_names = list(self.cell.JOINT_NAMES)
        self.shape = p["initial_shape"]
        self.dt = float(self.cell.dt)
        lower, upper = self._joint_limits(module)
        self.joint_lower, self.joint_upper = lower, upper
        self.max_velocity = np.asarray(p["max_joint_velocity_rad_s"], dtype=float)
        if self.max_velocity.shape != (len(self.joint_names),) or np.any(self.max_velocity <= 0):
            raise ValueError(f"max_joint_velocity_rad_s must be {len(self.joint_names)} positive values, got {p['max_joint_velocity_rad_s']!r}")

        self.guard = CommandGuard(lower, upper, float(p["max_command_step_rad"]))
        self.arbiter = SetpointArbiter(self.guard, CommandWatchdog(float(p["command_timeout_s"])),
                                       p["watchdog_hold"], self.cell.joint_positions())
        self._throttle = LogThrottle(float(p["reject_log_period_s"]))
        self._lock = threading.Lock()  # the cell and the arbiter
        self._fault: str | None = None
        self._rebase = threading.Event()
        self._stop = threading.Event()
        # skipped_wrench_samples: wrench samples never published because their steps were
        # skipped (a consumer's sample count against the nominal rate must not count them).
        self._counters = {"physics_steps": 0, "overruns": 0, "skipped_steps": 0, "skipped_wrench_samples": 0,
                          "physics_errors": 0,
                          "cell_rejections": 0, "trajectories_rejected": 0, "resets": 0,
                          "images": 0, "camera_errors": 0, "publish_errors": 0}
        self._max_lag_ns = 0

        depth_high = QoSProfile(depth=HIGH_RATE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                                history=HistoryPolicy.KEEP_LAST)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_joint_states = self.create_publisher(JointState, "/joint_states", depth_high)
        self.pub_wrench = self.create_publisher(WrenchStamped, "/force_torque_sensor_broadcaster/wrench", depth_high)
        self.pub_tcp = self.create_publisher(PoseStamped, "/tcp_pose_broadcaster/pose", 10)
        self.pub_speed = self.create_publisher(Float64, "/speed_scaling_state_broadcaster/speed_scaling", 10)
        self.pub_estimate = self.create_publisher(PoseStamped, "/hole_pose_estimate", latched)
        self.pub_image = self.create_publisher(Image, "/wrist_camera/image_raw", 2)
        self.pub_camera_info = self.create_publisher(CameraInfo, "/wrist_camera/camera_info", 2)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # Taken on a thread of its own: an executor callback per 500 Hz command cost ~25 % of a core.
        self.command_intake = DirectIntake(self, Float64MultiArray, "/forward_position_controller/commands",
                                           depth_high, self._on_command, self._on_intake_error,
                                           name="command-intake")
        self.create_subscription(JointTrajectory, "/scaled_joint_trajectory_controller/joint_trajectory",
                                 self._on_trajectory, 10)
        self.create_service(Trigger, "/io_and_status_controller/zero_ftsensor", self._on_zero_ftsensor)
        self.create_service(ResetEpisode, "/peghole/reset_episode", self._on_reset)
        self.create_timer(1.0 / float(p["speed_scaling_rate_hz"]), self._publish_speed_scaling)
        self.create_timer(1.0 / float(p["hole_estimate_rate_hz"]), self._publish_hole_estimate)
        self.create_timer(1.0 / float(p["diagnostics_rate_hz"]), self._publish_diagnostics)

        self._div_js = RateDivider(float(p["joint_state_rate_hz"]), "joint_state_rate_hz")
        self._div_wrench = RateDivider(float(p["wrench_rate_hz"]), "wrench_rate_hz")
        self._div_tcp = RateDivider(float(p["tcp_pose_rate_hz"]), "tcp_pose_rate_hz")
        self._div_camera = RateDivider(float(p["camera_rate_hz"]), "camera_rate_hz")
        self._camera_enabled = bool(p["camera_enabled"])
        self._snapshot: CameraSnapshot | None = None
        self._snapshot_ready = threading.Condition()
        self._threads: list[threading.Thread] = []
        self.crashed = False
        self._publish_hole_estimate()
        self.get_logger().info(
            f"cell ready: shape {self.shape}, physics {1.0 / self.dt:.0f} Hz, joint states "
            f"{p['joint_state_rate_hz']:g} Hz, wrench {p['wrench_rate_hz']:g} Hz, watchdog {p['command_timeout_s']:g} s"
        )

    # ------------------------------------------------------------------ setup helpers
    @staticmethod
    def _cell_config(module, path: str):
        """The CellConfig from ``path``, or from the package's config/cell.yaml when empty."""
        if path:
            return module.CellConfig.from_yaml(path)
        default = getattr(module, "DEFAULT_CELL_YAML", None)
        if default is not None and hasattr(module, "CellConfig") and Path(default).exists():
            return module.CellConfig.from_yaml(default)
        return None  # the class's own defaults

    def _joint_limits(self, module) -> tuple[np.ndarray, np.ndarray]:
        """The cell's joint limits (the module's JOINT_LOWER/JOINT_UPPER when it has them)."""
        lower = getattr(module, "JOINT_LOWER", None)
        upper = getattr(module, "JOINT_UPPER", None)
        if lower is None or upper is None:
            n = len(self.joint_names)
            return np.full(n, -2 * math.pi), np.full(n, 2 * math.pi)
        return np.asarray(lower, dtype=float).copy(), np.asarray(upper, dtype=float).copy()

    def start(self) -> None:
        """Start the physics and render threads."""
        self._threads = [threading.Thread(target=self._physics_loop, name="physics", daemon=True)]
        if self._camera_enabled:
            self._threads.append(threading.Thread(target=self._render_loop, name="camera", daemon=True))
        for t in self._threads:
            t.start()
        self.command_intake.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop and join the worker threads (before the node is destroyed)."""
        self._stop.set()
        if not self.command_intake.stop(timeout):
            self.get_logger().error(f"thread {self.command_intake.name} did not stop within {timeout} s")
        with self._snapshot_ready:
            self._snapshot_ready.notify_all()
        for t in self._threads:
            t.join(timeout)
            if t.is_alive():
                self.get_logger().error(f"thread {t.name} did not stop within {timeout} s")

    # ------------------------------------------------------------------ physics thread
    def _physics_loop(self) -> None:
        try:
            self._run_physics()
        except Exception:  # a bug here must not leave a silently frozen cell behind
            self.get_logger().fatal("physics thread crashed:\n" + traceback.format_exc())
            self.crashed = True
            self._stop.set()
            rclpy.try_shutdown(context=self.context)

    def _run_physics(self) -> None:
        period_ns = int(round(self.dt * 1e9))
        max_lag_ns = int(float(self.params["max_lag_s"]) * 1e9)
        wall_offset_ns = time.time_ns() - time.monotonic_ns()
        deadline = time.monotonic_ns() + period_ns
        while not self._stop.is_set():
            now = time.monotonic_ns()
            if now < deadline:
                time.sleep((deadline - now) * 1e-9)
                continue
            lag = now - deadline
            if self._rebase.is_set():
                # A reset held the lock for a while: restart the clock instead of racing.
                self._rebase.clear()
                deadline = now
                wall_offset_ns = time.time_ns() - time.monotonic_ns()
            elif lag > max_lag_ns:
                self._counters["overruns"] += 1
                self._counters["skipped_steps"] += lag // period_ns
                self._counters["skipped_wrench_samples"] += int(
                    lag * 1e-9 * float(self.params["wrench_rate_hz"]))
                self._max_lag_ns = max(self._max_lag_ns, lag)
                emit, suppressed = self._throttle.allow("overrun", time.monotonic())
                if emit:
                    self.get_logger().warning(
                        f"physics fell {lag * 1e-6:.1f} ms behind real time: dropped {lag // period_ns} steps"
                        + (f" ({suppressed} more overruns since the last report)" if suppressed else "")
                    )
                deadline = now
            else:
                self._max_lag_ns = max(self._max_lag_ns, lag)
            sample = self._tick(deadline, deadline + wall_offset_ns)
            self._publish_sample(sample)
            deadline += period_ns

    def _tick(self, mono_ns: int, stamp_ns: int) -> _Sample:
        """One physics step under the lock; returns what is due for publishing."""
        sample = _Sample(stamp_ns)
        with self._lock:
            cell = self.cell
            if self._fault is None:
                result = self.arbiter.tick(mono_ns * 1e-9, self.dt, cell.joint_positions(),
                                           float(self.params["speed_scaling_percent"]) / 100.0)
                if result.watchdog_tripped:
                    self.get_logger().warning(
                        f"command stream silent for more than {self.arbiter.watchdog.timeout_s:g} s: "
                        f"holding {self.arbiter.hold_mode.replace('_', ' ')} until commands resume"
                    )
                try:
                    if result.setpoint is not None:
                        cell.command_joint_positions(result.setpoint)
                    cell.step(1)
                    self._counters["physics_steps"] += 1
                except self._physics_error as exc:
                    self._enter_fault(str(exc))
                except self._command_rejected as exc:
                    # The guard should have caught it; hold rather than apply anything else.
                    self._counters["cell_rejections"] += 1
                    self.get_logger().error(f"cell rejected a setpoint the guard passed: {exc}; holding")
                    self.arbiter.reset(cell.joint_positions())
            if self._div_js.due(mono_ns):
                sample.q, sample.qd, sample.effort = cell.joint_positions(), cell.joint_velocities(), cell.joint_efforts()
            if self._div_wrench.due(mono_ns):
                sample.wrench = cell.wrench()
            if self._div_tcp.due(mono_ns):
                sample.tcp_pose = cell.tcp_pose()
            if self._camera_enabled and self._div_camera.due(mono_ns):
                snapshot = capture(cell.model, cell.data, stamp_ns)
                with self._snapshot_ready:
                    self._snapshot = snapshot
                    self._snapshot_ready.notify()
        return sample

    def _enter_fault(self, why: str) -> None:
        """Stop stepping and hold after a PhysicsError; only a reset clears it (lock held)."""
        self._fault = why
        self._counters["physics_errors"] += 1
        self.get_logger().error(
            f"PHYSICS ERROR: {why}. The simulation is stopped and the arm held; "
            f"call /peghole/reset_episode to continue."
        )

    def _publish_sample(self, s: _Sample) -> None:
        try:
            stamp = _time_msg(s.stamp_ns)
            if s.q is not None:
                js = JointState()
                js.header.stamp = stamp
                js.name = self.joint_names
                js.position, js.velocity, js.effort = s.q.tolist(), s.qd.tolist(), s.effort.tolist()
                self.pub_joint_states.publish(js)
            if s.wrench is not None:
                w = WrenchStamped()
                w.header.stamp = stamp
                w.header.frame_id = self.params["wrench_frame_id"]
                f, m = w.wrench.force, w.wrench.torque
                f.x, f.y, f.z, m.x, m.y, m.z = (float(v) for v in s.wrench)
                self.pub_wrench.publish(w)
            if s.tcp_pose is not None:
                ps = PoseStamped()
                ps.header.stamp = stamp
                ps.header.frame_id = self.params["base_frame_id"]
                ps.pose = _pose_msg(s.tcp_pose)
                self.pub_tcp.publish(ps)
        except Exception as exc:  # context shut down under us while stopping
            if self._stop.is_set() or not self.context.ok():
                self._stop.set()
                return
            self._counters["publish_errors"] += 1
            raise exc

    # ------------------------------------------------------------------ camera thread
    def _render_loop(self) -> None:
        info = self.cell.camera_info()
        worker = None
        try:
            worker = CameraWorker(info.get("frame_id", "wrist_camera"), int(info["width"]), int(info["height"]))
            while not self._stop.is_set():
                with self._snapshot_ready:
                    while self._snapshot is None and not self._stop.is_set():
                        self._snapshot_ready.wait(0.5)
                    snapshot, self._snapshot = self._snapshot, None
                if snapshot is None:
                    continue
                image = worker.render(snapshot)
                self._publish_image(image, snapshot.stamp_ns, info)
        except Exception as exc:
            if not (self._stop.is_set() or not self.context.ok()):
                self._counters["camera_errors"] += 1
                self.get_logger().error(f"wrist camera failed, no more images: {exc!r}")
        finally:
            if worker is not None:
                worker.close()

    def _publish_image(self, image: np.ndarray, stamp_ns: int, info: dict) -> None:
        stamp = _time_msg(stamp_ns)
        frame = info.get("frame_id", "wrist_camera")
        msg = Image()
        msg.header.stamp, msg.header.frame_id = stamp, frame
        msg.height, msg.width = int(image.shape[0]), int(image.shape[1])
        msg.encoding, msg.is_bigendian, msg.step = "rgb8", 0, int(image.shape[1] * 3)
        msg.data = image.tobytes()
        ci = CameraInfo()
        ci.header.stamp, ci.header.frame_id = stamp, frame
        ci.width, ci.height = int(info["width"]), int(info["height"])
        fx, fy, cx, cy = (float(info[k]) for k in ("fx", "fy", "cx", "cy"))
        ci.distortion_model = "plumb_bob"
        ci.d = [0.0] * 5
        ci.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
        ci.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        ci.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        self.pub_image.publish(msg)
        self.pub_camera_info.publish(ci)
        self._counters["images"] += 1

    # ------------------------------------------------------------------ callbacks
    def _log_rejection(self, kind: str, reason: str) -> None:
        emit, suppressed = self._throttle.allow(kind, time.monotonic())
        if emit:
            extra = f" ({suppressed} more rejected for this reason since the last report)" if suppressed else ""
            self.get_logger().warning(f"rejected command ({kind}): {reason}{extra}")

    def _on_intake_error(self, text: str) -> None:
        self.get_logger().error(f"joint command not handled:\n{text}", throttle_duration_sec=5.0)

    def _on_command(self, msg: Float64MultiArray, _info: dict | None = None) -> None:
        with self._lock:
            if self._fault is not None:
                verdict = self.guard.reject_faulted(f"physics error, reset required: {self._fault}")
            else:
                verdict = self.arbiter.submit_stream(msg.data, time.monotonic())
        if not verdict.accepted:
            self._log_rejection(verdict.kind, verdict.reason)

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        points = [
            TrajectoryPoint(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9,
                            list(p.positions), list(p.velocities), list(p.accelerations))
            for p in msg.points
        ]
        stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        delay = max(0.0, stamp_s - time.time()) if stamp_s > 0.0 else 0.0
        with self._lock:
            start = self.arbiter.setpoint.copy()
            fault = self._fault
        try:
            if fault is not None:
                raise TrajectoryRejected(f"physics error, reset required: {fault}")
            plan = plan_joint_trajectory(msg.joint_names, self.joint_names, points, start)
            validate_plan(plan, start, self.dt, self.joint_lower, self.joint_upper, self.max_velocity)
        except TrajectoryRejected as exc:
            self._counters["trajectories_rejected"] += 1
            self._log_rejection("trajectory", str(exc))
            return
        with self._lock:
            if not np.allclose(self.arbiter.setpoint, start, atol=1e-9, rtol=0.0):
                # The setpoint moved while we validated (stream still running): re-plan from it.
                start = self.arbiter.setpoint.copy()
                try:
                    plan = plan_joint_trajectory(msg.joint_names, self.joint_names, points, start)
                    validate_plan(plan, start, self.dt, self.joint_lower, self.joint_upper, self.max_velocity)
                except TrajectoryRejected as exc:
                    self._counters["trajectories_rejected"] += 1
                    self._log_rejection("trajectory", str(exc))
                    return
            self.arbiter.start_trajectory(plan, delay)
        self.get_logger().info(
            f"executing trajectory: {len(points)} points, {plan.duration:.3f} s, {plan.interpolation} interpolation"
        )

    def _on_zero_ftsensor(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            self.cell.zero_ft_sensor()
        response.success, response.message = True, "force/torque sensor zeroed"
        return response

    def _on_reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        shape = request.shape or self.shape
        hole_xy_yaw = None
        if request.use_hole_pose:
            pos = request.hole_pose.position
            hole_xy_yaw = (pos.x, pos.y, _yaw_of(request.hole_pose.orientation))
        with self._lock:
            try:
                if request.use_start_offset:
                    if hole_xy_yaw is not None:
                        raise ValueError("use_start_offset and use_hole_pose cannot be combined")
                    if not (0.0 <= request.start_radius <= 0.03) or not np.isfinite(request.start_azimuth):
                        raise ValueError(f"start offset must be finite with radius in [0, 0.03] m, got "
                                         f"{request.start_radius} m at {request.start_azimuth} rad")
                    info = self.cell.reset_offset_from_hole(shape, int(request.seed), float(request.start_azimuth),
                                                            float(request.start_radius))
                else:
                    info = self.cell.reset(shape=shape, seed=int(request.seed), hole_xy_yaw=hole_xy_yaw)
            except Exception as exc:  # bad shape name, unreachable pose, ...: report, keep the old episode
                response.success = False
                response.message = f"reset refused: {exc}"
                response.shape = self.shape
                self.get_logger().warning(response.message)
                return response
            self.shape = shape
            self._fault = None
            self.arbiter.reset(self.cell.joint_positions())
            self._counters["resets"] += 1
            self._rebase.set()
        response.success = True
        response.shape = shape
        response.hole_pose = _pose_msg(info.hole_pose)
        response.hole_pose_estimate = _pose_msg(info.hole_pose_estimate)
        response.message = f"episode reset: shape {shape}, seed {request.seed}"
        self.get_logger().info(response.message)
        self._publish_hole_estimate()
        return response

    # ------------------------------------------------------------------ low-rate topics
    def _publish_speed_scaling(self) -> None:
        self.pub_speed.publish(Float64(data=float(self.params["speed_scaling_percent"])))

    def _publish_hole_estimate(self) -> None:
        with self._lock:
            estimate = self.cell.hole_pose_estimate
        msg = PoseStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.params["base_frame_id"]
        msg.pose = _pose_msg(estimate)
        self.pub_estimate.publish(msg)

    def status(self) -> dict:
        """Counters and state, as reported on /diagnostics."""
        with self._lock:
            status = dict(self._counters)
            status.update(
                mode=self.arbiter.mode, fault=self._fault or "", shape=self.shape,
                commands_accepted=self.guard.accepted, commands_rejected=self.guard.rejected_total,
                watchdog_trips=self.arbiter.watchdog.trips,
                trajectories_accepted=self.arbiter.counters.trajectories_accepted,
                trajectories_completed=self.arbiter.counters.trajectories_completed,
                trajectories_preempted=self.arbiter.counters.trajectories_preempted,
                max_lag_ms=round(self._max_lag_ns * 1e-6, 3),
                command_intake_alive=self.command_intake.alive, command_intake_errors=self.command_intake.errors,
                # Ground truth a simulator can give (a fixture would measure it on a real cell):
                max_penetration_mm=round(self.cell.max_penetration_m * 1e3, 4),
                insertion_depth_mm=round(self.cell.insertion_depth_m() * 1e3, 3),
                hole_depth_mm=round(self.cell.spec.depth * 1e3, 3),
            )
            status.update({f"rejected_{k}": v for k, v in self.guard.rejected.items()})
        return status

    def _publish_diagnostics(self) -> None:
        status = self.status()
        entry = DiagnosticStatus(name="sim_bridge: cell", hardware_id="mujoco_ur3")
        if status["fault"]:
            entry.level, entry.message = DiagnosticStatus.ERROR, f"physics error: {status['fault']}"
        elif self.command_intake.failed:
            entry.level = DiagnosticStatus.ERROR
            entry.message = f"joint command intake ended ({self.command_intake.failure or 'see the log'}): holding"
        elif status["mode"] == "hold" and status["watchdog_trips"]:
            entry.level, entry.message = DiagnosticStatus.WARN, "holding (command stream stopped or trajectory done)"
        else:
            entry.level, entry.message = DiagnosticStatus.OK, f"running ({status['mode']})"
        entry.values = [KeyValue(key=k, value=str(v)) for k, v in status.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [entry]
        self.pub_diag.publish(msg)


def _spin(executor: SingleThreadedExecutor, stop: threading.Event) -> None:
    try:
        executor.spin()
    except (ExternalShutdownException, KeyboardInterrupt):
        pass
    finally:
        stop.set()  # however spinning ended, the main thread cleans up


def main(args: list[str] | None = None) -> int:
    """Entry point of the ``sim_bridge`` console script.

    SIGINT/SIGTERM only set an event; the main thread then stops the physics and publishing
    threads, the executor and rclpy, in that order. rclpy's own signal handlers are not
    installed: with them (a KeyboardInterrupt raised in the main thread while other threads
    run) the process aborted at exit now and then ("terminate called without an active
    exception", exit -6, measured after long recordings).
    """
    stop = threading.Event()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node: SimBridgeNode | None = None
    executor = SingleThreadedExecutor()
    spin_thread: threading.Thread | None = None
    crashed = False
    try:
        node = SimBridgeNode()
        executor.add_node(node)
        spin_thread = threading.Thread(target=_spin, args=(executor, stop), name="executor", daemon=True)
        spin_thread.start()
        node.start()
        priority = int(node.params["realtime_priority"])
        if priority > 0:
            why_not = apply_realtime_priority(priority)
            if why_not:
                node.get_logger().warning(why_not)
            else:
                node.get_logger().info(f"threads run under SCHED_FIFO priority {priority}")
        while not stop.wait(0.2) and not node._stop.is_set():
            pass
    except Exception as exc:  # bad parameters or a failed start: say why, exit non-zero
        print(f"sim_bridge: {exc}", flush=True)
        crashed = True
    finally:
        if node is not None:
            node.stop()  # physics, publishing and camera threads first
        executor.shutdown(timeout_sec=2.0)
        if spin_thread is not None:
            spin_thread.join(5.0)  # before the node is destroyed, or the process aborts at exit
        crashed = crashed or (node is not None and node.crashed)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 1 if crashed else 0


if __name__ == "__main__":
    raise SystemExit(main())
