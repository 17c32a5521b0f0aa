"""The last command ticks of a goal, kept for the post-mortem of a stop.

A safety stop on a real cell (a force-limit trip at first contact, a stale input) is decided on
one sample; what led to it (late wake-ups of the command thread, inputs that arrived in a burst,
the sub-phase of the approach, the force over the last tenth of a second) is gone by the time
anyone looks. The skill-execution node records every tick of a goal here, in a fixed ring of
preallocated rows (no allocation on the 500 Hz thread), and puts :meth:`FlightRecorder.summary`
into the stop event it publishes; :meth:`FlightRecorder.snapshot` gives the rows themselves (the
node writes them to an npz file when ``stop_record_dir`` is set). Plain numpy: no ROS here.
"""
from __future__ import annotations

import math
import threading

import numpy as np

__all__ = ["COLUMNS", "STATE_CODES", "FlightRecorder"]

#: Executor states (peghole_dmp.execution.SkillExecutor.state), with the approach split into
#: before and after the first contact; code = index.
STATE_CODES = ("init", "approach", "contact", "running", "stopping", "done", "none")

#: Columns of one row. Ages are seconds from the receive time of the input used on the tick to
#: the tick's time; ``wrench_delivery`` is seconds from the wrench's sensor stamp to its arrival;
#: ``gap`` is the time since the previous tick; ``blind`` is 1 on a tick the skill stood still
#: for lack of fresh input.
COLUMNS = ("t", "gap", "q_age", "wrench_age", "wrench_delivery", "fx", "fy", "fz", "mx", "my", "mz",
           "force", "blind", "state", "q0", "q1", "q2", "q3", "q4", "q5",
           "cmd0", "cmd1", "cmd2", "cmd3", "cmd4", "cmd5")
_COL = {name: i for i, name in enumerate(COLUMNS)}
_Q = _COL["q0"]
_CMD = _COL["cmd0"]
_W = _COL["fx"]


class FlightRecorder:
    """A ring of the last ``capacity`` ticks.

    Parameters
    ----------
    capacity : int
        Rows kept (>= 2); 1000 is 2 s at the 500 Hz command rate.

    Attributes
    ----------
    rows_ : ndarray, shape (capacity, len(COLUMNS))
        The ring (NaN where nothing was recorded).
    count_ : int
        Ticks recorded since the last :meth:`clear`.
    """

    def __init__(self, capacity: int = 1000):
        if not (isinstance(capacity, int) and capacity >= 2):
            raise ValueError(f"capacity must be an int >= 2, got {capacity!r}")
        self.rows_ = np.full((capacity, len(COLUMNS)), np.nan)
        self.count_ = 0
        self._last_t = math.nan
        # The command thread records while the node's executor thread reads a stop's rows: the
        # lock keeps a reader from copying a row half written (uncontended, well under 1 us).
        self._lock = threading.Lock()

    @property
    def capacity(self) -> int:
        return self.rows_.shape[0]

    def clear(self) -> None:
        """Forget every row (a new goal)."""
        with self._lock:
            self.rows_.fill(np.nan)
            self.count_ = 0
            self._last_t = math.nan

    def record(self, t: float, q, q_received: float | None, wrench, wrench_received: float | None,
               wrench_delivery: float | None, command, blind: bool, state: str) -> None:
        """Add one tick.

        Parameters
        ----------
        t : float
            The tick's time (s, the clock of the receive times).
        q : array_like, shape (6,)
            Joint positions used on the tick (NaN when there were none).
        q_received, wrench_received : float or None
            Receive times of those inputs (same clock as ``t``).
        wrench : array_like, shape (6,)
            The wrench used (sensor frame).
        wrench_delivery : float or None
            Seconds from the wrench's sensor stamp to its arrival (None when unknown).
        command : array_like, shape (6,) or None
            The setpoint published on the tick (None: nothing published).
        blind : bool
        state : str
            One of :data:`STATE_CODES`.
        """
        with self._lock:
            row = self.rows_[self.count_ % self.capacity]
            row[0] = t
            row[1] = t - self._last_t
            row[2] = math.nan if q_received is None else t - q_received
            row[3] = math.nan if wrench_received is None else t - wrench_received
            row[4] = math.nan if wrench_delivery is None else wrench_delivery
            row[_W:_W + 6] = wrench
            row[_COL["force"]] = math.sqrt(float(row[_W] ** 2 + row[_W + 1] ** 2 + row[_W + 2] ** 2))
            row[_COL["blind"]] = 1.0 if blind else 0.0
            row[_COL["state"]] = STATE_CODES.index(state) if state in STATE_CODES else len(STATE_CODES) - 1
            row[_Q:_Q + 6] = q
            if command is None:
                row[_CMD:_CMD + 6] = math.nan
            else:
                row[_CMD:_CMD + 6] = command
            self._last_t = t
            self.count_ += 1

    def snapshot(self) -> dict[str, np.ndarray]:
        """The recorded rows, oldest first: ``{column: array of shape (n,)}``."""
        with self._lock:
            n = min(self.count_, self.capacity)
            start = self.count_ % self.capacity if self.count_ > self.capacity else 0
            rows = np.roll(self.rows_, -start, axis=0)[:n].copy()
        return {name: rows[:, i] for i, name in enumerate(COLUMNS)}

    def summary(self, t_event: float, window_s: float = 0.5) -> dict:
        """Figures of the ticks up to ``t_event`` (the stop's tick) over the last ``window_s``.

        Returns
        -------
        dict
            ``ticks`` (in the window), ``max_gap_ms`` (longest time between ticks) and when it
            ended (``max_gap_end_ms``, before the event), ``blind_ticks``, the largest input ages
            (``max_q_age_ms``, ``max_wrench_age_ms``) and delivery (``max_wrench_delivery_ms``), ``state``
            (the executor's state on the event's tick and ``states`` seen in the window), the force
            ``force_n_before`` 2, 10, 20, 50 and 100 ms before the event (the newest tick at or
            before each), and ``max_command_step_rad`` (largest joint setpoint change between ticks).
        """
        s = self.snapshot()
        t = s["t"]
        keep = (t <= t_event + 1e-9) & (t >= t_event - window_s)
        if not keep.any():
            return {"ticks": 0}
        w = {k: v[keep] for k, v in s.items()}
        gaps = w["gap"][1:] if len(w["gap"]) > 1 else np.zeros(1)
        i_gap = int(np.nanargmax(gaps)) + 1 if np.isfinite(gaps).any() else 0

        def ms(values) -> float | None:
            finite = values[np.isfinite(values)]
            return round(float(finite.max()) * 1e3, 3) if finite.size else None

        before = {}
        for dt_ms in (2, 10, 20, 50, 100):
            idx = np.nonzero(w["t"] <= t_event - dt_ms * 1e-3 + 1e-9)[0]
            before[str(dt_ms)] = round(float(w["force"][idx[-1]]), 2) if idx.size else None
        cmd = np.stack([w[f"cmd{j}"] for j in range(6)], axis=1)
        steps = np.abs(np.diff(cmd, axis=0))
        steps = steps[np.all(np.isfinite(steps), axis=1)]
        codes = sorted({int(c) for c in w["state"] if np.isfinite(c)})
        return {
            "ticks": int(keep.sum()), "window_s": window_s,
            "max_gap_ms": round(float(gaps[i_gap - 1]) * 1e3, 3) if i_gap else None,
            "max_gap_end_ms": round((t_event - float(w["t"][i_gap])) * 1e3, 1) if i_gap else None,
            "blind_ticks": int(np.nansum(w["blind"])),
            "max_q_age_ms": ms(w["q_age"]), "max_wrench_age_ms": ms(w["wrench_age"]),
            "max_wrench_delivery_ms": ms(w["wrench_delivery"]),
            "state": STATE_CODES[int(w["state"][-1])] if np.isfinite(w["state"][-1]) else None,
            "states": [STATE_CODES[c] for c in codes],
            "force_n_before_ms": before,
            "max_force_n": round(float(np.nanmax(w["force"])), 2),
            "max_command_step_rad": round(float(steps.max()), 6) if steps.size else None,
        }
