"""FT300-like sensor model: white noise, a slowly drifting bias, and tare.

The simulation itself has no sensor noise. A Robotiq FT300 shows about 0.1-0.2 N and
0.005 N m of noise and a bias that drifts slowly with temperature; zeroing it in free space is
the normal practice before a skill. The drift is an Ornstein-Uhlenbeck process (bounded, so a
long run does not wander off), sampled exactly at whatever times the sensor is read. The
per-reading arithmetic is compiled (:mod:`.sensor_kernels`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from peghole_sim_bridge.sensor_kernels import ft300_reading, noisy_reading

_NO_TARE = np.zeros(6)


@dataclass(frozen=True)
class FTNoise:
    """Noise and bias parameters (per axis group: forces N, moments N m)."""

    force_std: float = 0.15
    moment_std: float = 0.005
    bias_force_std: float = 0.3  # stationary spread of the drifting bias
    bias_moment_std: float = 0.01
    bias_time_constant_s: float = 60.0
    initial_offset_force: float = 2.0  # untared offset of a real sensor (removed by tare)
    initial_offset_moment: float = 0.05

    def __post_init__(self):
        for k, v in self.__dict__.items():
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"FTNoise.{k} must be finite and >= 0, got {v}")
        if self.bias_time_constant_s <= 0:
            raise ValueError("FTNoise.bias_time_constant_s must be positive")


class FTSensorModel:
    """Turns the true wrench into a reading; one instance per episode, seeded."""

    def __init__(self, noise: FTNoise, rng: np.random.Generator):
        self.noise = noise
        self.rng = rng
        self._white = np.array([noise.force_std] * 3 + [noise.moment_std] * 3)
        self._bias_std = np.array([noise.bias_force_std] * 3 + [noise.bias_moment_std] * 3)
        offset = np.array([noise.initial_offset_force] * 3 + [noise.initial_offset_moment] * 3)
        self._offset = rng.uniform(-1, 1, 6) * offset
        self._bias = rng.normal(0, 1, 6) * self._bias_std
        self._t = 0.0
        self._tare = np.zeros(6)
        self._time_constant = float(noise.bias_time_constant_s)
        self._buf = np.empty((0, 12))
        self._i = 0

    def _normals(self) -> np.ndarray:
        """12 standard normals (6 white noise, 6 bias innovation) from a pre-drawn block.

        Drawing in blocks of 1024 keeps the per-sample cost low; the stream is the same
        for the same seed.
        """
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal((1024, 12))
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row

    def raw(self, true_wrench: np.ndarray, t: float) -> np.ndarray:
        """Untared reading at time ``t`` (s), shape (6,)."""
        return self._reading(true_wrench, t, _NO_TARE)

    def sample(self, true_wrench: np.ndarray, t: float) -> np.ndarray:
        """Tared reading at time ``t``, shape (6,)."""
        return self._reading(true_wrench, t, self._tare)

    def _advance(self, t: float) -> tuple[np.ndarray, float]:
        """The reading's 12 normals and the time since the previous reading (the clock moves on)."""
        z = self._normals()
        dt = t - self._t
        if dt > 0:  # exact Ornstein-Uhlenbeck step over the time since the last reading
            self._t = t
        return z, float(dt)

    def _reading(self, true_wrench: np.ndarray, t: float, tare: np.ndarray) -> np.ndarray:
        z, dt = self._advance(t)
        out = np.empty(6)
        noisy_reading(np.ascontiguousarray(true_wrench, dtype=float), self._offset, self._bias, self._white,
                      self._bias_std, z, dt, self._time_constant, tare, out)
        return out

    def sample_sensor(self, t: float, sensordata: np.ndarray, force_adr: int, torque_adr: int, previous: np.ndarray,
                      average: bool, site_xmat: np.ndarray, subtree_com: np.ndarray, site_xpos: np.ndarray,
                      payload_mass: float, gravity: np.ndarray, true_out: np.ndarray) -> np.ndarray:
        """Tared reading (6,) at time ``t`` of the payload-compensated wrench of a MuJoCo FT site.

        The same as ``sample(true, t)`` with ``true`` from
        :func:`~peghole_sim_bridge.sensor_kernels.payload_compensated_wrench` of the other
        arguments (written to ``true_out`` (6,)), in one compiled call: the cell reads its
        sensor this way at every command.
        """
        z, dt = self._advance(t)
        out = np.empty(6)
        ft300_reading(sensordata, force_adr, torque_adr, previous, average, site_xmat, subtree_com, site_xpos,
                      payload_mass, gravity, self._offset, self._bias, self._white, self._bias_std, z, dt,
                      self._time_constant, self._tare, true_out, out)
        return out

    def tare(self, true_wrench: np.ndarray, t: float, n_average: int = 20) -> None:
        """Zero the sensor: average a few readings (as the driver does) and subtract them."""
        self._tare = np.mean([self.raw(true_wrench, t) for _ in range(n_average)], axis=0)
