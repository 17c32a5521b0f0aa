"""Which setpoint the simulated servo gets each physics step: stream, trajectory or hold.

Pure logic (numpy only), owned by the bridge node and unit-tested without ROS. It plays the part
of the UR driver's controllers: streamed setpoints (forward_position_controller) and
JointTrajectory goals (scaled_joint_trajectory_controller). The most recent source wins, as when
a client switches controllers. Every setpoint passes :class:`~.command_guard.CommandGuard` (a
trajectory is validated as a whole before it starts); when the stream goes silent longer than
the watchdog timeout, the arm holds.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from peghole_sim_bridge.command_guard import CommandGuard, CommandWatchdog, Verdict
from peghole_sim_bridge.trajectory import JointTrajectoryPlan

#: Modes of :class:`SetpointArbiter`.
MODE_IDLE = "idle"  # holding the pose of the last reset; nobody commanded yet
MODE_STREAM = "stream"  # following streamed setpoints
MODE_TRAJECTORY = "trajectory"  # executing a JointTrajectory goal
MODE_HOLD = "hold"  # holding after a watchdog timeout or at the end of a trajectory

#: How the arm holds when the stream stops.
HOLD_CURRENT_POSITION = "current_position"  # stop where the arm is now (as a protective stop)
HOLD_LAST_SETPOINT = "last_setpoint"  # keep the last accepted setpoint
HOLD_MODES = (HOLD_CURRENT_POSITION, HOLD_LAST_SETPOINT)


@dataclass
class TickResult:
    """What one physics step should do with the servo.

    Attributes
    ----------
    setpoint : numpy.ndarray or None
        New setpoint to send to the servo, or None to keep the current one.
    watchdog_tripped : bool
        True on the one step at which the stream was declared stopped.
    trajectory_finished : bool
        True on the step at which a trajectory reached its last point.
    """

    setpoint: np.ndarray | None = None
    watchdog_tripped: bool = False
    trajectory_finished: bool = False


@dataclass
class ArbiterCounters:
    """Event counts reported on /diagnostics."""

    trajectories_accepted: int = 0
    trajectories_completed: int = 0
    trajectories_preempted: int = 0
    holds: dict = field(default_factory=lambda: {"watchdog": 0, "trajectory_end": 0})


class SetpointArbiter:
    """Chooses the servo setpoint each physics step from the stream, a trajectory or a hold.

    Not thread-safe: the owner serialises calls (the bridge holds one lock around it).

    Parameters
    ----------
    guard : CommandGuard
        Checks streamed setpoints; its reference follows every setpoint the arbiter applies.
    watchdog : CommandWatchdog
        Times the stream out.
    hold_mode : str
        One of :data:`HOLD_MODES`.
    start_position : sequence of float
        The setpoint held at start (the reset pose).
    """

    def __init__(self, guard: CommandGuard, watchdog: CommandWatchdog, hold_mode: str,
                 start_position: Sequence[float]):
        if hold_mode not in HOLD_MODES:
            raise ValueError(f"hold_mode must be one of {HOLD_MODES}, got {hold_mode!r}")
        self.guard = guard
        self.watchdog = watchdog
        self.hold_mode = hold_mode
        self.counters = ArbiterCounters()
        self.mode = MODE_IDLE
        self._plan: JointTrajectoryPlan | None = None
        self._plan_time = 0.0
        self._pending: np.ndarray | None = None
        self.setpoint = np.zeros(guard.n_joints)
        self.reset(start_position)

    def reset(self, position: Sequence[float]) -> None:
        """Forget every source and hold ``position`` (after an episode reset)."""
        q = np.asarray(position, dtype=float).copy()
        self.setpoint = q
        self._pending = q.copy()
        self._plan = None
        self.mode = MODE_IDLE
        self.watchdog.disarm()
        self.guard.set_reference(q)

    def submit_stream(self, values: Sequence[float], now: float) -> Verdict:
        """Handle one streamed setpoint received at ``now`` (s, monotonic).

        An accepted setpoint is applied at the next physics step; it pre-empts a running
        trajectory. A rejected one changes nothing (and does not feed the watchdog).
        """
        verdict = self.guard.submit(values)
        if not verdict.accepted:
            return verdict
        if self.mode == MODE_TRAJECTORY:
            self._plan = None
            self.counters.trajectories_preempted += 1
        self.mode = MODE_STREAM
        self.watchdog.feed(now)
        self._pending = verdict.setpoint
        return verdict

    def start_trajectory(self, plan: JointTrajectoryPlan, delay_s: float = 0.0) -> None:
        """Execute a validated plan from the next physics step (after ``delay_s`` seconds)."""
        if self.mode == MODE_TRAJECTORY:
            self.counters.trajectories_preempted += 1
        self._plan = plan
        self._plan_time = -max(0.0, float(delay_s))
        self.mode = MODE_TRAJECTORY
        self.watchdog.disarm()  # a trajectory needs no stream
        self.counters.trajectories_accepted += 1

    def tick(self, now: float, dt: float, measured_position: Sequence[float],
             speed_scaling: float = 1.0) -> TickResult:
        """Advance by one physics step of ``dt`` seconds at time ``now``.

        Parameters
        ----------
        now : float
            Monotonic time of the step (s).
        dt : float
            Physics step (s).
        measured_position : sequence of float
            Joint positions now (used by the current-position hold).
        speed_scaling : float
            Fraction (0..1] of nominal speed at which trajectories advance.
        """
        result = TickResult()
        if self.mode == MODE_STREAM and self.watchdog.poll(now):
            hold = (np.asarray(measured_position, dtype=float).copy()
                    if self.hold_mode == HOLD_CURRENT_POSITION else self.setpoint.copy())
            self._hold(hold, "watchdog")
            result.watchdog_tripped = True
        elif self.mode == MODE_TRAJECTORY and self._plan is not None:
            self._plan_time += dt * speed_scaling
            q = self._plan.sample(self._plan_time)
            self._pending = q
            self.guard.set_reference(q)
            if self._plan_time >= self._plan.duration:
                self._hold(self._plan.final_position(), "trajectory_end")
                self.counters.trajectories_completed += 1
                result.trajectory_finished = True
        if self._pending is not None:
            self.setpoint = self._pending
            result.setpoint = self._pending
            self._pending = None
        return result

    def _hold(self, position: np.ndarray, why: str) -> None:
        self._plan = None
        self.mode = MODE_HOLD
        self._pending = position
        self.guard.set_reference(position)
        self.counters.holds[why] += 1
