"""Validation of joint commands before they reach the physics, and the command watchdog.

Pure logic (numpy only, no rclpy), so the bridge node stays a thin translation layer and these
rules are unit-tested without ROS. The rules mirror what a careful real cell does in front of the
UR servo loop: a setpoint is applied only if it has the right length, is finite, lies inside the
joint limits and does not jump further than a configured step from the previous setpoint.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

#: Rejection reasons, as counted by :class:`CommandGuard` (keys of ``CommandGuard.rejected``).
REJECT_LENGTH = "length"
REJECT_NOT_FINITE = "not_finite"
REJECT_LIMITS = "limits"
REJECT_JUMP = "jump"
REJECT_FAULTED = "faulted"
REJECT_REASONS = (REJECT_LENGTH, REJECT_NOT_FINITE, REJECT_LIMITS, REJECT_JUMP, REJECT_FAULTED)


@dataclass(frozen=True)
class Verdict:
    """Outcome of checking one command.

    Attributes
    ----------
    accepted : bool
        True when the command may be applied.
    kind : str
        "" when accepted, else one of :data:`REJECT_REASONS`.
    reason : str
        Human-readable reason naming the offending value ("" when accepted).
    setpoint : numpy.ndarray or None
        The validated setpoint (float64 copy), None when rejected.
    """

    accepted: bool
    kind: str = ""
    reason: str = ""
    setpoint: np.ndarray | None = None


def _as_limit_array(values: Sequence[float], n_joints: int, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n_joints,):
        raise ValueError(f"{name} must have {n_joints} values, got {arr.size}: {list(arr)!r}")
    return arr


class CommandGuard:
    """Checks streamed joint setpoints against length, finiteness, limits and step size.

    The guard keeps the reference the next command is compared with for the jump check: the
    last accepted setpoint, or whatever the owner sets with :meth:`set_reference` (the held
    position after a reset or a watchdog timeout), so that a stream resuming far from where the
    arm is held is rejected instead of yanking the arm.

    Parameters
    ----------
    lower, upper : sequence of float
        Joint position limits (rad), one per joint; ``lower < upper``.
    max_step_rad : float
        Largest allowed ``|q_new - q_reference|`` on any joint (rad), > 0.
    """

    def __init__(self, lower: Sequence[float], upper: Sequence[float], max_step_rad: float):
        lower_arr = np.asarray(lower, dtype=float).reshape(-1)
        self.n_joints = int(lower_arr.size)
        if self.n_joints == 0:
            raise ValueError("lower limits are empty: need one limit per joint")
        self.lower = _as_limit_array(lower, self.n_joints, "lower")
        self.upper = _as_limit_array(upper, self.n_joints, "upper")
        if not np.all(self.lower < self.upper):
            raise ValueError(f"every lower limit must be below its upper limit: lower={list(self.lower)!r}, upper={list(self.upper)!r}")
        if not (math.isfinite(max_step_rad) and max_step_rad > 0.0):
            raise ValueError(f"max_step_rad must be a finite positive number, got {max_step_rad!r}")
        self.max_step_rad = float(max_step_rad)
        self._reference: np.ndarray | None = None
        self.accepted = 0
        self.rejected: dict[str, int] = {kind: 0 for kind in REJECT_REASONS}

    @property
    def reference(self) -> np.ndarray | None:
        """The setpoint the next command's step is measured from (None: no jump check yet)."""
        return None if self._reference is None else self._reference.copy()

    def set_reference(self, q: Iterable[float]) -> None:
        """Set the position the next command's jump is measured from (e.g. the held position)."""
        ref = np.asarray(list(q), dtype=float)
        if ref.shape != (self.n_joints,) or not np.all(np.isfinite(ref)):
            raise ValueError(f"reference must be {self.n_joints} finite values, got {list(ref)!r}")
        self._reference = ref

    @property
    def rejected_total(self) -> int:
        """Number of commands rejected so far, all reasons together."""
        return sum(self.rejected.values())

    def check(self, values: Sequence[float]) -> Verdict:
        """Check a command without changing the guard's state or counters.

        Parameters
        ----------
        values : sequence of float
            The commanded joint positions, in joint order.

        Returns
        -------
        Verdict
        """
        try:
            q = np.asarray(values, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            return Verdict(False, REJECT_NOT_FINITE, f"values are not numbers: {exc}")
        if q.shape != (self.n_joints,):
            return Verdict(False, REJECT_LENGTH, f"expected {self.n_joints} values, got {q.size}")
        bad = np.flatnonzero(~np.isfinite(q))
        if bad.size:
            j = int(bad[0])
            return Verdict(False, REJECT_NOT_FINITE, f"joint {j} value {float(q[j])} is not finite")
        outside = np.flatnonzero((q < self.lower) | (q > self.upper))
        if outside.size:
            j = int(outside[0])
            return Verdict(
                False, REJECT_LIMITS,
                f"joint {j} value {q[j]:.6g} rad is outside [{self.lower[j]:.6g}, {self.upper[j]:.6g}]",
            )
        if self._reference is not None:
            step = np.abs(q - self._reference)
            j = int(np.argmax(step))
            if step[j] > self.max_step_rad:
                return Verdict(
                    False, REJECT_JUMP,
                    f"joint {j} jumps {step[j]:.6g} rad from {self._reference[j]:.6g} to {q[j]:.6g} "
                    f"(max step {self.max_step_rad:.6g} rad)",
                )
        return Verdict(True, setpoint=q.copy())

    def submit(self, values: Sequence[float]) -> Verdict:
        """Check a command, count the outcome and, if accepted, make it the new reference."""
        verdict = self.check(values)
        self._count(verdict)
        if verdict.accepted:
            self._reference = verdict.setpoint.copy()
        return verdict

    def reject_faulted(self, why: str) -> Verdict:
        """Count and return a rejection because the cell cannot take commands (e.g. physics error)."""
        verdict = Verdict(False, REJECT_FAULTED, why)
        self._count(verdict)
        return verdict

    def _count(self, verdict: Verdict) -> None:
        if verdict.accepted:
            self.accepted += 1
        else:
            self.rejected[verdict.kind] += 1


class CommandWatchdog:
    """Detects a command stream that stopped for longer than a timeout.

    The watchdog is armed by the first command (a cell nobody commands is not an error) and
    reports the timeout once per silence: :meth:`poll` returns True exactly on the first poll
    after the timeout, so the owner can switch to holding and log a single warning.

    Parameters
    ----------
    timeout_s : float
        Silence (s) after which the stream counts as stopped, > 0.
    """

    def __init__(self, timeout_s: float):
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ValueError(f"timeout_s must be a finite positive number, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self._last_feed: float | None = None
        self._tripped = False
        self.trips = 0

    def feed(self, now: float) -> None:
        """Record a command received at time ``now`` (s, monotonic); re-arms after a trip."""
        self._last_feed = now
        self._tripped = False

    def disarm(self) -> None:
        """Forget the stream (e.g. after a reset or when another source took over)."""
        self._last_feed = None
        self._tripped = False

    @property
    def tripped(self) -> bool:
        """True while the stream is considered stopped (until the next :meth:`feed`)."""
        return self._tripped

    def poll(self, now: float) -> bool:
        """Return True once, when the armed stream has been silent longer than the timeout."""
        if self._last_feed is None or self._tripped:
            return False
        if now - self._last_feed > self.timeout_s:
            self._tripped = True
            self.trips += 1
            return True
        return False


@dataclass
class LogThrottle:
    """Lets one message per key through per period and counts the ones it swallowed.

    Used so that a flood of bad commands (500 Hz) logs a reason a few times per second, with the
    number suppressed in between, instead of flooding the log or hiding the count.

    Parameters
    ----------
    period_s : float
        Minimum time (s) between two messages of the same key.
    """

    period_s: float
    _last: dict[str, float] = field(default_factory=dict)
    _suppressed: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s >= 0.0):
            raise ValueError(f"period_s must be a finite non-negative number, got {self.period_s!r}")

    def allow(self, key: str, now: float) -> tuple[bool, int]:
        """Return ``(emit, suppressed_since_last)`` for a message of ``key`` at time ``now``."""
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False, 0
        self._last[key] = now
        return True, self._suppressed.pop(key, 0)
