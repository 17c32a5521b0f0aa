"""Compiled health check of the MuJoCo state after physics steps (numba).

Why compiled: :meth:`~peghole_sim_bridge.cell.Cell.step` checks after every call that MuJoCo
raised no warning and that the joint velocities are finite. As numpy reductions on the small
``MjData`` views (the warning counters are a strided int32 view) that cost about 3 us per call,
every 2 ms command of every teaching episode and rollout, about 6 % of the physics' own time;
compiled it is a third of a microsecond.
"""
from __future__ import annotations

import math

import numba

#: What :func:`physics_health` returns when a joint velocity is not finite.
NONFINITE_VELOCITY = -1


@numba.njit(numba.int64(numba.types.Array(numba.int32, 1, "A", readonly=True),
                        numba.types.Array(numba.float64, 1, "C", readonly=True)), cache=True, nogil=True)
def physics_health(warning_counts, qvel):
    """The total of MuJoCo's warning counters, or :data:`NONFINITE_VELOCITY` if any ``qvel`` is not finite."""
    for i in range(qvel.shape[0]):
        if not math.isfinite(qvel[i]):
            return NONFINITE_VELOCITY
    total = 0
    for i in range(warning_counts.shape[0]):
        total += warning_counts[i]
    return total
