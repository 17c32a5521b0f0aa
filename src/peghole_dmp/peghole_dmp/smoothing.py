r"""Jerk-limited joint setpoints at the command rate with ruckig, and a stop that always works.

The skill executor produces an IK joint target every 2 ms. :class:`JointSmoother` turns that
stream into setpoints within the joint velocity, acceleration and jerk limits:

* Pass-through when the target is within the limits. The limits are checked as the servo
  sees them: backward differences of the setpoint sequence (velocity, acceleration, jerk), plus
  room to bring the acceleration back to zero without exceeding the speed limit. Such a target
  is sent unchanged: no lag at all in normal operation.
* Ruckig (``ruckig`` 0.19, 6 joints, time synchronization, ``minimum_duration = dt``) when it
  is not (a step, a jump of the reference, a limit): from its own continuous state it plans the
  time-optimal jerk-limited trajectory to the target *state* (position and the target's
  velocity and acceleration by backward differences) and outputs the first tick of it. It hands
  back to pass-through only once it has reached a target state exactly (ruckig Finished, or a
  trajectory of one tick), so the hand-over never steps the acceleration.

Why not ruckig on every tick (measured, kept here so nobody tries it again): a time-optimal
re-planner is not a filter. Fed the cell's admittance stream (white joint acceleration noise of
~1 rad/s^2, i.e. position noise of a few 1e-7 rad, from the FT noise) every target state is
slightly inconsistent with the last one, and the bang-bang profiles it plans to catch each
one turned that into 3-5 rad/s^2 of acceleration chatter and 0.1-0.2 mm of TCP lag. With only a
target position (no target velocity) it lags tens of milliseconds on a moving target and picks
overshooting profiles (40 mrad on a 0.2 rad, 0.5 Hz sine). Synchronization.No ignores
``minimum_duration`` per joint (each joint arrives early and extrapolates: 0.5 mrad on the
sine). A ruckig plan toward a target that keeps moving converges slowly (it aims at where the
target was), which is why the shaped phase hands back to pass-through as soon as it can.

Limits (:data:`UR3_LIMITS`): velocity from :data:`peghole_dmp.kinematics.JOINT_VELOCITY_MAX`
(180 deg/s base, shoulder, elbow; 360 deg/s wrists: the UR3 data sheet). Universal Robots
publish no joint acceleration or jerk limits (ur_description: has_acceleration_limits false);
chosen here: acceleration 12 rad/s^2 (base, shoulder, elbow) and 24 rad/s^2 (wrists), far above
what a compliant skill needs (the skills move at a few mm/s and a few deg/s) and below what the
UR accepts for its own joint moves; jerk 5000 / 10000 rad/s^3 (full acceleration in 2.4 ms),
chosen so that the admittance's noise-level acceleration changes (rms ~1000 rad/s^3 in
backward differences, measured on the cell) pass unchanged while steps and large motions are
shaped. Stopping from full speed takes v/a + a/j ~ 0.26 s on the base joints.

Stop: :meth:`JointSmoother.stop_step` plans with ruckig's velocity interface to zero velocity
and zero acceleration from the current state (ruckig brakes first if the state exceeds the
limits). If ruckig reports an error or raises, or the state is not finite, it falls back to a
per-joint constant-deceleration brake (acceleration-limited, not jerk-limited) from the last
finite state, so a stop never fails.
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization

from peghole_dmp import command_kernels as _kernels
from peghole_dmp.kinematics import JOINT_LOWER, JOINT_UPPER, JOINT_VELOCITY_MAX

__all__ = ["JointLimits", "UR3_LIMITS", "JointSmoother", "COMMAND_PERIOD"]

#: The UR command period (500 Hz), seconds.
COMMAND_PERIOD = 0.002

_SYNCHRONIZATIONS = {
    "time": Synchronization.Time,
    "phase": Synchronization.Phase,
    "none": Synchronization.No,
}


def _six(value, name: str, positive: bool = True) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(6, float(array))
    array = np.ascontiguousarray(array)  # the compiled pass-through takes contiguous arrays
    if array.shape != (6,):
        raise ValueError(f"{name} must have shape (6,), got {array.shape}")
    if not np.all(np.isfinite(array)) or (positive and np.any(array <= 0.0)):
        raise ValueError(f"{name} must be finite{' and > 0' if positive else ''}, got {array}")
    return array


@dataclass(frozen=True)
class JointLimits:
    """Kinematic limits per joint (rad, rad/s, rad/s^2, rad/s^3).

    Attributes
    ----------
    velocity, acceleration, jerk : ndarray, shape (6,)
        Symmetric limits (> 0).
    lower, upper : ndarray, shape (6,)
        Position limits; targets are clipped into them.
    """

    velocity: np.ndarray = field(default_factory=lambda: JOINT_VELOCITY_MAX.copy())
    acceleration: np.ndarray = field(default_factory=lambda: np.array([12.0, 12.0, 12.0, 24.0, 24.0, 24.0]))
    jerk: np.ndarray = field(default_factory=lambda: np.array([5000.0, 5000.0, 5000.0, 10000.0, 10000.0, 10000.0]))
    lower: np.ndarray = field(default_factory=lambda: JOINT_LOWER.copy())
    upper: np.ndarray = field(default_factory=lambda: JOINT_UPPER.copy())

    def __post_init__(self):
        for name in ("velocity", "acceleration", "jerk"):
            object.__setattr__(self, name, _six(getattr(self, name), f"JointLimits.{name}"))
        for name in ("lower", "upper"):
            object.__setattr__(self, name, _six(getattr(self, name), f"JointLimits.{name}", positive=False))
        if np.any(self.lower >= self.upper):
            raise ValueError(f"JointLimits.lower must be below upper, got {self.lower} / {self.upper}")

    def stopping_time(self, velocity) -> float:
        """Upper bound of the time ruckig needs to stop from ``velocity`` (6,) at zero
        acceleration: max over joints of |v| / a + a / j (s)."""
        v = np.abs(np.asarray(velocity, dtype=float))
        return float(np.max(v / self.acceleration + self.acceleration / self.jerk))


def _finite_six(value, name: str) -> list:
    """``value`` as a list of 6 finite floats, or ValueError naming the bad shape/value."""
    if isinstance(value, np.ndarray):
        if value.shape != (6,):
            raise ValueError(f"{name} must have shape (6,), got {value.shape}")
        values = value.tolist()
    else:
        values = [float(x) for x in value]
        if len(values) != 6:
            raise ValueError(f"{name} must have shape (6,), got {len(values)} values")
    if not math.isfinite(sum(values)):
        raise ValueError(f"{name} must be finite, got {values}")
    return values


#: Defaults for the UR3 (see the module docstring for where they come from).
UR3_LIMITS = JointLimits()


class JointSmoother:
    """Joint targets to jerk-limited setpoints: pass-through within the limits, ruckig beyond.

    Parameters
    ----------
    position : array-like, shape (6,)
        Initial setpoint (usually the current joint positions or the last command).
    limits : JointLimits, optional
        Default :data:`UR3_LIMITS`.
    dt : float, default 0.002
        Command period (s).
    synchronization : {"time", "phase", "none"}, default "time"
        Ruckig's synchronization when it shapes a target (see the module docstring). With
        "time" and ``minimum_duration = dt`` a reachable target state is reached exactly at
        the end of the tick; ruckig's Synchronization.No ignores the minimum duration per
        joint (each joint arrives early and extrapolates past its target: 0.5 mrad on a
        0.2 rad sine). Stops always use time synchronization.
    pass_through : bool, default True
        Send targets within the limits unchanged (see the module docstring); False runs
        ruckig on every tick (for comparison only).

    Attributes
    ----------
    position, velocity, acceleration : ndarray, shape (6,)
        The current setpoint state (the last output).
    stopping : bool
        True once :meth:`stop_step` has been called (until :meth:`reset`).
    fault : str
        "" or the reason of the last ruckig failure (then the fallback brake was used).
    passed_ticks, shaped_ticks : int
        Ticks passed through unchanged / shaped by ruckig since :meth:`reset`.
    """

    def __init__(self, position, limits: JointLimits | None = None, dt: float = COMMAND_PERIOD,
                 synchronization: str = "time", pass_through: bool = True):
        self.pass_through = bool(pass_through)
        if limits is not None and not isinstance(limits, JointLimits):
            raise ValueError(f"limits must be a JointLimits, got {type(limits).__name__}")
        self.limits = limits or UR3_LIMITS
        dt = float(dt)
        if not math.isfinite(dt) or dt <= 0.0:
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        self.dt = dt
        if synchronization not in _SYNCHRONIZATIONS:
            raise ValueError(f"synchronization must be one of {sorted(_SYNCHRONIZATIONS)}, got {synchronization!r}")
        self._otg = Ruckig(6, dt)
        self.synchronization = synchronization
        self._track = self._make_input(_SYNCHRONIZATIONS[synchronization], ControlInterface.Position)
        self._track.minimum_duration = dt
        self._brake = self._make_input(Synchronization.Time, ControlInterface.Velocity)
        self._brake.target_velocity = [0.0] * 6
        self._brake.target_acceleration = [0.0] * 6
        self._output = OutputParameter(6)
        self._a_list = self.limits.acceleration.tolist()
        self._v_max = self.limits.velocity
        self._a_max = self.limits.acceleration
        # Target accelerations must leave room to brake to the target velocity within the
        # velocity limit; ruckig rejects a target state it cannot hold. Keep a margin.
        self._a_target_max = 0.9 * self.limits.acceleration
        self._v_target_max = 0.99 * self.limits.velocity
        self.reset(position)

    def _make_input(self, synchronization, interface) -> InputParameter:
        inp = InputParameter(6)
        inp.max_velocity = self.limits.velocity.tolist()
        inp.max_acceleration = self.limits.acceleration.tolist()
        inp.max_jerk = self.limits.jerk.tolist()
        inp.synchronization = synchronization
        inp.control_interface = interface
        return inp

    def reset(self, position, velocity=None, acceleration=None) -> None:
        """Restart from a state (at rest unless given) and leave the stopping mode.

        Parameters
        ----------
        position : array-like, shape (6,)
        velocity, acceleration : array-like, shape (6,), optional
        """
        self.position = _six(position, "position", positive=False).copy()
        self.velocity = np.zeros(6) if velocity is None else _six(velocity, "velocity", positive=False).copy()
        self.acceleration = (
            np.zeros(6) if acceleration is None else _six(acceleration, "acceleration", positive=False).copy()
        )
        self.stopping = False
        self.fault = ""
        self.shaped_ticks = 0  # ticks on which ruckig had to shape the target (limits binding)
        self.passed_ticks = 0  # ticks on which the target was within the limits and passed through
        # The setpoint sequence as the servo sees it: the last setpoint and its backward
        # differences. These arrays are replaced, never written in place, so that a snapshot
        # can hold them by reference.
        self._discrete_velocity = self.velocity.copy()
        self._discrete_acceleration = self.acceleration.copy()
        self._setpoint = self.position.copy()
        self._continuous = True  # self.velocity/acceleration are ruckig's continuous state
        self._settled = True  # passing through, or ruckig reached its last target state
        self._history = (self._setpoint, self._setpoint)  # targets q_{k-1}, q_{k-2}
        self._n_targets = 0

    @property
    def at_rest(self) -> bool:
        """True when the setpoint's velocity and acceleration are (numerically) zero."""
        return float(np.abs(self.velocity).max()) < 1e-9 and float(np.abs(self.acceleration).max()) < 1e-9

    def _apply(self, output: OutputParameter) -> None:
        self.position = np.array(output.new_position)
        self.velocity = np.array(output.new_velocity)
        self.acceleration = np.array(output.new_acceleration)

    def update(self, target_position, target_velocity=None, target_acceleration=None):
        """One tick of tracking: the next setpoint toward the target state.

        Parameters
        ----------
        target_position : array-like, shape (6,)
            Joint target (rad), e.g. the IK solution of this tick; clipped into the limits.
        target_velocity, target_acceleration : array-like, shape (6,), optional
            The target's own velocity and acceleration. Default: backward finite differences
            of the targets passed so far (second order for the velocity), which assumes one
            target per tick. Clipped to what the limits can hold.

        Returns
        -------
        position : ndarray, shape (6,)
            Setpoint for this tick.
        velocity : ndarray, shape (6,)
            Its velocity (the servo's feed-forward).

        Raises
        ------
        ValueError
            On a wrong shape or a non-finite target; the state is unchanged then.
        RuntimeError
            After :meth:`stop_step` (a stop is latched until :meth:`reset`).
        """
        if self.stopping:
            raise RuntimeError("the smoother is stopping: call stop_step() or reset()")
        target = target_position
        if not _kernels.is_float_vector(target, 6):
            target = np.array(_finite_six(target, "target_position"), dtype=float)
        dt = self.dt
        inv_dt = 1.0 / dt
        limits = self.limits
        # Within the limits (as the servo sees them: backward differences of the setpoints,
        # with room to bring the acceleration back to zero without exceeding the speed): pass
        # the target through unchanged. No lag, and no time-optimal re-planning of sensor
        # noise, which a bang-bang planner turns into acceleration chatter. Hand-back from a
        # shaped phase needs either ruckig to have reached its target state, or the target to
        # be well inside the limits (half of them): hysteresis, so a noisy stream returns to
        # pass-through quickly while a target still being caught up with (a lag, hence large
        # differences) stays with ruckig. Clipping and the test are one compiled call: at
        # 500 Hz and thousands of rollouts the Python arithmetic cost more than the planner.
        q, v_c, a_c = np.empty(6), np.empty(6), np.empty(6)
        outcome = _kernels.pass_through_step(
            target, limits.lower, limits.upper, self._setpoint, self._discrete_velocity, self._discrete_acceleration,
            limits.velocity, limits.acceleration, limits.jerk, 1.0 if self._settled else 0.5, inv_dt,
            self.pass_through, q, v_c, a_c)
        if outcome == _kernels.TARGET_NOT_FINITE:
            _finite_six(target, "target_position")  # raises, naming the value
            raise ValueError(f"target_position must be finite, got {target.tolist()}")
        q1, q2 = self._history
        n_targets = self._n_targets
        self._history = (q, q1)
        self._n_targets = n_targets + 1
        if outcome == _kernels.TARGET_PASSED:
            self._settled = True
            self._setpoint = q
            self._discrete_velocity = v_c
            self._discrete_acceleration = a_c
            self.position = q.copy()
            self.velocity = v_c.copy()
            self.acceleration = a_c.copy()
            self._continuous = False
            self.passed_ticks += 1
            return self.position, self.velocity

        if target_velocity is None:
            if n_targets >= 2:
                v = (3.0 * q - 4.0 * q1 + q2) / (2.0 * dt)
            elif n_targets == 1:
                v = (q - q1) / dt
            else:
                v = np.zeros(6)
        else:
            v = np.array(_finite_six(target_velocity, "target_velocity"))
        if target_acceleration is None:
            a = (q - 2.0 * q1 + q2) / (dt * dt) if n_targets >= 2 else np.zeros(6)
        else:
            a = np.array(_finite_six(target_acceleration, "target_acceleration"))
        v = np.minimum(np.maximum(v, -self._v_target_max), self._v_target_max)
        a = np.minimum(np.maximum(a, -self._a_target_max), self._a_target_max)

        self.shaped_ticks += 1
        if not self._continuous:
            # Backward differences describe the middle of the last tick; ruckig wants the
            # state at its end (constant acceleration over the tick).
            self.velocity = self._discrete_velocity + 0.5 * dt * self._discrete_acceleration
        previous_position = self.position
        inp = self._track
        inp.current_position = self.position.tolist()
        inp.current_velocity = self.velocity.tolist()
        inp.current_acceleration = self.acceleration.tolist()
        inp.target_position = q.tolist()
        inp.target_velocity = v.tolist()
        inp.target_acceleration = a.tolist()
        result = self._tracking_update(inp)
        if int(result) < 0:
            # A target state the limits cannot hold (velocity near its limit with an
            # acceleration pushing beyond it): drop the acceleration, then the velocity.
            inp.target_acceleration = [0.0] * 6
            result = self._tracking_update(inp)
            if int(result) < 0:
                inp.target_velocity = [0.0] * 6
                result = self._tracking_update(inp)
        if int(result) < 0:
            self.fault = f"ruckig tracking failed ({result.name}); braking"
            return self.stop_step()
        self._apply(self._output)
        self._continuous = True
        # Pass through again only once ruckig has reached a target state exactly (a
        # re-entry from the middle of a shaped motion would step the acceleration).
        self._settled = result == Result.Finished or self._output.trajectory.duration <= dt * (1.0 + 1e-9)
        velocity = (self.position - previous_position) / dt
        self._discrete_acceleration = (velocity - self._discrete_velocity) / dt
        self._discrete_velocity = velocity
        self._setpoint = self.position.copy()
        return self.position, self.velocity

    def _tracking_update(self, inp: InputParameter):
        """``Ruckig.update`` that returns an error Result instead of raising.

        Ruckig 0.19 raises RuckigError ("error in step 1") for some states with a joint's
        current acceleration exactly at its limit, where the previous shaped tick left it
        (measured in ``make demo``: joint 6 at 24 rad/s^2 = its limit, target 21.6; the same
        input with the current acceleration 0.1 % inside the limit plans normally). Such a
        state is retried once with the current accelerations clipped to 0.999 of the limits;
        any other failure becomes ``Result.ErrorExecutionTimeCalculation`` for the caller's
        fallbacks (drop the target's acceleration, then its velocity, then brake), so a
        numerical corner of the planner never escapes the command path as an exception.
        """
        try:
            return self._otg.update(inp, self._output)
        except RuckigError:
            pass
        inp.current_acceleration = [max(-0.999 * a_max, min(0.999 * a_max, a))
                                    for a, a_max in zip(inp.current_acceleration, self._a_list)]
        try:
            return self._otg.update(inp, self._output)
        except RuckigError:
            return Result.ErrorExecutionTimeCalculation

    _STATE = ("position", "velocity", "acceleration", "_discrete_velocity", "_discrete_acceleration",
              "_setpoint", "_history", "_n_targets", "_continuous", "_settled")

    _state_of = operator.attrgetter(*_STATE)  # one call for the tuple, every tick

    def snapshot(self) -> tuple:
        """The full internal state (to undo a setpoint that a later check rejects)."""
        return self._state_of(self)  # (an attrgetter does not bind: it takes the instance)

    def restore(self, snapshot: tuple) -> None:
        """Return to a state taken with :meth:`snapshot`."""
        for name, value in zip(self._STATE, snapshot):
            setattr(self, name, value)

    def hold(self):
        """The current setpoint at rest (after a completed stop): (position (6,), zeros (6,))."""
        return self.position, np.zeros(6)

    def stop_step(self):
        """One tick of a stop: brake to zero velocity and acceleration through ruckig.

        Latches the stopping mode. Call every tick until :attr:`at_rest`; afterwards it keeps
        returning the rest position. Never raises: on a ruckig error or a non-finite state it
        brakes per joint at the acceleration limit from the last finite state (and records
        :attr:`fault`).

        Returns
        -------
        position : ndarray, shape (6,)
        velocity : ndarray, shape (6,)
        """
        self.stopping = True
        if not self._continuous:
            self.velocity = self._discrete_velocity + 0.5 * self.dt * self._discrete_acceleration
            self._continuous = True
        if self.at_rest:
            self.velocity = np.zeros(6)
            self.acceleration = np.zeros(6)
            return self.position, self.velocity
        state_ok = math.isfinite(float(self.position.sum() + self.velocity.sum() + self.acceleration.sum()))
        if state_ok:
            inp = self._brake
            inp.current_position = self.position.tolist()
            inp.current_velocity = self.velocity.tolist()
            inp.current_acceleration = self.acceleration.tolist()
            try:
                result = self._otg.update(inp, self._output)
            except Exception as error:  # noqa: BLE001 - a stop must not fail
                self.fault = f"ruckig stop raised {error!r}; constant-deceleration brake"
                result = None
            if result is not None and int(result) >= 0:
                self._apply(self._output)
                if result == Result.Finished:
                    # Ruckig ends exactly at rest; clear round-off so at_rest holds.
                    self.velocity = np.zeros(6)
                    self.acceleration = np.zeros(6)
                return self.position, self.velocity
            if result is not None:
                self.fault = f"ruckig stop failed ({result.name}); constant-deceleration brake"
        else:
            self.fault = "non-finite smoother state; braking from the last finite values"
        return self._fallback_brake()

    def _fallback_brake(self):
        """Per-joint brake at the acceleration limit (no jerk limit): always defined."""
        position = np.where(np.isfinite(self.position), self.position, np.array(self._history[0]))
        velocity = np.where(np.isfinite(self.velocity), self.velocity, 0.0)
        velocity = np.clip(velocity, -self._v_max, self._v_max)
        dv = self._a_max * self.dt
        new_velocity = np.where(np.abs(velocity) <= dv, 0.0, velocity - np.sign(velocity) * dv)
        self.position = np.clip(position + 0.5 * (velocity + new_velocity) * self.dt,
                                self.limits.lower, self.limits.upper)
        self.acceleration = (new_velocity - velocity) / self.dt
        self.velocity = new_velocity
        if not np.any(new_velocity):
            self.acceleration = np.zeros(6)
        return self.position, self.velocity
