r"""Per-step rewards of the paper: the general form (eq. 7), hole search (eq. 8), insertion (eq. 9).

Equations as printed::

    r(t)   = exp(-alpha (X^g - X(t)) - beta / (Y^s - Y(t)))                     (7)
    r^s(t) = exp(-alpha F_xyz(t) - beta M_xyz(t) - gamma R_xyz(t))               (8)
    r^i(t) = exp(-alpha F_xy(t)  - beta M_xyz(t) - gamma P_z(t))                 (9)

    F_xyz(t) = sum_a |F_a^g - F_a(t)|, likewise M and P;  R_xyz(t) = sum_a 1 / |R_a^s - R_a(t)|

What the paper leaves out, and what is chosen here:

- Eq. 7 has no absolute values; eq. 8-9 define every term as a sum of absolute differences, so
  eq. 7 is implemented the same way (L1 distance to the target, inverse L1 distances to the start).
- **The inverse terms are unbounded**: 1/|R^s - R(t)| is infinite at the start configuration
  (at t = 0 exactly, R(0) = R^s) and on any axis that does not move (a tilt search leaves some
  axis near its start), so r = exp(-inf) = 0 and the value near the start is decided by sensor
  noise. Each term is replaced by 1 / (|R^s - R(t)| + delta) with ``delta`` > 0 (``floor``): it
  is continuous, decreasing, equals the paper's term to relative error delta / |d| once
  |d| >> delta, and is bounded by 1/delta per axis. Choose delta at the resolution of the
  quantity (the paper's target margin is 0.001); a constant term (an axis that never moves) only
  scales every reward by the same factor, which the PoWER update is invariant to, or give that
  axis a zero weight.
- **Strictly positive and finite**: PoWER treats the returns as an improper probability, and a
  reward that underflows to 0 (a large force spike: exp(-745) is 0 in float64) removes a rollout
  from every weighted sum. The exponent is clipped at ``max_exponent`` (default 50), so every
  reward lies in [exp(-max_exponent), 1] (exp(-50) ~ 2e-22): the clip only flattens rollouts that
  are already hopeless.
- Eq. 9 prints F_{x,y} (Table 1 lists F_{x,y,z} among the reward states); the weights here may be
  scalars or one value per axis, so eq. 9's choice is ``alpha = [a, a, 0]`` (the commanded push
  F_z of the insertion is not penalised); see config/learning.yaml.
- The paper sets F^g, M^g, R^s, P^g to zero; here they are arguments, taken from the
  demonstrations (or the measured start) by the caller. Weights alpha, beta, gamma are not given
  in the paper; config/learning.yaml has starting values.

All functions take per-step arrays (one row per 50 Hz sample) and return rewards of shape (n,).
Bad shapes or non-finite values raise ValueError naming the argument and its shape.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_MAX_EXPONENT",
    "l1_distance",
    "bounded_inverse_distance",
    "exponential_reward",
    "general_reward",
    "hole_search_reward",
    "insertion_reward",
    "HoleSearchReward",
    "InsertionReward",
]

DEFAULT_MAX_EXPONENT = 50.0


# ----------------------------------------------------------------------------- validation
def per_step(values, name: str, n_axes: int | None = None) -> np.ndarray:
    """Validate per-step values: shape (n,) or (n, n_axes) -> float array of shape (n, n_axes).

    A 1-D array is one axis per step (only allowed when ``n_axes`` is 1 or None).
    """
    array = np.asarray(values, dtype=float)
    if array.ndim == 1 and n_axes in (None, 1):
        array = array[:, np.newaxis]
    if array.ndim != 2 or array.shape[0] < 1 or (n_axes is not None and array.shape[1] != n_axes):
        want = "(n, k)" if n_axes is None else f"(n, {n_axes})"
        raise ValueError(f"{name} must have shape {want} (one row per time step), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return array


def _reference(value, n_axes: int, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(n_axes, float(array))
    if array.shape != (n_axes,):
        raise ValueError(f"{name} must be a scalar or have shape ({n_axes},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return array


def _weights(value, n_axes: int, name: str) -> np.ndarray:
    array = _reference(value, n_axes, name)
    if np.any(array < 0.0):
        raise ValueError(f"{name} must be >= 0 (a negative weight would reward moving away), got {array}")
    return array


def _positive(value, name: str) -> float:
    number = float(value)
    if not np.isfinite(number) or number <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return number


def _same_length(*arrays_and_names) -> int:
    lengths = {name: a.shape[0] for a, name in arrays_and_names}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"per-step arrays disagree in length (rows): {lengths}")
    return next(iter(lengths.values()))


# ----------------------------------------------------------------------------- building blocks
def l1_distance(values, target, name: str = "values") -> np.ndarray:
    """Per-axis absolute distance |target_a - values_a(t)|.

    Parameters
    ----------
    values : array-like, shape (n, k) or (n,)
    target : float or array-like, shape (k,)

    Returns
    -------
    distance : ndarray, shape (n, k)
    """
    values = per_step(values, name)
    return np.abs(_reference(target, values.shape[1], f"{name} target") - values)


def bounded_inverse_distance(values, start, floor: float, name: str = "values") -> np.ndarray:
    """Per-axis bounded inverse distance 1 / (|start_a - values_a(t)| + floor).

    The paper's 1/|Y^s - Y(t)| is infinite at the start; adding ``floor`` bounds every entry by
    1/floor while keeping it continuous and decreasing in the distance.

    Parameters
    ----------
    values : array-like, shape (n, k) or (n,)
    start : float or array-like, shape (k,)
    floor : float
        delta > 0, in the units of ``values``.

    Returns
    -------
    inverse : ndarray, shape (n, k)
        Entries in (0, 1/floor].
    """
    values = per_step(values, name)
    floor = _positive(floor, f"{name} floor")
    return 1.0 / (np.abs(_reference(start, values.shape[1], f"{name} start") - values) + floor)


def exponential_reward(exponent, max_exponent: float = DEFAULT_MAX_EXPONENT) -> np.ndarray:
    """r = exp(-min(x, max_exponent)) for a non-negative exponent x of shape (n,).

    Returns
    -------
    reward : ndarray, shape (n,)
        In [exp(-max_exponent), 1]: strictly positive and finite.
    """
    x = np.asarray(exponent, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"exponent must have shape (n,), got {x.shape}")
    if np.any(np.isnan(x)) or np.any(x < 0.0):
        raise ValueError("exponent must be >= 0 and not NaN")
    return np.exp(-np.minimum(x, _positive(max_exponent, "max_exponent")))


# ----------------------------------------------------------------------------- rewards
def general_reward(x, x_target, alpha, y=None, y_start=None, beta=0.0, *,
                   inverse_floor: float = 1e-3, max_exponent: float = DEFAULT_MAX_EXPONENT) -> np.ndarray:
    """The general reward, eq. 7: exp(-alpha . |X^g - X(t)| - beta . 1/(|Y^s - Y(t)| + delta)).

    Parameters
    ----------
    x : array-like, shape (n, k) or (n,)
        X(t), quantities that should approach ``x_target``.
    x_target : float or array-like, shape (k,)
        X^g.
    alpha : float or array-like, shape (k,)
        Weights >= 0 per axis of X.
    y : array-like, shape (n, m) or (n,), optional
        Y(t), quantities that should move away from ``y_start`` (omit to drop the second term).
    y_start : float or array-like, shape (m,), optional
        Y^s (required with ``y``).
    beta : float or array-like, shape (m,)
        Weights >= 0 per axis of Y.
    inverse_floor : float
        delta of the bounded inverse term (see the module docstring).
    max_exponent : float
        Clip of the exponent; rewards are >= exp(-max_exponent).

    Returns
    -------
    reward : ndarray, shape (n,)
        In [exp(-max_exponent), 1].
    """
    x_arr = per_step(x, "x")
    exponent = l1_distance(x_arr, x_target, "x") @ _weights(alpha, x_arr.shape[1], "alpha")
    if y is not None:
        if y_start is None:
            raise ValueError("y_start is required when y is given")
        y_arr = per_step(y, "y")
        _same_length((x_arr, "x"), (y_arr, "y"))
        inverse = bounded_inverse_distance(y_arr, y_start, inverse_floor, "y")
        exponent = exponent + inverse @ _weights(beta, y_arr.shape[1], "beta")
    return exponential_reward(exponent, max_exponent)


def hole_search_reward(forces, moments, rotations, *, alpha, beta, gamma,
                       force_target=0.0, moment_target=0.0, rotation_start=0.0,
                       rotation_floor: float = 1e-3,
                       max_exponent: float = DEFAULT_MAX_EXPONENT) -> np.ndarray:
    """Hole-search reward r^s, eq. 8.

    Parameters
    ----------
    forces : array-like, shape (n, 3)
        F(t), N, in the tool frame.
    moments : array-like, shape (n, 3)
        M(t), N m.
    rotations : array-like, shape (n, 3)
        R(t), rotation vector (rad) of the tool relative to the reference axis.
    alpha, beta, gamma : float or array-like, shape (3,)
        Weights >= 0 of the force, moment and rotation terms (per axis if arrays).
    force_target, moment_target : float or array-like, shape (3,)
        F^g, M^g (the paper: 0).
    rotation_start : float or array-like, shape (3,)
        R^s (the paper: 0).
    rotation_floor : float
        delta (rad) bounding each 1/|R^s - R(t)| term by 1/delta.
    max_exponent : float

    Returns
    -------
    reward : ndarray, shape (n,)
        In [exp(-max_exponent), 1].
    """
    F = per_step(forces, "forces", 3)
    M = per_step(moments, "moments", 3)
    R = per_step(rotations, "rotations", 3)
    _same_length((F, "forces"), (M, "moments"), (R, "rotations"))
    exponent = (
        l1_distance(F, force_target, "forces") @ _weights(alpha, 3, "alpha")
        + l1_distance(M, moment_target, "moments") @ _weights(beta, 3, "beta")
        + bounded_inverse_distance(R, rotation_start, rotation_floor, "rotations") @ _weights(gamma, 3, "gamma")
    )
    return exponential_reward(exponent, max_exponent)


def insertion_reward(forces, moments, z, *, alpha, beta, gamma,
                     force_target=0.0, moment_target=0.0, z_target=0.0,
                     max_exponent: float = DEFAULT_MAX_EXPONENT) -> np.ndarray:
    """Peg-insertion reward r^i, eq. 9.

    Parameters
    ----------
    forces : array-like, shape (n, 3)
        F(t), N. Eq. 9 uses x and y only: pass ``alpha = [a, a, 0]``.
    moments : array-like, shape (n, 3)
        M(t), N m.
    z : array-like, shape (n,) or (n, 1)
        P_z(t), m, tool z relative to the reference (e.g. the hole bottom, P^g = 0).
    alpha, beta : float or array-like, shape (3,)
    gamma : float
        Weight of |P^g - P_z(t)| (1/m).
    force_target, moment_target : float or array-like, shape (3,)
    z_target : float
        P^g.
    max_exponent : float

    Returns
    -------
    reward : ndarray, shape (n,)
        In [exp(-max_exponent), 1].
    """
    F = per_step(forces, "forces", 3)
    M = per_step(moments, "moments", 3)
    P = per_step(z, "z", 1)
    _same_length((F, "forces"), (M, "moments"), (P, "z"))
    exponent = (
        l1_distance(F, force_target, "forces") @ _weights(alpha, 3, "alpha")
        + l1_distance(M, moment_target, "moments") @ _weights(beta, 3, "beta")
        + l1_distance(P, z_target, "z") @ _weights(gamma, 1, "gamma")
    )
    return exponential_reward(exponent, max_exponent)


# ----------------------------------------------------------------------------- configured rewards
def _tuple3(value) -> tuple:
    array = np.atleast_1d(np.asarray(value, dtype=float))
    return tuple(float(v) for v in array)


@dataclass(frozen=True)
class HoleSearchReward:
    """Eq. 8 with its weights (config/learning.yaml ``rewards.hole_search``) and references.

    Call it with ``forces (n, 3), moments (n, 3), rotations (n, 3)`` -> rewards (n,).
    """

    alpha: tuple = (0.05,)
    beta: tuple = (0.5,)
    gamma: tuple = (0.002,)
    rotation_floor: float = 0.01
    max_exponent: float = DEFAULT_MAX_EXPONENT
    force_target: tuple = (0.0, 0.0, 0.0)
    moment_target: tuple = (0.0, 0.0, 0.0)
    rotation_start: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        # Validate once at construction so a bad config fails before any rollout.
        for name in ("alpha", "beta", "gamma"):
            _weights(np.asarray(getattr(self, name)).squeeze(), 3, name)
        for name in ("force_target", "moment_target", "rotation_start"):
            _reference(np.asarray(getattr(self, name)).squeeze(), 3, name)
        _positive(self.rotation_floor, "rotation_floor")
        _positive(self.max_exponent, "max_exponent")

    @classmethod
    def from_config(cls, section: Mapping, *, force_target=0.0, moment_target=0.0,
                    rotation_start=0.0) -> "HoleSearchReward":
        """From the ``rewards.hole_search`` mapping plus the references of this skill."""
        return cls(alpha=_tuple3(section["alpha"]), beta=_tuple3(section["beta"]),
                   gamma=_tuple3(section["gamma"]), rotation_floor=float(section["rotation_floor"]),
                   max_exponent=float(section.get("max_exponent", DEFAULT_MAX_EXPONENT)),
                   force_target=_tuple3(np.broadcast_to(force_target, 3)),
                   moment_target=_tuple3(np.broadcast_to(moment_target, 3)),
                   rotation_start=_tuple3(np.broadcast_to(rotation_start, 3)))

    def __call__(self, forces, moments, rotations) -> np.ndarray:
        return hole_search_reward(
            forces, moments, rotations, alpha=np.squeeze(self.alpha), beta=np.squeeze(self.beta),
            gamma=np.squeeze(self.gamma), force_target=self.force_target, moment_target=self.moment_target,
            rotation_start=self.rotation_start, rotation_floor=self.rotation_floor,
            max_exponent=self.max_exponent)


@dataclass(frozen=True)
class InsertionReward:
    """Eq. 9 with its weights (config/learning.yaml ``rewards.peg_insertion``) and references.

    Call it with ``forces (n, 3), moments (n, 3), z (n,)`` -> rewards (n,).
    """

    alpha: tuple = (0.05, 0.05, 0.0)
    beta: tuple = (0.5,)
    gamma: float = 20.0
    max_exponent: float = DEFAULT_MAX_EXPONENT
    force_target: tuple = (0.0, 0.0, 0.0)
    moment_target: tuple = (0.0, 0.0, 0.0)
    z_target: float = 0.0

    def __post_init__(self):
        for name in ("alpha", "beta"):
            _weights(np.asarray(getattr(self, name)).squeeze(), 3, name)
        _weights(self.gamma, 1, "gamma")
        for name in ("force_target", "moment_target"):
            _reference(np.asarray(getattr(self, name)).squeeze(), 3, name)
        _reference(self.z_target, 1, "z_target")
        _positive(self.max_exponent, "max_exponent")

    @classmethod
    def from_config(cls, section: Mapping, *, force_target=0.0, moment_target=0.0,
                    z_target=0.0) -> "InsertionReward":
        """From the ``rewards.peg_insertion`` mapping plus the references of this skill."""
        return cls(alpha=_tuple3(section["alpha"]), beta=_tuple3(section["beta"]),
                   gamma=float(section["gamma"]),
                   max_exponent=float(section.get("max_exponent", DEFAULT_MAX_EXPONENT)),
                   force_target=_tuple3(np.broadcast_to(force_target, 3)),
                   moment_target=_tuple3(np.broadcast_to(moment_target, 3)), z_target=float(z_target))

    def __call__(self, forces, moments, z) -> np.ndarray:
        return insertion_reward(
            forces, moments, z, alpha=np.squeeze(self.alpha), beta=np.squeeze(self.beta), gamma=self.gamma,
            force_target=self.force_target, moment_target=self.moment_target, z_target=self.z_target,
            max_exponent=self.max_exponent)
