"""Safety limits checked on every command tick, with a latched stop.

:class:`SafetyMonitor` checks, per tick (500 Hz):

* inputs: every value finite (NaN/inf in the joint state, the wrench or the time stops the
  arm), the wrench and the joint state fresh (a watchdog on their stamps: a stale stream
  means the controller is blind), time not running backwards;
* contact: |force| and |moment| of the FT reading below their limits (norms, so the check
  does not depend on the frame; the moment is the one at the sensor, the load the sensor and
  the wrist actually carry);
* configuration: the measured joints inside the joint limits minus a margin, the measured TCP
  inside a workspace box (world frame);
* command: the joint setpoint inside the limits minus the margin, no joint moving further
  than ``max_joint_step`` in one command period, the setpoint within ``max_following_error``
  of the measured joints (a blocked or colliding arm), and the commanded TCP inside the box.

The first violation latches: :attr:`SafetyMonitor.tripped` stays True, with its
:attr:`~SafetyMonitor.reason` and time, until :meth:`SafetyMonitor.reset`; every later check
returns (False, that reason). The monitor only decides; the executor performs the stop
(through ruckig, :meth:`peghole_dmp.smoothing.JointSmoother.stop_step`).

The common case, every check clear, is decided in one compiled call per check
(:func:`~peghole_dmp.command_kernels.inputs_within_limits`,
:func:`~peghole_dmp.command_kernels.command_within_limits`); anything else, and any input that
is not a contiguous float array, goes through the checks in Python (scalar arithmetic on
floats, ``ndarray.tolist()`` once per input), which find the first violation and name it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from peghole_dmp import command_kernels as _kernels
from peghole_dmp.kinematics import JOINT_LOWER, JOINT_UPPER, JOINT_VELOCITY_MAX

__all__ = ["SafetyLimits", "SafetyMonitor"]


def _triple(value, name: str) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return tuple(float(x) for x in array)


@dataclass(frozen=True)
class SafetyLimits:
    """Limits of :class:`SafetyMonitor` (SI units; the config file's ``safety`` block).

    Attributes
    ----------
    max_force : float
        Limit on |F| of the FT reading (N).
    max_moment : float
        Limit on |M| of the FT reading (N m).
    workspace_min, workspace_max : tuple of 3 float
        Box (world frame, m) the measured and the commanded TCP must stay in. The default
        holds the hole plate's region in front of the UR3 (hole nominal at x = 0.30 m, plate
        top at z = 0, holes 20-30 mm deep).
    joint_margin : float
        Margin inside the joint position limits (rad).
    max_joint_step : float or None
        Largest change of any joint setpoint between consecutive commands (rad); default
        (None): the joint speed limit times the command period, plus 5 %.
    max_following_error : float
        Largest |setpoint - measured| of any joint (rad).
    wrench_timeout, joint_state_timeout : float
        Watchdog (s): the stamp of the latest wrench / joint state may lag the tick's time by
        at most this much.
    command_period : float
        The command period (s) used for ``max_joint_step``'s default.
    """

    max_force: float = 40.0
    max_moment: float = 3.0
    workspace_min: tuple[float, float, float] = (0.10, -0.25, -0.04)
    workspace_max: tuple[float, float, float] = (0.50, 0.25, 0.30)
    joint_margin: float = 0.05
    max_joint_step: float | None = None
    max_following_error: float = 0.05
    wrench_timeout: float = 0.02
    joint_state_timeout: float = 0.02
    command_period: float = 0.002

    def __post_init__(self):
        for name in ("max_force", "max_moment", "max_following_error", "wrench_timeout",
                     "joint_state_timeout", "command_period"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"SafetyLimits.{name} must be a positive finite number, got {value!r}")
            object.__setattr__(self, name, value)
        margin = float(self.joint_margin)
        if not math.isfinite(margin) or margin < 0.0:
            raise ValueError(f"SafetyLimits.joint_margin must be >= 0, got {self.joint_margin!r}")
        object.__setattr__(self, "joint_margin", margin)
        lo = _triple(self.workspace_min, "SafetyLimits.workspace_min")
        hi = _triple(self.workspace_max, "SafetyLimits.workspace_max")
        if any(a >= b for a, b in zip(lo, hi)):
            raise ValueError(f"SafetyLimits.workspace_min {lo} must be below workspace_max {hi} on every axis")
        object.__setattr__(self, "workspace_min", lo)
        object.__setattr__(self, "workspace_max", hi)
        if self.max_joint_step is None:
            step = float(JOINT_VELOCITY_MAX.max()) * self.command_period * 1.05
        else:
            step = float(self.max_joint_step)
            if not math.isfinite(step) or step <= 0.0:
                raise ValueError(f"SafetyLimits.max_joint_step must be positive, got {self.max_joint_step!r}")
        object.__setattr__(self, "max_joint_step", step)

    @classmethod
    def from_dict(cls, values: dict) -> "SafetyLimits":
        """Build from a mapping (e.g. a YAML ``safety`` block); unknown keys raise ValueError."""
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown safety settings {sorted(unknown)}; known: {sorted(known)}")
        return cls(**values)


class SafetyMonitor:
    """Per-tick safety checks with a latched stop (see the module docstring).

    Parameters
    ----------
    limits : SafetyLimits, optional
    joint_lower, joint_upper : array-like, shape (6,), optional
        Joint position limits (rad); default the UR3's.

    Attributes
    ----------
    tripped : bool
        True from the first violation until :meth:`reset`.
    reason : str
        The first violation ("" while not tripped).
    trip_time : float or None
        The tick time of the first violation.
    """

    def __init__(self, limits: SafetyLimits | None = None, joint_lower=None, joint_upper=None):
        self.limits = limits or SafetyLimits()
        lower = JOINT_LOWER if joint_lower is None else np.asarray(joint_lower, dtype=float)
        upper = JOINT_UPPER if joint_upper is None else np.asarray(joint_upper, dtype=float)
        if lower.shape != (6,) or upper.shape != (6,):
            raise ValueError(f"joint limits must have shape (6,), got {lower.shape} and {upper.shape}")
        margin = self.limits.joint_margin
        self._lower = (lower + margin).tolist()
        self._upper = (upper - margin).tolist()
        self._lower_max, self._upper_min = max(self._lower), min(self._upper)
        self._box_lo = self.limits.workspace_min
        self._box_hi = self.limits.workspace_max
        # The same limits as arrays, for the compiled checks of the common case (all clear).
        self.lower_array = _frozen(self._lower)
        self.upper_array = _frozen(self._upper)
        self.box_lo_array = _frozen(self._box_lo)
        self.box_hi_array = _frozen(self._box_hi)
        self.reset()

    def reset(self) -> None:
        """Clear the latched stop (and the time history of the watchdog)."""
        self.tripped = False
        self.reason = ""
        self.trip_time: float | None = None
        self._last_time: float | None = None

    def trip(self, reason: str, t: float | None = None):
        """Latch a stop for a reason found elsewhere (IK failure, a cancel, a fault).

        Returns
        -------
        ok : bool
            Always False.
        reason : str
            The latched reason (the first one if already tripped).
        """
        if not self.tripped:
            self.tripped, self.reason, self.trip_time = True, reason, t
        return False, self.reason

    # ----------------------------------------------------------------- checks
    def check_inputs(self, t, q, wrench, q_stamp=None, wrench_stamp=None, tcp_position=None):
        """Check one tick's observations.

        Parameters
        ----------
        t : float
            Tick time (s).
        q : ndarray, shape (6,)
            Measured joint positions (rad).
        wrench : ndarray, shape (6,)
            FT reading (N, N m).
        q_stamp, wrench_stamp : float, optional
            Times the joint state and the wrench were measured; default ``t`` (fresh).
        tcp_position : ndarray, shape (3,), optional
            Measured TCP position (world), checked against the workspace box.

        Returns
        -------
        ok : bool
        reason : str
            "" when ok.
        """
        if self.tripped:
            return False, self.reason
        t = float(t)
        lim = self.limits
        if tcp_position is None and _kernels.is_float_vector(q, 6) and _kernels.is_float_vector(wrench, 6) \
                and _kernels.inputs_within_limits(
                t, self._last_time is not None, 0.0 if self._last_time is None else self._last_time, q, wrench,
                q_stamp is not None, 0.0 if q_stamp is None else float(q_stamp), lim.joint_state_timeout,
                wrench_stamp is not None, 0.0 if wrench_stamp is None else float(wrench_stamp), lim.wrench_timeout,
                lim.max_force, lim.max_moment, self.lower_array, self.upper_array):
            # All clear, decided in one compiled call (command_kernels); anything else is
            # decided, and named, by the checks below.
            self._last_time = t
            return True, ""
        if not math.isfinite(t):
            return self.trip(f"non-finite time {t}", None)
        q_list = _as_list(q, 6, "q")
        w_list = _as_list(wrench, 6, "wrench")
        # A sum is NaN/inf whenever an element is (inf - inf is NaN): one check per vector.
        if not math.isfinite(sum(q_list)):
            return self.trip(f"non-finite joint state {q_list}", t)
        if not math.isfinite(sum(w_list)):
            return self.trip(f"non-finite wrench {w_list}", t)
        if self._last_time is not None and t < self._last_time:
            return self.trip(f"time ran backwards ({t:.4f} s after {self._last_time:.4f} s)", t)
        self._last_time = t
        for name, stamp, timeout in (("joint state", q_stamp, lim.joint_state_timeout),
                                     ("wrench", wrench_stamp, lim.wrench_timeout)):
            if stamp is None:
                continue
            stamp = float(stamp)
            if not math.isfinite(stamp):
                return self.trip(f"non-finite {name} stamp", t)
            if t - stamp > timeout:
                return self.trip(f"stale {name}: {1e3 * (t - stamp):.1f} ms old (limit {1e3 * timeout:.1f} ms)", t)
        fx, fy, fz, mx, my, mz = w_list
        force = math.sqrt(fx * fx + fy * fy + fz * fz)
        if force > lim.max_force:
            return self.trip(f"force limit: |F| = {force:.1f} N > {lim.max_force:.1f} N", t)
        moment = math.sqrt(mx * mx + my * my + mz * mz)
        if moment > lim.max_moment:
            return self.trip(f"moment limit: |M| = {moment:.2f} N m > {lim.max_moment:.2f} N m", t)
        reason = self._joint_limit_reason(q_list, "measured joint")
        if reason:
            return self.trip(reason, t)
        if tcp_position is not None:
            return self.check_workspace(t, tcp_position, "measured TCP")
        return True, ""

    def check_workspace(self, t, position, what: str = "TCP"):
        """Check a TCP position (world, shape (3,)) against the workspace box.

        Returns
        -------
        ok : bool
        reason : str
        """
        if self.tripped:
            return False, self.reason
        reason = self._workspace_reason(_as_list(position, 3, "position"), what)
        if reason:
            return self.trip(reason, t)
        return True, ""

    def check_command(self, t, q_command, q_previous_command, q_measured, tcp_command=None):
        """Check the joint setpoint about to be sent.

        Parameters
        ----------
        t : float
            Tick time (s).
        q_command : ndarray, shape (6,)
            The setpoint.
        q_previous_command : ndarray, shape (6,)
            The previous setpoint (for the step limit).
        q_measured : ndarray, shape (6,)
            Measured joints (for the following error).
        tcp_command : ndarray, shape (3,), optional
            Commanded TCP position (world), checked against the workspace box.

        Returns
        -------
        ok : bool
        reason : str
        """
        if self.tripped:
            return False, self.reason
        lim = self.limits
        vector = _kernels.is_float_vector
        if vector(q_command, 6) and vector(q_previous_command, 6) and vector(q_measured, 6) and (
                tcp_command is None or vector(tcp_command, 3)) and _kernels.command_within_limits(
                q_command, q_previous_command, q_measured, _kernels.ZERO3 if tcp_command is None else tcp_command,
                tcp_command is not None, self.lower_array, self.upper_array, self.box_lo_array, self.box_hi_array,
                lim.max_joint_step, lim.max_following_error):
            return True, ""  # all clear (command_kernels); anything else is named below
        c = _as_list(q_command, 6, "q_command")
        if not math.isfinite(sum(c)):
            return self.trip(f"non-finite joint command {c}", t)
        reason = self._joint_limit_reason(c, "joint command")
        if reason:
            return self.trip(reason, t)
        previous = _as_list(q_previous_command, 6, "q_previous_command")
        step = max([abs(a - b) for a, b in zip(c, previous)])
        if step > lim.max_joint_step:
            return self.trip(f"joint step {step:.4f} rad > {lim.max_joint_step:.4f} rad per command", t)
        measured = _as_list(q_measured, 6, "q_measured")
        error = max([abs(a - b) for a, b in zip(c, measured)])
        if error > lim.max_following_error:
            return self.trip(f"following error {error:.4f} rad > {lim.max_following_error:.4f} rad", t)
        if tcp_command is not None:
            reason = self._workspace_reason(_as_list(tcp_command, 3, "tcp_command"), "commanded TCP")
            if reason:
                return self.trip(reason, t)
        return True, ""

    def _joint_limit_reason(self, q: list, what: str) -> str:
        if min(q) >= self._lower_max and max(q) <= self._upper_min:
            return ""  # the common case, decided without a loop
        for i, (x, lo, hi) in enumerate(zip(q, self._lower, self._upper)):
            if x < lo or x > hi:
                return f"{what} {i} at {x:.3f} rad outside [{lo:.3f}, {hi:.3f}] (limits minus margin)"
        return ""

    def _workspace_reason(self, p: list, what: str) -> str:
        for axis, x, lo, hi in zip("xyz", p, self._box_lo, self._box_hi):
            if not (lo <= x <= hi):  # also catches NaN
                return f"{what} {axis} = {x:.4f} m outside the workspace [{lo:.3f}, {hi:.3f}]"
        return ""


def _frozen(values) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


def _as_list(value, size: int, name: str) -> list:
    if isinstance(value, np.ndarray):
        if value.shape != (size,):
            raise ValueError(f"{name} must have shape ({size},), got {value.shape}")
        return value.tolist()
    values = [float(x) for x in value]
    if len(values) != size:
        raise ValueError(f"{name} must have {size} values, got {len(values)}")
    return values
