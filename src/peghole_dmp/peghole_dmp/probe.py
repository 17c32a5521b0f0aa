"""The contact probe: one wobble of the pressed peg around a small cone.

Pressed flat beside the hole, the peg's face is carried by a statically indeterminate patch of
plate, and the 2-3 degree vision yaw error moves its reaction as far as a change of the hole's
direction does. Tilting the peg a little toward every side in turn lowers, at some point, the
side that hangs over the hole; that side finds no support, and the phase of the revolution at
which the reaction changes tells the direction whatever the yaw. The robot's executor
(``ExecutionConfig.contact_probe_deg``) and the teaching stand-in use this same wobble, so the
demonstrations' and the robot's first contacts look alike to the classifier.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["probe_duration", "probe_tilt"]


def probe_duration(period: float, ramp: float) -> float:
    """Seconds the probe lasts: the revolution and a ramp at each end."""
    return float(period) + 2.0 * float(ramp)


def probe_tilt(u: float, amplitude: float, period: float, ramp: float) -> tuple[np.ndarray, bool]:
    """The probe's tilt ``u`` seconds into it.

    Parameters
    ----------
    u : float
        Seconds since the probe started.
    amplitude : float
        Cone half-angle (rad).
    period : float
        Seconds of the one revolution (> 0).
    ramp : float
        Seconds over which the tilt grows from 0 before the revolution and shrinks back to 0
        after it (smoothstep: no step in the tilt rate); 0 for none.

    Returns
    -------
    tilt : ndarray, shape (3,)
        Rotation vector in the peg's (held pose's) frame: x and y components only.
    done : bool
        True once the probe is over (``tilt`` is then zero).
    """
    if not period > 0.0 or not ramp >= 0.0:
        raise ValueError(f"probe period must be > 0 and ramp >= 0, got {period!r} and {ramp!r}")
    total = probe_duration(period, ramp)
    if u >= total:
        return np.zeros(3), True
    if ramp > 0.0 and u < ramp:
        grow = max(u, 0.0) / ramp
    elif ramp > 0.0 and u > ramp + period:
        grow = (total - u) / ramp
    else:
        grow = 1.0
    grow = grow * grow * (3.0 - 2.0 * grow)
    angle = 2.0 * math.pi * min(max(u - ramp, 0.0), period) / period
    tilt = amplitude * grow
    return np.array([tilt * math.cos(angle), tilt * math.sin(angle), 0.0]), False
