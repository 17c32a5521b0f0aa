"""The teaching stand-in over topics: the scripted hand drives the arm through the bridge.

The same :class:`~peghole_sim_bridge.teacher.ScriptedTeacher` as in process, but it reads
``/joint_states`` and the wrench topic and streams ``/forward_position_controller/commands`` at
500 Hz from a thread that sleeps to absolute deadlines, exactly as it would against the real UR
driver. Episodes are set up with the bridge's reset service (the person sees the true hole,
which the service returns; the peg's yaw comes from the vision estimate).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64MultiArray

from peghole_dmp.direct_intake import NeverExecuted
from peghole_dmp.kinematics import flange_transform
from peghole_interfaces.srv import ResetEpisode
from peghole_sim_bridge.model import tcp_offset
from peghole_sim_bridge.shapes import ShapeCatalogue
from peghole_sim_bridge.teacher import CONTROL_DT, Observation, ScriptedTeacher, TeachingPlan
from peghole_sim_bridge.teaching import SUCCESS_CRITERION

JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")


@dataclass
class GraphEpisode:
    shape: str
    seed: int
    success: bool
    reason: str
    duration_s: float
    max_force_n: float
    max_penetration_mm: float
    insertion_depth_mm: float
    trace: dict
    camera_at_contact: np.ndarray | None = None
    #: The direction asked for (deg, hole frame; None when none was), whether it was staged
    #: (by the reset service's start offset), and the azimuth (deg, hole frame, in [0, 360))
    #: of the peg's actual start offset from the true hole centre.
    direction_deg: float | None = None
    direction_staged: bool = False
    start_azimuth_deg: float = float("nan")


def _yaw(q) -> float:
    return float(np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z)))


def _never_called(_msg) -> None:  # pragma: no cover - the image subscription is taken directly
    pass


class TeacherClient(Node):
    """A node that runs teaching episodes against the bridge (or a real cell's topics)."""

    def __init__(self, shapes_yaml: str | None = None):
        super().__init__("sim_teacher")
        self.catalogue = ShapeCatalogue.from_yaml(shapes_yaml) if shapes_yaml else ShapeCatalogue.from_yaml()
        qos = QoSProfile(depth=50)
        self._lock = threading.Lock()
        self._q = None
        self._q_stamp = 0.0
        self._wrench = None
        self._diag = {}
        self.create_subscription(JointState, "/joint_states", self._on_joints, qos)
        self.create_subscription(WrenchStamped, "/force_torque_sensor_broadcaster/wrench", self._on_wrench, qos)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        # Taken only when an episode wants its picture (latest_image), never by the executor: run
        # as a callback, every 5 Hz frame cost this process's spin thread enough GIL time to starve
        # the hand's 500 Hz loop (measured on the graph with the camera on, a quiet machine: 0 of 4
        # rect and star episodes, hand-loop gaps up to 100 ms, 66-186 N; not subscribed, 4 of 4).
        self.sub_image = self.create_subscription(Image, "/wrist_camera/image_raw", _never_called, 2,
                                                  callback_group=NeverExecuted())
        self.pub = self.create_publisher(Float64MultiArray, "/forward_position_controller/commands", qos)
        self.reset_client = self.create_client(ResetEpisode, "/peghole/reset_episode")

    # ------------------------------------------------------------------ callbacks
    def _on_joints(self, msg: JointState) -> None:
        try:
            q = np.array([msg.position[list(msg.name).index(n)] for n in JOINTS])
        except ValueError:
            return
        with self._lock:
            self._q, self._q_stamp = q, time.monotonic()

    def _on_wrench(self, msg: WrenchStamped) -> None:
        f, t = msg.wrench.force, msg.wrench.torque
        with self._lock:
            self._wrench = np.array([f.x, f.y, f.z, t.x, t.y, t.z])

    def latest_image(self) -> np.ndarray | None:
        """The newest rgb8 wrist-camera frame queued for this node (height, width, 3), or None."""
        newest = None
        try:
            with self.sub_image.handle:
                while True:
                    taken = self.sub_image.handle.take_message(Image, False)
                    if taken is None:
                        break
                    newest = taken[0]
        except InvalidHandle:
            return None
        if newest is None or newest.encoding != "rgb8":
            return None
        return np.frombuffer(bytes(newest.data), dtype=np.uint8).reshape(newest.height, newest.width, 3).copy()

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.startswith("sim_bridge"):
                with self._lock:
                    self._diag = {kv.key: kv.value for kv in st.values}

    # ------------------------------------------------------------------ helpers
    def wait_ready(self, timeout: float = 20.0) -> None:
        """Wait until the bridge's topics and reset service are matched and flowing."""
        if not self.reset_client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError("reset service /peghole/reset_episode not available")
        t0 = time.monotonic()
        while self.pub.get_subscription_count() < 1 or self._q is None or self._wrench is None:
            if time.monotonic() - t0 > timeout:
                raise TimeoutError("bridge topics not flowing (joint states, wrench, command subscriber)")
            time.sleep(0.02)

    def _diagnostics_after(self, t: float, timeout: float = 3.0) -> dict:
        """The first diagnostics snapshot received after monotonic time ``t``."""
        start = time.monotonic()
        while time.monotonic() - start < timeout:
            with self._lock:
                d = dict(self._diag)
            if d and time.monotonic() - t > 0.6:  # diagnostics publish at 2 Hz
                return d
            time.sleep(0.05)
        return self._diag

    def run_episode(self, shape: str, seed: int, timeout_s: float = 35.0, direction_deg: float | None = None,
                    on_phase: Callable[[str, str, int], None] | None = None) -> GraphEpisode:
        """Run one teaching episode through the bridge in real time.

        Parameters
        ----------
        direction_deg : float, optional
            Direction (deg, hole frame) of the peg's start offset from the true hole to
            demonstrate from: staged by the reset service 5-10 mm toward it (with the same
            seeded draws as the in-process runner, peghole_sim_bridge.teaching), so the
            teacher leads with the corner facing the hole, at direction + 180 deg.
        on_phase : callable, optional
            ``on_phase(phase, skill, stamp_ns)`` when the teacher enters a phase (the first call
            is "approach"), from the control loop: it must return quickly. ``skill`` is
            "hole_search", "peg_insertion" or ""; ``stamp_ns`` is wall-clock time.
        """
        if direction_deg is not None and not np.isfinite(direction_deg):
            raise ValueError(f"direction_deg must be a finite angle (deg), got {direction_deg!r}")
        spec = self.catalogue[shape]
        rng = np.random.default_rng([seed, 0x7EAC])
        req = ResetEpisode.Request(shape=shape, use_hole_pose=False, seed=int(seed))
        if direction_deg is not None:
            req.use_start_offset = True
            req.start_azimuth = float(np.radians(direction_deg + rng.uniform(-8, 8)))
            req.start_radius = float(rng.uniform(5.0, 10.0) * 1e-3)
        future = self.reset_client.call_async(req)
        t0 = time.monotonic()
        while not future.done():
            if time.monotonic() - t0 > 10.0:
                raise TimeoutError("reset service did not answer")
            time.sleep(0.005)
        res = future.result()
        if not res.success:
            raise RuntimeError(f"reset refused: {res.message}")
        t_reset = time.monotonic()
        while True:  # joint states from after the reset
            with self._lock:
                stamp, q = self._q_stamp, self._q
            if stamp > t_reset + 0.05:
                break
            time.sleep(0.005)
        hole = res.hole_pose.position
        plan = TeachingPlan.sample(rng, hole_xy=np.array([hole.x, hole.y]), yaw=_yaw(res.hole_pose_estimate.orientation))
        staged = direction_deg is not None
        if staged:
            plan = replace(plan, keep_offset=True)  # demonstrate the slide from the staged offset
        tcp = np.eye(4)
        tcp[2, 3] = tcp_offset(spec)
        # Where the peg really starts, seen from the true hole in the hole's frame: the label
        # to trust when the requested direction could not be staged.
        offset = (flange_transform(q) @ tcp)[:2, 3] - np.array([hole.x, hole.y])
        start_azimuth = float(np.degrees(np.arctan2(offset[1], offset[0]) - _yaw(res.hole_pose.orientation)) % 360.0)
        teacher = ScriptedTeacher(spec, plan, tcp, plate_top_z=hole.z, rng=np.random.default_rng([seed, 0x7EAD]),
                                  late_sensor=True)  # over topics it feels the wrench 5-10 ms late
        trace = {"t": [], "phase": [], "fz": [], "tip_z": []}
        max_force = 0.0
        image = None
        start = time.monotonic()
        next_tick = start
        msg = Float64MultiArray()
        last_phase = None
        while not teacher.done:
            now = time.monotonic()
            if now - start > timeout_s:
                teacher.reason = f"timeout after {timeout_s:.0f} s in phase {teacher.phase}"
                break
            with self._lock:
                q, w = self._q.copy(), self._wrench.copy()
                fault = self._diag.get("fault", "") if now - start > 1.0 else ""
            if fault:  # the bridge froze the physics: stop commanding, report it
                teacher.reason = f"physics error reported by the bridge: {fault}"
                break
            max_force = max(max_force, float(np.linalg.norm(w[:3])))
            q_cmd, _ = teacher.tick(Observation(now - start, q, w))
            if on_phase is not None and teacher.phase != last_phase:
                last_phase = teacher.phase
                on_phase(teacher.phase, teacher.skill or "", time.time_ns())
            if image is None and teacher.phase == "tilt":
                image = self.latest_image()
            msg.data = [float(x) for x in q_cmd]
            self.pub.publish(msg)
            trace["t"].append(now - start)
            trace["phase"].append(teacher.phase)
            trace["fz"].append(float(w[2]))
            next_tick += CONTROL_DT
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_tick = time.monotonic()  # behind: do not try to catch up in a burst
        # Hold the final setpoint briefly, then read the bridge's measurements.
        hold_until = time.monotonic() + 0.3
        while time.monotonic() < hold_until:
            self.pub.publish(msg)
            time.sleep(CONTROL_DT)
        diag = self._diagnostics_after(time.monotonic())
        depth = float(diag.get("insertion_depth_mm", "nan"))
        pen = float(diag.get("max_penetration_mm", "nan"))
        fault = diag.get("fault", "")
        success = teacher.phase == "done" and not fault and depth >= spec.depth * 1e3 - 1.0
        reason = fault or teacher.reason or ("" if success else f"depth {depth:.2f} mm of {spec.depth * 1e3:.0f}")
        return GraphEpisode(shape, seed, success, reason, time.monotonic() - start, max_force, pen, depth,
                            {k: np.asarray(v) for k, v in trace.items()}, image,
                            None if direction_deg is None else float(direction_deg), staged, start_azimuth)


class SpinningNode:
    """Context manager: init rclpy, spin the node in its own thread, shut down cleanly."""

    def __init__(self, node_factory):
        self.node_factory = node_factory

    def __enter__(self):
        rclpy.init()
        self.node = self.node_factory()
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        return self.node

    def _spin(self):
        try:
            self.executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass

    def __exit__(self, *exc):
        self.executor.shutdown()
        self.thread.join(timeout=5.0)  # join before destroying the node (else abort at exit)
        self.node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


__all__ = ["TeacherClient", "SpinningNode", "GraphEpisode", "SUCCESS_CRITERION"]
