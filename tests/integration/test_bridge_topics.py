"""The sim bridge over real topics: a real `sim_bridge` process (real MuJoCo cell), a test client.

One bridge process serves the whole module (starting it costs about a second); every test
begins with a reset-episode call, so tests do not depend on each other's state. Timings are
checked against diagnostics counters and message stamps rather than sleeps where possible.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image, JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402
from builtin_interfaces.msg import Duration  # noqa: E402

from peghole_interfaces.srv import ResetEpisode  # noqa: E402

COMMAND_RATE_HZ = 500.0
WATCHDOG_TIMEOUT_S = 0.1
MAX_STEP_RAD = 0.05


class Bridge:
    """The bridge process plus the test client's publishers, subscriptions and service clients."""

    def __init__(self, graph):
        self.graph = graph
        self.process = graph.start("sim_bridge", "sim_bridge", "sim_bridge.yaml",
                                   parameters={"command_timeout_s": WATCHDOG_TIMEOUT_S,
                                               "max_command_step_rad": MAX_STEP_RAD})
        c = graph.client
        self.client = c
        self.joint_states = c.collect(JointState, "/joint_states", keep=5000)
        self.wrench = c.collect(WrenchStamped, "/force_torque_sensor_broadcaster/wrench", keep=5000)
        self.diagnostics = c.collect(DiagnosticArray, "/diagnostics", depth=10, keep=100)
        self.estimate = c.collect(PoseStamped, "/hole_pose_estimate", depth=5, keep=50)
        self.commands = c.publisher(Float64MultiArray, "/forward_position_controller/commands", depth=100)
        self.trajectory = c.publisher(JointTrajectory, "/scaled_joint_trajectory_controller/joint_trajectory", depth=10)
        self.reset_client = c.client(ResetEpisode, "/peghole/reset_episode", timeout=15.0)
        self.zero_client = c.client(Trigger, "/io_and_status_controller/zero_ftsensor")
        c.wait_for_subscribers(self.commands, timeout=10.0)
        c.wait_for_subscribers(self.trajectory, timeout=10.0)
        for collector in (self.joint_states, self.wrench, self.diagnostics, self.estimate):
            c.wait_for_publishers(collector, timeout=10.0)
        self.joint_states.wait_for(timeout=10.0, what="first joint state")

    # ------------------------------------------------------------------ helpers
    def reset(self, shape: str = "rect", seed: int = 1, hole_xy_yaw=None) -> ResetEpisode.Response:
        request = ResetEpisode.Request(shape=shape, seed=seed)
        if hole_xy_yaw is not None:
            x, y, yaw = hole_xy_yaw
            request.use_hole_pose = True
            request.hole_pose.position.x, request.hole_pose.position.y = x, y
            request.hole_pose.orientation.w, request.hole_pose.orientation.z = math.cos(yaw / 2), math.sin(yaw / 2)
        called_ns = time.time_ns()
        response = self.client.call(self.reset_client, request, timeout=10.0)
        if response.success:
            # Wait for a state of the new episode, so later reads are not from the old one.
            self.joint_states.wait_for(lambda m: _stamp_ns(m) > called_ns, timeout=5.0, what="state after reset")
        return response

    def position(self) -> np.ndarray:
        """Joint positions of a joint state published after this call."""
        now = time.time_ns()
        msg = self.joint_states.wait_for(lambda m: _stamp_ns(m) > now, timeout=5.0, what="fresh joint state")
        return np.array(msg.position)

    def wait_for_states(self, n: int, newer_than_ns: int, what: str, timeout: float = 10.0) -> None:
        """Wait for ``n`` joint states stamped after ``newer_than_ns``: ``n`` publish periods the
        bridge simulated (at 500 Hz, 2 ms each; skipped steps publish nothing), however late."""
        seen = []

        def nth(msg) -> bool:
            if _stamp_ns(msg) > newer_than_ns:
                seen.append(msg)
            return len(seen) >= n

        self.joint_states.wait_for(nth, timeout=timeout, what=what)

    def states_since(self, t_ns: int) -> list[JointState]:
        return [m for m in self.joint_states.snapshot() if _stamp_ns(m) > t_ns]

    def send(self, values) -> None:
        self.commands.publish(Float64MultiArray(data=[float(v) for v in values]))

    def stream(self, setpoint_at, duration_s: float) -> None:
        """Publish ``setpoint_at(t)`` at the command rate for ``duration_s`` (absolute deadlines)."""
        period = 1.0 / COMMAND_RATE_HZ
        start = time.monotonic()
        k = 0
        while True:
            t = k * period
            if t > duration_s:
                return
            delay = start + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.send(setpoint_at(t))
            k += 1

    def stream_in_background(self, setpoint_now):
        """Publish ``setpoint_now()`` at the command rate from a thread; returns a stop function."""
        stop = threading.Event()

        def run():
            period = 1.0 / COMMAND_RATE_HZ
            start = time.monotonic()
            k = 0
            while not stop.is_set():
                delay = start + k * period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self.send(setpoint_now())
                k += 1

        thread = threading.Thread(target=run, daemon=True)
        thread.start()

        def stop_streaming():
            stop.set()
            thread.join(5.0)

        return stop_streaming

    def status(self, newer_than_ns: int | None = None, predicate=lambda s: True, timeout: float = 5.0) -> dict:
        """Bridge counters from a /diagnostics message stamped after ``newer_than_ns``."""
        after = time.time_ns() if newer_than_ns is None else newer_than_ns
        found = {}

        def match(msg):
            if _stamp_ns(msg) <= after:
                return False
            values = _diag_values(msg)
            if predicate(values):
                found.update(values)
                return True
            return False

        self.diagnostics.wait_for(match, timeout=timeout, what="matching diagnostics")
        return found


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _diag_values(msg: DiagnosticArray) -> dict:
    values = {}
    for kv in msg.status[0].values:
        try:
            values[kv.key] = int(kv.value)
        except ValueError:
            try:
                values[kv.key] = float(kv.value)
            except ValueError:
                values[kv.key] = kv.value
    return values


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


@pytest.fixture(scope="module")
def bridge(ros_graph_module):
    return Bridge(ros_graph_module)


# ---------------------------------------------------------------------------- tests
def test_streamed_commands_move_the_arm(bridge):
    bridge.reset("rect", seed=1)
    q0 = bridge.position()
    amplitude, ramp_s = 0.12, 0.6  # wrist_3: 0.2 rad/s, 0.4 mrad per command

    def setpoint(t):
        q = q0.copy()
        q[5] += amplitude * min(t / ramp_s, 1.0)
        return q

    t_start = time.time_ns()
    bridge.stream(setpoint, ramp_s + 0.3)
    q_end = bridge.position()
    assert q_end[5] - q0[5] == pytest.approx(amplitude, abs=2e-3)
    np.testing.assert_allclose(q_end[:5], q0[:5], atol=2e-3)
    # The joint followed the ramp on the way, not only at the end: many intermediate positions,
    # in order. (Not tied to wall-clock windows: a loaded machine may start the stream late.)
    states = bridge.states_since(t_start)
    progress = np.array([m.position[5] - q0[5] for m in states])
    intermediate = progress[(progress > 0.1 * amplitude) & (progress < 0.9 * amplitude)]
    assert len(intermediate) >= 50, f"only {len(intermediate)} joint states during the ramp"
    assert np.all(np.diff(intermediate) > -2e-4), "the joint moved backwards during the ramp"


def test_watchdog_holds_when_commands_stop(bridge):
    bridge.reset("rect", seed=2)
    q0 = bridge.position()
    before = bridge.status()
    speed = 0.3  # rad/s on wrist_3, stopped abruptly mid-motion

    def setpoint(t):
        q = q0.copy()
        q[5] += speed * t
        return q

    bridge.stream(setpoint, 0.3)
    status = bridge.status(predicate=lambda s: s["watchdog_trips"] > before["watchdog_trips"], timeout=5.0)
    assert status["mode"] == "hold"
    # Once held, the arm stays still: compare states well after the trip. The stop transient
    # settles in simulated time: counted in joint states (one per 2 ms simulated), not slept for
    # (a loaded machine makes the bridge skip steps: a wall-clock wait may hold fewer of them).
    bridge.wait_for_states(150, newer_than_ns=time.time_ns(), what="0.3 s of held joint states")
    q_a = bridge.position()
    t_a = time.time_ns()
    bridge.joint_states.wait_for(lambda m: _stamp_ns(m) > t_a + 400_000_000, timeout=5.0, what="state 0.4 s later")
    held = np.array([m.position for m in bridge.states_since(t_a)])
    assert np.max(np.abs(held - q_a)) < 1e-4, "the arm moved while held"
    assert abs(q_a[5] - (q0[5] + speed * 0.3)) < 0.02, "held far from where the stream stopped"
    # One warning per silence, and a new command within a step of the hold resumes.
    log = bridge.process.log_text()
    assert log.count("command stream silent") == status["watchdog_trips"]
    resume = q_a.copy()
    resume[5] -= 0.03
    bridge.stream(lambda t: resume, 0.4)
    assert bridge.position()[5] == pytest.approx(resume[5], abs=2e-3)


def test_bad_commands_are_rejected_and_do_not_move_the_arm(bridge):
    bridge.reset("rect", seed=3)
    q0 = bridge.position()
    before = bridge.status()
    too_far = q0.copy()
    too_far[0] = 7.0  # beyond the +-2 pi limit
    jump = q0.copy()
    jump[1] += 4 * MAX_STEP_RAD
    nan = q0.copy()
    nan[2] = float("nan")
    inf = q0.copy()
    inf[3] = float("inf")
    t0 = time.time_ns()
    for bad in (q0[:5], list(q0) + [0.0], nan, inf, too_far, jump):
        bridge.send(bad)
    expected = {"rejected_length": 2, "rejected_not_finite": 2, "rejected_limits": 1, "rejected_jump": 1}
    status = bridge.status(
        predicate=lambda s: all(s[k] >= before[k] + n for k, n in expected.items()), timeout=5.0)
    for key, n in expected.items():
        assert status[key] == before[key] + n, key
    assert status["commands_accepted"] == before["commands_accepted"]
    bridge.joint_states.wait_for(lambda m: _stamp_ns(m) > t0 + 300_000_000, timeout=5.0, what="later state")
    moved = np.array([m.position for m in bridge.states_since(t0)]) - q0
    assert np.max(np.abs(moved)) < 1e-4
    assert "rejected command (jump)" in bridge.process.log_text()


def test_reset_changes_shape_and_hole_pose_and_estimate(bridge):
    wanted = (0.32, 0.03, 0.1)
    response = bridge.reset("star", seed=5, hole_xy_yaw=wanted)
    assert response.success, response.message
    assert response.shape == "star"
    truth, estimate = response.hole_pose, response.hole_pose_estimate
    assert (truth.position.x, truth.position.y) == pytest.approx(wanted[:2], abs=1e-9)
    assert _yaw(truth.orientation) == pytest.approx(wanted[2], abs=1e-9)
    error_mm = 1e3 * math.hypot(estimate.position.x - truth.position.x, estimate.position.y - truth.position.y)
    error_deg = math.degrees(abs(_yaw(estimate.orientation) - _yaw(truth.orientation)))
    assert 5.0 - 1e-6 <= error_mm <= 10.0 + 1e-6
    assert 2.0 - 1e-6 <= error_deg <= 3.0 + 1e-6
    # The vision stand-in publishes the new estimate; diagnostics name the new shape.
    published = bridge.estimate.wait_for(
        lambda m: abs(m.pose.position.x - estimate.position.x) < 1e-12 and abs(m.pose.position.y - estimate.position.y) < 1e-12,
        timeout=5.0, what="the new hole estimate")
    assert published.header.frame_id == "base"
    assert bridge.status()["shape"] == "star"
    # A sampled placement (no pose given) differs from the requested one; a bad shape is refused.
    sampled = bridge.reset("rect", seed=6)
    assert sampled.success and sampled.shape == "rect"
    assert abs(sampled.hole_pose.position.x - truth.position.x) + abs(sampled.hole_pose.position.y - truth.position.y) > 1e-4
    refused = bridge.reset("dodecagon", seed=1)
    assert not refused.success and "dodecagon" in refused.message


def test_joint_trajectory_is_interpolated_with_reordered_names(bridge):
    bridge.reset("rect", seed=7)
    q0 = bridge.position()
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
    order = list(reversed(range(6)))  # the goal lists the joints backwards
    p1, p2 = q0.copy(), q0.copy()
    p1[5] += 0.15
    p2[5] += 0.05
    p2[3] += 0.05
    goal = JointTrajectory(joint_names=[names[i] for i in order])
    for q, t in ((p1, 0.5), (p2, 1.0)):
        goal.points.append(JointTrajectoryPoint(positions=[float(q[i]) for i in order],
                                                time_from_start=Duration(sec=int(t), nanosec=int((t % 1) * 1e9))))
    before = bridge.status()
    t_sent = time.time_ns()
    bridge.trajectory.publish(goal)
    status = bridge.status(predicate=lambda s: s["trajectories_completed"] > before["trajectories_completed"], timeout=5.0)
    assert status["trajectories_rejected"] == before["trajectories_rejected"]
    q_end = bridge.position()
    np.testing.assert_allclose(q_end, p2, atol=2e-3)
    states = bridge.states_since(t_sent)
    wrist3 = np.array([m.position[5] for m in states]) - q0[5]
    assert wrist3.max() == pytest.approx(0.15, abs=5e-3)  # passed through the first point
    # Linear interpolation: through the middle of the first segment the joint moves at 0.15 rad / 0.5 s.
    # Fitted over whatever states arrived (a loaded machine may delay or drop some of a 500 Hz stream;
    # a fixed time window once caught none), not read at one instant: a jump to the point would pass
    # the middle band in a few servo periods, far faster than 0.3 rad/s.
    stamps_s = np.array([(_stamp_ns(m) - t_sent) * 1e-9 for m in states])
    rising = np.arange(len(wrist3)) < np.argmax(wrist3)  # the second segment passes the band going back
    middle = (wrist3 > 0.03) & (wrist3 < 0.12) & rising
    assert middle.sum() >= 10, f"{middle.sum()} states in the first segment's middle"
    slope = np.polyfit(stamps_s[middle], wrist3[middle], 1)[0]
    assert slope == pytest.approx(0.3, rel=0.2)
    # A goal naming a joint the arm does not have is refused and does not move it.
    bad = JointTrajectory(joint_names=names[:5] + ["gripper_joint"], points=[goal.points[0]])
    bridge.trajectory.publish(bad)
    bridge.status(predicate=lambda s: s["trajectories_rejected"] > before["trajectories_rejected"], timeout=5.0)
    np.testing.assert_allclose(bridge.position(), p2, atol=5e-4)  # settled on the last point


def test_zero_ftsensor_tares_the_wrench(bridge):
    """Press the peg onto the plate, tare while pressing, lift: the reading turns negative."""
    from peghole_dmp.kinematics import forward_kinematics, inverse_kinematics

    bridge.reset("rect", seed=8)
    q0 = bridge.position()
    flange0 = forward_kinematics(q0)
    state = {"q": q0.copy()}

    def lowered(dz):
        T = flange0.copy()
        T[2, 3] -= dz
        return inverse_kinematics(T, state["q"])

    def fz(since_ns):
        recent = [m.wrench.force.z for m in bridge.wrench.snapshot() if _stamp_ns(m) > since_ns]
        return float(np.mean(recent)) if recent else 0.0

    # One continuous stream (so the watchdog never relaxes the press) of state["q"].
    stop = bridge.stream_in_background(lambda: state["q"])
    try:
        def settled_fz(new_depth):
            # Move the setpoint, let the servo settle, then average: a moving or jerked arm
            # reads inertial forces, only a steady load at rest is contact.
            state["q"] = lowered(new_depth)
            t = time.time_ns()
            bridge.wrench.wait_for(lambda m: _stamp_ns(m) > t + 120_000_000, timeout=5.0, what="settled reading")
            return fz(t + 80_000_000)

        # Descend at 1 cm/s until the reading suggests contact (> 3 N over 40 ms), confirm with
        # a steady load at rest (> 1 N), then press 0.1 mm at a time up to a clear load
        # (pressing down reads +Fz).
        depth, pressing, t_moving = 0.0, 0.0, time.monotonic()
        while pressing < 1.0:
            time.sleep(0.002)
            depth = min(depth + 0.01 * (time.monotonic() - t_moving), depth + 5e-5)
            t_moving = time.monotonic()
            assert depth < 0.05, "the peg never touched the plate"
            state["q"] = lowered(depth)
            # The newest 40 ms of readings, by their own stamps: a window on the wall clock is
            # empty whenever this process takes the messages late (CI saw a 50 mm "descent" so).
            latest = bridge.wrench.latest()
            if latest is not None and fz(_stamp_ns(latest) - 40_000_000) > 3.0:
                pressing = settled_fz(depth)
                t_moving = time.monotonic()
        touch = depth
        while pressing < 5.0:
            depth += 1e-4
            assert depth < touch + 0.003, f"no 5 N load 3 mm past the touch at {touch * 1e3:.1f} mm ({pressing:.2f} N)"
            pressing = settled_fz(depth)
        assert bridge.client.call(bridge.zero_client, Trigger.Request()).success
        t_zero = time.time_ns()
        bridge.wrench.wait_for(lambda m: _stamp_ns(m) > t_zero + 200_000_000, timeout=5.0, what="tared reading")
        assert abs(fz(t_zero)) < 0.2 * pressing, (pressing, fz(t_zero))
        # Lift 1 cm at 5 cm/s: the contact force disappears, so the tared reading shows minus
        # the old load.
        contact_depth = depth
        t_lift = time.monotonic()
        while (lift := 0.05 * (time.monotonic() - t_lift)) < 0.01:
            state["q"] = lowered(contact_depth - lift)
            time.sleep(0.002)
        state["q"] = lowered(contact_depth - 0.01)
        t_up = time.time_ns()
        bridge.wrench.wait_for(lambda m: _stamp_ns(m) > t_up + 400_000_000, timeout=5.0, what="lifted reading")
        lifted = fz(t_up + 200_000_000)
    finally:
        stop()
    assert lifted == pytest.approx(-pressing, rel=0.25), (pressing, lifted)
    assert bridge.status()["fault"] == ""


def test_camera_publishes_real_images_with_camera_info(bridge):
    images = bridge.client.collect(Image, "/wrist_camera/image_raw", depth=2, keep=4)
    infos = bridge.client.collect(CameraInfo, "/wrist_camera/camera_info", depth=2, keep=4)
    bridge.client.wait_for_publishers(images, timeout=10.0)
    image = images.wait_for(timeout=10.0, what="a camera image")
    info = infos.wait_for(timeout=5.0, what="camera info")
    assert image.encoding == "rgb8"
    assert (image.width, image.height) == (info.width, info.height)
    assert image.step == 3 * image.width and len(image.data) == image.step * image.height
    pixels = np.frombuffer(bytes(image.data), dtype=np.uint8)
    assert pixels.std() > 5.0, "the image is (nearly) constant"
    assert info.k[0] > 0 and info.k[4] > 0 and info.header.frame_id == image.header.frame_id

