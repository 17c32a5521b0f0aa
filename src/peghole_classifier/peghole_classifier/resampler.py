"""Resample a timestamped wrench stream (e.g. 500 Hz FT300) to the classification rate (50 Hz).

Output sample k is the mean of the input samples whose stamps fall in the bin
``[t0 + k dt, t0 + (k + 1) dt)`` (a boxcar average, which also low-pass filters the sensor
noise), stamped at the bin centre. A bin is emitted once a later stamp proves it complete, so
the latency is one bin. Bins left empty by an input slower than the output rate (but within
``max_gap_s``) are filled by linear interpolation between the last bin mean and the newest
input sample.

Bad input never crashes and is never used silently: non-finite samples or stamps, repeated
and out-of-order stamps are skipped and counted in :attr:`Resampler.counters`; a jump in the
stamps longer than ``max_gap_s`` is a gap: the partial bin is emitted, the grid restarts at the
new stamp and the next output carries ``after_gap=True`` (the scorer resets its window there).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class ResampledSample:
    """One output sample.

    Attributes
    ----------
    stamp : float
        Bin centre, seconds.
    values : ndarray, shape (n_features,)
    n_inputs : int
        Input samples averaged (0 for an interpolated bin).
    after_gap : bool
        First sample after a gap (or the very first sample).
    """

    stamp: float
    values: np.ndarray
    n_inputs: int
    after_gap: bool


class Resampler:
    """Bin-averaging resampler with gap detection.

    Parameters
    ----------
    rate_hz : float
        Output rate (50 Hz by default).
    n_features : int
    max_gap_s : float
        A stamp jump larger than this is a gap (default 0.1 s = 5 output periods).
    """

    def __init__(self, rate_hz: float = 50.0, n_features: int = 6, max_gap_s: float = 0.1):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz}")
        if not (math.isfinite(max_gap_s) and max_gap_s > 0):
            raise ValueError(f"max_gap_s must be finite and > 0, got {max_gap_s}")
        self.dt = 1.0 / rate_hz
        self.n_features = int(n_features)
        self.max_gap_s = float(max_gap_s)
        self.counters = {"accepted": 0, "non_finite": 0, "out_of_order": 0, "duplicate_stamp": 0,
                         "gaps": 0, "emitted": 0, "interpolated": 0}
        self.reset()

    def reset(self) -> None:
        """Drop the partial bin and restart the grid at the next stamp."""
        self._t0: float | None = None
        self._last_stamp: float | None = None
        self._bin: int = 0
        self._sum = np.zeros(self.n_features)
        self._count = 0
        self._last_emitted: ResampledSample | None = None
        self._next_after_gap = True

    def push(self, stamp: float, sample) -> list[ResampledSample]:
        """Add one input sample; return the output samples completed by it (often none).

        Raises
        ------
        ValueError
            If ``sample`` does not have shape (n_features,).
        """
        values = np.asarray(sample, dtype=np.float64)
        if values.shape != (self.n_features,):
            raise ValueError(f"sample must have shape ({self.n_features},), got {values.shape}")
        try:
            stamp = float(stamp)
        except (TypeError, ValueError):
            self.counters["non_finite"] += 1
            return []
        if not (math.isfinite(stamp) and np.isfinite(values).all()):
            self.counters["non_finite"] += 1
            return []
        if self._last_stamp is not None:
            if stamp < self._last_stamp:
                self.counters["out_of_order"] += 1
                return []
            if stamp == self._last_stamp:
                self.counters["duplicate_stamp"] += 1
                return []
        out: list[ResampledSample] = []
        if self._last_stamp is not None and stamp - self._last_stamp > self.max_gap_s:
            self.counters["gaps"] += 1
            out.extend(self._flush_partial())
            self.reset()
        if self._t0 is None:
            self._t0 = stamp
        self._last_stamp = stamp
        self.counters["accepted"] += 1
        # Small epsilon: a stamp on a bin edge (t0 + k dt in floating point) belongs to bin k.
        index = int(math.floor((stamp - self._t0) / self.dt + 1e-9))
        if index > self._bin:
            completed = self._emit_current()
            if completed is not None:
                out.append(completed)
                out.extend(self._interpolate(completed, values, index))
            self._bin = index
        self._sum += values
        self._count += 1
        return out

    # ------------------------------------------------------------------ internals
    def _emit_current(self) -> ResampledSample | None:
        if self._count == 0:
            return None
        sample = ResampledSample(self._t0 + (self._bin + 0.5) * self.dt, self._sum / self._count, self._count,
                                 self._next_after_gap)
        self._next_after_gap = False
        self._sum = np.zeros(self.n_features)
        self._count = 0
        self._last_emitted = sample
        self.counters["emitted"] += 1
        return sample

    def _interpolate(self, previous: ResampledSample, new_values: np.ndarray, new_index: int) -> list[ResampledSample]:
        """Fill bins strictly between the emitted one and ``new_index`` (input slower than output)."""
        filled = []
        n_missing = new_index - self._bin - 1
        for j in range(1, n_missing + 1):
            frac = j / (n_missing + 1)
            filled.append(ResampledSample(previous.stamp + j * self.dt,
                                          previous.values + frac * (new_values - previous.values), 0, False))
        self.counters["emitted"] += len(filled)
        self.counters["interpolated"] += len(filled)
        return filled

    def _flush_partial(self) -> list[ResampledSample]:
        sample = self._emit_current()
        return [] if sample is None else [sample]
