"""Joint trajectory interpolation for the bridge's stand-in of scaled_joint_trajectory_controller.

Pure logic (numpy only). It follows ros2_controllers' joint_trajectory_controller: the joint
names of a goal may come in any order (they are mapped to the controller's order, and must be
exactly its joints); the arm moves from where it is to the first point over that point's
``time_from_start``; between points the interpolation is linear when only positions are given,
cubic Hermite when every point has velocities, and quintic when every point also has
accelerations. A trajectory is validated as a whole (limits and joint speed sampled at the
physics step) before the first setpoint of it reaches the physics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np


class TrajectoryRejected(ValueError):
    """A JointTrajectory goal that cannot be executed (the message names the bad value)."""


@dataclass(frozen=True)
class TrajectoryPoint:
    """One trajectory point in the message's joint order.

    Attributes
    ----------
    time_from_start : float
        Seconds from the trajectory start.
    positions : sequence of float
    velocities, accelerations : sequence of float
        Empty when not given.
    """

    time_from_start: float
    positions: Sequence[float]
    velocities: Sequence[float] = ()
    accelerations: Sequence[float] = ()


class JointTrajectoryPlan:
    """A piecewise polynomial joint trajectory in the controller's joint order.

    Parameters
    ----------
    times : numpy.ndarray
        (K,) strictly increasing knot times (s), ``times[0] == 0``.
    positions : numpy.ndarray
        (K, n) knot positions.
    velocities, accelerations : numpy.ndarray or None
        (K, n) knot derivatives, or None (then the lower-order interpolation is used).
    """

    def __init__(self, times: np.ndarray, positions: np.ndarray,
                 velocities: np.ndarray | None = None, accelerations: np.ndarray | None = None):
        self.times = np.asarray(times, dtype=float)
        self.positions = np.asarray(positions, dtype=float)
        self.velocities = None if velocities is None else np.asarray(velocities, dtype=float)
        self.accelerations = None if accelerations is None else np.asarray(accelerations, dtype=float)
        if self.accelerations is not None and self.velocities is None:
            raise ValueError("accelerations given without velocities")
        if self.times.ndim != 1 or self.times.size < 1 or self.times[0] != 0.0:
            raise ValueError(f"times must be a 1-D array starting at 0, got {self.times!r}")
        if np.any(np.diff(self.times) <= 0.0):
            raise ValueError(f"times must be strictly increasing, got {self.times!r}")

    @property
    def duration(self) -> float:
        """Time (s) of the last point; the plan holds the last point afterwards."""
        return float(self.times[-1])

    @property
    def interpolation(self) -> str:
        """"linear", "cubic" or "quintic"."""
        if self.velocities is None:
            return "linear"
        return "cubic" if self.accelerations is None else "quintic"

    def final_position(self) -> np.ndarray:
        """The last point's positions."""
        return self.positions[-1].copy()

    def sample(self, t: float) -> np.ndarray:
        """Positions (n,) at time ``t`` (s from start), clamped to [0, duration]."""
        return self.sample_many(np.array([t], dtype=float))[0]

    def sample_many(self, ts: np.ndarray) -> np.ndarray:
        """Positions (len(ts), n) at the times ``ts`` (clamped to [0, duration])."""
        ts = np.clip(np.asarray(ts, dtype=float), 0.0, self.duration)
        if self.times.size == 1:
            return np.repeat(self.positions[:1], ts.size, axis=0)
        seg = np.clip(np.searchsorted(self.times, ts, side="right") - 1, 0, self.times.size - 2)
        t_a, t_b = self.times[seg], self.times[seg + 1]
        span = (t_b - t_a)[:, None]
        s = ((ts - t_a)[:, None]) / span  # normalised time in [0, 1]
        q_a, q_b = self.positions[seg], self.positions[seg + 1]
        if self.velocities is None:
            return q_a + (q_b - q_a) * s
        # Derivatives scaled to normalised time.
        v_a, v_b = self.velocities[seg] * span, self.velocities[seg + 1] * span
        if self.accelerations is None:
            h00 = 2 * s**3 - 3 * s**2 + 1
            h10 = s**3 - 2 * s**2 + s
            h01 = -2 * s**3 + 3 * s**2
            h11 = s**3 - s**2
            return h00 * q_a + h10 * v_a + h01 * q_b + h11 * v_b
        a_a, a_b = self.accelerations[seg] * span**2, self.accelerations[seg + 1] * span**2
        # Quintic with position, velocity and acceleration matched at both ends.
        c0, c1, c2 = q_a, v_a, a_a / 2.0
        d = q_b - c0 - c1 - c2
        e = v_b - c1 - 2 * c2
        f = a_b - 2 * c2
        c3 = 10 * d - 4 * e + f / 2.0
        c4 = -15 * d + 7 * e - f
        c5 = 6 * d - 3 * e + f / 2.0
        return c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))


def plan_joint_trajectory(
    message_joint_names: Sequence[str],
    controller_joint_names: Sequence[str],
    points: Sequence[TrajectoryPoint],
    start_position: Sequence[float],
) -> JointTrajectoryPlan:
    """Build a plan from a JointTrajectory goal, in the controller's joint order.

    Parameters
    ----------
    message_joint_names : sequence of str
        The goal's joint names (any order; must be exactly the controller's joints).
    controller_joint_names : sequence of str
        The controller's joint order.
    points : sequence of TrajectoryPoint
        The goal's points, in the message's joint order.
    start_position : sequence of float
        Where the arm's setpoint is now (controller order); used as the start when the first
        point's time_from_start is positive. The start velocity is taken as zero.

    Returns
    -------
    JointTrajectoryPlan

    Raises
    ------
    TrajectoryRejected
        On unknown, missing or duplicate joint names, no points, inconsistent lengths,
        non-finite values or non-increasing times.
    """
    names = list(message_joint_names)
    expected = list(controller_joint_names)
    n = len(expected)
    if len(set(names)) != len(names):
        raise TrajectoryRejected(f"duplicate joint names in {names!r}")
    if set(names) != set(expected):
        missing = sorted(set(expected) - set(names))
        unknown = sorted(set(names) - set(expected))
        raise TrajectoryRejected(f"joint names must be exactly {expected!r}: missing {missing!r}, unknown {unknown!r}")
    if not points:
        raise TrajectoryRejected("trajectory has no points")
    order = [names.index(j) for j in expected]  # message index for each controller joint
    has_vel = [len(p.velocities) > 0 for p in points]
    has_acc = [len(p.accelerations) > 0 for p in points]
    if any(has_vel) and not all(has_vel):
        raise TrajectoryRejected("velocities must be given for every point or for none")
    if any(has_acc) and not all(has_acc):
        raise TrajectoryRejected("accelerations must be given for every point or for none")
    if all(has_acc) and not all(has_vel):
        raise TrajectoryRejected("accelerations given without velocities")
    use_vel, use_acc = all(has_vel), all(has_acc)

    def reorder(values: Sequence[float], what: str, index: int) -> np.ndarray:
        arr = np.asarray(values, dtype=float).reshape(-1)
        if arr.size != n:
            raise TrajectoryRejected(f"point {index} has {arr.size} {what}, expected {n}")
        arr = arr[order]
        if not np.all(np.isfinite(arr)):
            raise TrajectoryRejected(f"point {index} has non-finite {what}: {list(arr)!r}")
        return arr

    times, pos, vel, acc = [], [], [], []
    for i, p in enumerate(points):
        t = float(p.time_from_start)
        if not math.isfinite(t) or t < 0.0:
            raise TrajectoryRejected(f"point {i} time_from_start {t!r} must be finite and >= 0")
        times.append(t)
        pos.append(reorder(p.positions, "positions", i))
        if use_vel:
            vel.append(reorder(p.velocities, "velocities", i))
        if use_acc:
            acc.append(reorder(p.accelerations, "accelerations", i))
    if np.any(np.diff(times) <= 0.0):
        raise TrajectoryRejected(f"time_from_start must be strictly increasing, got {times!r}")
    start = np.asarray(start_position, dtype=float).reshape(-1)
    if start.shape != (n,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start_position must be {n} finite values, got {list(start)!r}")
    if times[0] > 0.0:
        # Move from the current setpoint to the first point, from rest.
        times.insert(0, 0.0)
        pos.insert(0, start)
        if use_vel:
            vel.insert(0, np.zeros(n))
        if use_acc:
            acc.insert(0, np.zeros(n))
    return JointTrajectoryPlan(
        np.array(times), np.array(pos),
        np.array(vel) if use_vel else None,
        np.array(acc) if use_acc else None,
    )


def validate_plan(
    plan: JointTrajectoryPlan,
    start_position: Sequence[float],
    dt: float,
    lower: Sequence[float],
    upper: Sequence[float],
    max_velocity: Sequence[float],
    velocity_tolerance: float = 0.05,
) -> None:
    """Check a plan against joint limits and joint speed limits, sampled every ``dt``.

    The speed check includes the first step from ``start_position``, so a trajectory whose first
    point at time 0 is far from the arm is rejected like a jump in the command stream.

    Parameters
    ----------
    plan : JointTrajectoryPlan
    start_position : sequence of float
        The current setpoint (controller order).
    dt : float
        The physics step (s) at which the plan will be sampled.
    lower, upper : sequence of float
        Joint position limits (rad).
    max_velocity : sequence of float
        Joint speed limits (rad/s).
    velocity_tolerance : float
        Relative slack on the speed limit (finite differences of a smooth profile overshoot).

    Raises
    ------
    TrajectoryRejected
        Naming the first joint, time and value that violates a limit.
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite positive number, got {dt!r}")
    n_samples = int(math.ceil(plan.duration / dt)) + 1
    ts = np.arange(n_samples) * dt
    qs = plan.sample_many(ts)
    lower_arr, upper_arr = np.asarray(lower, float), np.asarray(upper, float)
    bad = np.argwhere((qs < lower_arr) | (qs > upper_arr))
    if bad.size:
        k, j = bad[0]
        raise TrajectoryRejected(
            f"joint {j} reaches {qs[k, j]:.6g} rad at t={ts[k]:.3f} s, outside [{lower_arr[j]:.6g}, {upper_arr[j]:.6g}]"
        )
    path = np.vstack([np.asarray(start_position, float)[None, :], qs])
    speed = np.abs(np.diff(path, axis=0)) / dt
    limit = np.asarray(max_velocity, float) * (1.0 + velocity_tolerance)
    bad = np.argwhere(speed > limit)
    if bad.size:
        k, j = bad[0]
        raise TrajectoryRejected(
            f"joint {j} needs {speed[k, j]:.6g} rad/s at t={ts[k]:.3f} s, above its limit {max_velocity[j]:.6g} rad/s"
        )
