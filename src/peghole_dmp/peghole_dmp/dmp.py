r"""Discrete dynamic movement primitives (DMPs) as in equations 1-5 of the paper.

Formulation (Ijspeert et al. 2013, the paper's eq. 1-4), per axis of X (n_dims axes)::

    tau dV/dt = K (Xg - X) - D V + A zeta(s)          (1)   A = Xg - X0, see below
    tau dX/dt = V                                      (2)
    zeta(s)   = sum_i w_i psi_i(s) s / sum_i psi_i(s)  (3)   psi_i = exp(-h_i (s - c_i)^2)
    tau ds/dt = -alpha s                               (4)

``tau`` is the duration of the motion in seconds: a rollout of T samples at the control
period dt (the paper's 50 Hz: dt = 0.02) has tau = (T - 1) dt by default, so changing T
replays the same path faster or slower (time scaling). ``s`` runs from 1 to
exp(-alpha) = ``phase_end`` at t = tau. The L basis centres c_i are spaced uniformly in
*time* (c_i = exp(-alpha i / (L - 1))); each width h_i follows from the spacing so that
psi_i has the value ``basis_overlap`` at the next centre (the last width repeats the
previous one). Defaults K = 156.25, D = 2 sqrt(K) = 25 (critically damped), alpha = ln 100.

Fitting (eq. 5): the time-aligned average of the demonstrations (see
:mod:`peghole_dmp.alignment`) gives X(t); with X0 = X(0), Xg = X(T) and derivatives by
second-order finite differences::

    zeta_target(t) = (tau^2 Xdd - K (Xg - X) + D tau Xd) / A

and the weights minimise J = sum_t (zeta_target - zeta)^2 + lambda |w|^2 (ridge, lambda =
``regularization``). The paper prints ``tau Xdd`` in eq. 5; with eq. 1-2 (V = tau Xd) the
consistent term is ``tau^2 Xdd``, which is what is used.

Degenerate goal: with A = Xg - X0 an axis whose motion returns to (near) its start (a tilt
that comes back) divides by ~0 when fitting and multiplies the shape by ~0 when rolling
out. Per axis, when |Xg - X0| <= ``goal_scaling_threshold`` * range(demo), that axis uses
the fixed amplitude A = range(demo) instead (or 1 for a constant axis): its forcing term is
then in absolute units, the shape is reproduced whatever the goal, and moving the goal on
that axis shifts the attractor without rescaling the shape. Axes above the threshold keep
the paper's spatial scaling A = Xg - X0 (the shape scales with a new goal, mirrors if the
sign of Xg - X0 flips, and vanishes if a rollout's goal equals its start on that axis). The
choice is made once, at fit time, and stored (``scale_with_goal_``), so a rollout never
switches mode because of a goal that crosses the threshold.

Integration: RK4 with sub-steps much shorter than the control period (at least
``n_substeps`` per period, more automatically when tau is short: every sub-step is at most
a tenth of the fastest time constant of the spring, the basis spacing and the phase). The
system is linear in (X - Xg, V) with a time-varying input, so the RK4 sub-steps of one
control period are precomposed into one linear map; the forcing term is evaluated at every
RK4 stage of every sub-step.

Exploration for PoWER: rollouts take ``exploration`` eps on the weights, either constant
for the rollout, shape (n_dims, n_weights), or per control step, shape
(T, n_dims, n_weights), where eps[k] acts during [t_k, t_{k+1}) (the action a_k that leads
from sample k to k + 1; eps[T - 1] acts only if the runner is stepped past the horizon).
The returned :class:`Rollout` holds the normalised basis activations
phi_t = psi(s_t) / sum psi(s_t), shape (T, n_weights), that PoWER's update needs, and the
regression features s_t phi_t that multiply the weights in eq. 3.

Early stop: :class:`DMPRunner` advances one control period per ``step()`` and returns the
next set-point, so an executor stops as soon as its stop signal arrives (``result()`` then
holds the T~ samples done so far); optionally the phase slows down with the tracking error
(Ijspeert et al. 2013, phase stopping): tau ds/dt = -alpha s / (1 + alpha_e |X~ - X|), with
X~ the measured position and the error measured per axis in units of the demonstration's
range so that rotations and forces mix sensibly.

Why hand-written rather than a library (checked against their sources):

- movement_primitives 0.9.1 (``movement_primitives/dmp/_dmp.py``, used in our tests as the
  independent reference) drops the (Xg - X0) factor altogether: its forcing term is in
  absolute units, so it never divides by ~0, but it also never scales the shape with a new
  goal as the paper's eq. 1 does. Its weights are one array per rollout (``set_weights``):
  no per-step exploration; ``open_loop`` returns only times and positions, so the phi_t of
  a rollout (stopped early or phase-coupled) are not available (``ForcingTerm.design_matrix``
  gives features on a nominal time grid only). Its default RK4 step also evaluates the
  forcing term one control period ahead (measured with identical weights: 1-4 % of the
  range at dt = 0.02, shrinking linearly with dt).
- pydmps (studywolf/pydmps ``dmp_discrete.py``, commit 020c74d) computes
  w = numer / ((g - y0) denom) followed by ``np.nan_to_num``: with g == y0 the weights become
  0 or +-1.8e308 and the rollout multiplies the forcing term by (g - y0) = 0, so the shape is
  erased.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from peghole_dmp.alignment import align_demonstrations

__all__ = ["DMP", "DMPRunner", "Rollout", "FORMAT_NAME", "FORMAT_VERSION"]

FORMAT_NAME = "peghole_dmp.DMP"
FORMAT_VERSION = 1

DEFAULT_STIFFNESS = 25.0**2 / 4.0  # K; with D = 2 sqrt(K) = 25 the classic alpha=25, beta=6.25
DEFAULT_ALPHA_PHASE = math.log(100.0)  # s(tau) = 0.01

# Sub-step limit as a fraction of the fastest time constant (spring, basis spacing, phase):
# RK4's local error at h * rate = 0.1 is ~1e-7 of the state, far below anything measurable.
_SUBSTEP_FRACTION = 0.1

_SCALING_MODES = ("auto", "goal", "range")


@dataclass(frozen=True)
class Rollout:
    """A DMP rollout sampled at the control period.

    Attributes
    ----------
    times : ndarray, shape (T,)
        t_k = k dt, seconds.
    positions : ndarray, shape (T, n_dims)
        X(t_k); row 0 is the start.
    velocities : ndarray, shape (T, n_dims)
        dX/dt (units per second, i.e. V / tau).
    accelerations : ndarray, shape (T, n_dims)
        d^2X/dt^2 from eq. 1 with the weights of step k.
    phase : ndarray, shape (T,)
        s(t_k).
    activations : ndarray, shape (T, n_weights)
        Normalised basis activations phi_k = psi(s_k) / sum psi(s_k) (rows sum to 1): the
        phi_t of PoWER's update.
    features : ndarray, shape (T, n_weights)
        s_k phi_k, the regressors the weights multiply in zeta (eq. 3).
    exploration : ndarray, shape (T, n_dims, n_weights)
        eps applied at each step (zeros if none; read-only broadcast view for constant eps).
    start, goal : ndarray, shape (n_dims,)
        X0 and Xg of this rollout.
    amplitude : ndarray, shape (n_dims,)
        Per-axis A used in eq. 1 (Xg - X0, or the demo range on degenerate axes).
    tau : float
        Duration parameter, seconds.
    stopped_early : bool
        True when a stop condition ended the rollout before its T samples.
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    phase: np.ndarray
    activations: np.ndarray
    features: np.ndarray
    exploration: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    amplitude: np.ndarray
    tau: float
    stopped_early: bool = False

    @property
    def n_steps(self) -> int:
        """Number of samples T~ actually produced."""
        return int(self.positions.shape[0])


def _vector(value, n_dims: int, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        array = np.full(n_dims, float(array))
    if array.shape != (n_dims,):
        raise ValueError(f"{name} must have shape (n_dims,) = ({n_dims},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf): {array}")
    return array


def _positive_float(value, name: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not math.isfinite(number) or number <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return number


def _positive_int(value, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


class DMP:
    """Multi-dimensional discrete DMP (paper eq. 1-5), fitted to averaged demonstrations.

    Parameters
    ----------
    n_dims : int
        Number of axes of X (e.g. 3 for the hole-search rotation {rx, ry, rz}).
    n_weights : int, default 30
        Number of Gaussian basis functions L per axis (>= 2).
    stiffness : float, default 156.25
        K of eq. 1.
    damping : float, optional
        D of eq. 1; default 2 sqrt(K) (critically damped).
    alpha_phase : float, default ln(100)
        alpha of eq. 4; the phase ends at exp(-alpha) = 0.01 at t = tau.
    basis_overlap : float, default 0.5
        Value in (0, 1) of each basis function at the next centre; sets the widths h_i.
    dt : float, default 0.02
        Control period in seconds (the paper's 50 Hz).
    n_substeps : int, default 10
        Minimum number of RK4 sub-steps per control period.
    regularization : float, default 1e-6
        Ridge coefficient lambda of the weight regression (absolute, on the normal
        equations of the features s phi, whose entries are <= 1).
    goal_scaling_threshold : float, default 0.1
        An axis with |Xg - X0| <= threshold * range(demo) is degenerate and uses the fixed
        amplitude A = range(demo) (see the module docstring).
    scaling : {"auto", "goal", "range"} or sequence of them, default "auto"
        Per-axis choice of A: "auto" applies the threshold; "goal" forces A = Xg - X0;
        "range" forces A = range(demo).

    Attributes
    ----------
    centres : ndarray, shape (n_weights,)
        Basis centres c_i in phase.
    widths : ndarray, shape (n_weights,)
        Basis widths h_i.
    weights_ : ndarray, shape (n_dims, n_weights)
        Fitted weights w (Omega of the paper).
    start_ : ndarray, shape (n_dims,)
        X0 of the fitted demonstration.
    goal_ : ndarray, shape (n_dims,)
        Xg of the fitted demonstration.
    n_steps_ : int
        Length T (samples) of the fitted demonstration.
    range_ : ndarray, shape (n_dims,)
        Peak-to-peak range of the fitted demonstration per axis.
    scale_with_goal_ : ndarray of bool, shape (n_dims,)
        True where A = Xg - X0, False where the fixed amplitude is used.
    amplitude_ : ndarray, shape (n_dims,)
        A at fit time (Xg - X0, or range, or 1 for a constant axis).
    """

    def __init__(
        self,
        n_dims: int,
        n_weights: int = 30,
        *,
        stiffness: float = DEFAULT_STIFFNESS,
        damping: float | None = None,
        alpha_phase: float = DEFAULT_ALPHA_PHASE,
        basis_overlap: float = 0.5,
        dt: float = 0.02,
        n_substeps: int = 10,
        regularization: float = 1e-6,
        goal_scaling_threshold: float = 0.1,
        scaling: str | Sequence[str] = "auto",
    ):
        self.n_dims = _positive_int(n_dims, "n_dims")
        self.n_weights = _positive_int(n_weights, "n_weights", minimum=2)
        self.stiffness = _positive_float(stiffness, "stiffness")
        self.damping = (
            2.0 * math.sqrt(self.stiffness) if damping is None else _positive_float(damping, "damping")
        )
        self.alpha_phase = _positive_float(alpha_phase, "alpha_phase")
        overlap = float(basis_overlap)
        if not 0.0 < overlap < 1.0:
            raise ValueError(f"basis_overlap must be in (0, 1), got {basis_overlap!r}")
        self.basis_overlap = overlap
        self.dt = _positive_float(dt, "dt")
        self.n_substeps = _positive_int(n_substeps, "n_substeps")
        regularization = float(regularization)
        if not math.isfinite(regularization) or regularization < 0.0:
            raise ValueError(f"regularization must be a finite number >= 0, got {regularization!r}")
        self.regularization = regularization
        threshold = float(goal_scaling_threshold)
        if not math.isfinite(threshold) or threshold < 0.0:
            raise ValueError(f"goal_scaling_threshold must be a finite number >= 0, got {threshold!r}")
        self.goal_scaling_threshold = threshold
        self.scaling = self._check_scaling(scaling)

        # Centres uniformly spaced in time on [0, tau]; widths from the spacing.
        self.centres = np.exp(-self.alpha_phase * np.linspace(0.0, 1.0, self.n_weights))
        spacing = np.abs(np.diff(self.centres))
        widths = -math.log(self.basis_overlap) / spacing**2
        self.widths = np.append(widths, widths[-1])

        self.weights_: np.ndarray | None = None
        self.start_: np.ndarray | None = None
        self.goal_: np.ndarray | None = None
        self.n_steps_: int | None = None
        self.range_: np.ndarray | None = None
        self.scale_with_goal_: np.ndarray | None = None
        self.amplitude_: np.ndarray | None = None

    # ------------------------------------------------------------------ helpers
    def _check_scaling(self, scaling) -> str | tuple[str, ...]:
        if isinstance(scaling, str):
            if scaling not in _SCALING_MODES:
                raise ValueError(f"scaling must be one of {_SCALING_MODES}, got {scaling!r}")
            return scaling
        modes = tuple(scaling)
        if len(modes) != self.n_dims or any(m not in _SCALING_MODES for m in modes):
            raise ValueError(
                f"scaling must be one of {_SCALING_MODES} or a sequence of n_dims={self.n_dims} "
                f"of them, got {scaling!r}"
            )
        return modes

    @property
    def is_fitted(self) -> bool:
        """True once weights, start, goal and length are set (by fit or from_dict)."""
        return self.weights_ is not None

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise RuntimeError("this DMP is not fitted: call fit() or load one with from_dict()")

    def basis_activations(self, phase) -> np.ndarray:
        """Normalised basis activations phi(s) = psi(s) / sum_i psi_i(s).

        Parameters
        ----------
        phase : array-like, shape (n,) or scalar
            Phase values s.

        Returns
        -------
        activations : ndarray, shape (n, n_weights)
            Rows sum to 1.
        """
        s = np.atleast_1d(np.asarray(phase, dtype=float))
        log_psi = -self.widths * (s[:, np.newaxis] - self.centres) ** 2
        # Normalising in log space: psi itself underflows far from every centre when the
        # phase is slowed beyond tau, but the ratio is still well defined.
        log_psi -= log_psi.max(axis=1, keepdims=True)
        psi = np.exp(log_psi)
        return psi / psi.sum(axis=1, keepdims=True)

    def phase(self, times, tau: float) -> np.ndarray:
        """Canonical system without coupling: s(t) = exp(-alpha t / tau).

        Parameters
        ----------
        times : array-like, shape (n,)
            Seconds since the start.
        tau : float
            Duration parameter, seconds.

        Returns
        -------
        phase : ndarray, shape (n,)
        """
        return np.exp(-self.alpha_phase * np.asarray(times, dtype=float) / tau)

    def amplitude(self, start, goal) -> np.ndarray:
        """Per-axis A of eq. 1 for a rollout from ``start`` to ``goal``.

        Parameters
        ----------
        start, goal : array-like, shape (n_dims,)

        Returns
        -------
        amplitude : ndarray, shape (n_dims,)
            Xg - X0 on goal-scaled axes, the fitted fixed amplitude elsewhere.
        """
        self._require_fitted()
        start = _vector(start, self.n_dims, "start")
        goal = _vector(goal, self.n_dims, "goal")
        return np.where(self.scale_with_goal_, goal - start, self.amplitude_)

    def default_tau(self, n_steps: int) -> float:
        """tau = (n_steps - 1) dt: the motion spans exactly the n_steps samples."""
        return (n_steps - 1) * self.dt

    def substeps_per_period(self, tau: float) -> int:
        """Number of RK4 sub-steps per control period for duration ``tau``.

        At least ``n_substeps``; more when tau is short, so that a sub-step stays below a
        tenth of the fastest of: the spring's time constant tau / |eig|, the basis spacing
        tau / (L - 1) and the phase time constant tau / alpha.
        """
        spring = np.array([[0.0, 1.0], [-self.stiffness, -self.damping]])
        fastest = max(np.abs(np.linalg.eigvals(spring)).max(), self.n_weights - 1.0, self.alpha_phase)
        max_substep = _SUBSTEP_FRACTION * tau / fastest
        return max(self.n_substeps, int(math.ceil(self.dt / max_substep - 1e-9)))

    # ---------------------------------------------------------------------- fit
    def fit(self, demonstrations, n_samples: int | None = None, method: str = "trajectory") -> "DMP":
        """Fit the weights to the time-aligned average of demonstrations (eq. 5).

        ``method="forcing"`` is the textbook fit: least squares of the forcing term to the
        target computed from the demonstration's velocity and acceleration. The rollout,
        however, starts at rest, and a demonstration that does not (a force that is already
        changing when the skill starts) then leaves a transient the forcing fit never sees:
        measured on a peg-insertion force trace, 8-30 % relative RMSE in the first third of the
        motion, whatever the number of weights. ``method="trajectory"`` (default) starts from
        that fit and then solves the least squares the reproduction is judged by: the rollout
        from rest is affine in the weights (the transformation system is linear and each axis
        independent), so its L + 1 basis rollouts give the exact linear map, and a ridge
        regression of the rollout on the demonstration gives the weights with the smallest
        reproduction error. Same DMP, same equations 1-5; only the fitting criterion differs.

        Parameters
        ----------
        demonstrations : array-like, shape (T, n_dims) or (M, T, n_dims), or sequence of
            arrays of shape (T_m, n_dims)
            One demonstration or several (any lengths), sampled at ``dt``. Several are
            aligned by linear time normalisation and averaged
            (:func:`peghole_dmp.alignment.align_demonstrations`).
        n_samples : int, optional
            Common length of the aligned demonstrations; default their rounded mean length.
        method : {"trajectory", "forcing"}, default "trajectory"

        Returns
        -------
        self : DMP
        """
        if method not in ("trajectory", "forcing"):
            raise ValueError(f"method must be 'trajectory' or 'forcing', got {method!r}")
        if isinstance(demonstrations, np.ndarray) and demonstrations.ndim == 2:
            demos = [demonstrations]
        else:
            demos = list(demonstrations)
        aligned = align_demonstrations(demos, n_samples)
        trajectory = aligned.mean(axis=0)
        n_steps, n_dims = trajectory.shape
        if n_dims != self.n_dims:
            raise ValueError(
                f"demonstrations have n_dims={n_dims} (shape {trajectory.shape}), this DMP has "
                f"n_dims={self.n_dims}"
            )
        if n_steps < 3:
            raise ValueError(f"need at least 3 samples to estimate accelerations, got {n_steps}")

        tau = self.default_tau(n_steps)
        velocity = np.gradient(trajectory, self.dt, axis=0, edge_order=2)
        acceleration = np.gradient(velocity, self.dt, axis=0, edge_order=2)
        start, goal = trajectory[0].copy(), trajectory[-1].copy()
        demo_range = np.ptp(trajectory, axis=0)

        scale_with_goal = self._scaling_decision(start, goal, demo_range)
        fixed_amplitude = np.where(demo_range > 0.0, demo_range, 1.0)
        amplitude = np.where(scale_with_goal, goal - start, fixed_amplitude)

        # eq. 5 with the consistent tau^2 (see module docstring).
        zeta_target = (
            tau**2 * acceleration
            - self.stiffness * (goal - trajectory)
            + self.damping * tau * velocity
        ) / amplitude
        phase = self.phase(np.arange(n_steps) * self.dt, tau)
        features = phase[:, np.newaxis] * self.basis_activations(phase)  # (T, L)
        # Ridge regression via the augmented least-squares system (better conditioned than
        # forming the normal equations).
        augmented_features = np.vstack([features, math.sqrt(self.regularization) * np.eye(self.n_weights)])
        augmented_targets = np.vstack([zeta_target, np.zeros((self.n_weights, n_dims))])
        weights, *_ = np.linalg.lstsq(augmented_features, augmented_targets, rcond=None)

        self.weights_ = weights.T.copy()
        self.start_ = start
        self.goal_ = goal
        self.n_steps_ = int(n_steps)
        self.range_ = demo_range
        self.scale_with_goal_ = scale_with_goal
        self.amplitude_ = amplitude
        if method == "trajectory":
            self.weights_ = self._trajectory_weights(trajectory)
        return self

    def _trajectory_weights(self, trajectory: np.ndarray) -> np.ndarray:
        """Ridge regression of the rollout from rest on ``trajectory`` (T, n_dims); (n_dims, L)."""
        n_steps = trajectory.shape[0]
        L = self.n_weights
        base = self.with_weights(np.zeros_like(self.weights_)).rollout(n_steps).positions
        # Basis j on every axis at once: the axes do not interact.
        columns = np.empty((n_steps, self.n_dims, L))
        for j in range(L):
            unit = np.zeros_like(self.weights_)
            unit[:, j] = 1.0
            columns[:, :, j] = self.with_weights(unit).rollout(n_steps).positions - base
        weights = np.empty_like(self.weights_)
        for d in range(self.n_dims):
            A = columns[:, d, :]
            # Scale the ridge to the problem so it regularises as lightly as the forcing fit.
            lam = self.regularization * max(float(np.mean(A * A)), 1e-300) * n_steps
            system = np.vstack([A, math.sqrt(lam) * np.eye(L)])
            target = np.concatenate([trajectory[:, d] - base[:, d], np.zeros(L)])
            weights[d], *_ = np.linalg.lstsq(system, target, rcond=None)
        return weights

    def _scaling_decision(self, start, goal, demo_range) -> np.ndarray:
        modes = (self.scaling,) * self.n_dims if isinstance(self.scaling, str) else self.scaling
        decision = np.empty(self.n_dims, dtype=bool)
        for axis, mode in enumerate(modes):
            displacement = abs(goal[axis] - start[axis])
            if mode == "auto":
                decision[axis] = displacement > self.goal_scaling_threshold * demo_range[axis]
            elif mode == "goal":
                if displacement <= 1e-12 * max(1.0, demo_range[axis]):
                    raise ValueError(
                        f"scaling='goal' on axis {axis}, but its goal equals its start "
                        f"(|Xg - X0| = {displacement:.3g}): use 'auto' or 'range' for this axis"
                    )
                decision[axis] = True
            else:
                decision[axis] = False
        return decision

    # ------------------------------------------------------------------ rollouts
    def runner(
        self,
        n_steps: int | None = None,
        *,
        start=None,
        goal=None,
        tau: float | None = None,
        exploration=None,
        start_velocity=None,
        phase_coupling: float = 0.0,
        error_scale=None,
    ) -> "DMPRunner":
        """A step-wise executor of this DMP (see :class:`DMPRunner` for the parameters)."""
        return DMPRunner(
            self,
            n_steps,
            start=start,
            goal=goal,
            tau=tau,
            exploration=exploration,
            start_velocity=start_velocity,
            phase_coupling=phase_coupling,
            error_scale=error_scale,
        )

    def rollout(
        self,
        n_steps: int | None = None,
        *,
        start=None,
        goal=None,
        tau: float | None = None,
        exploration=None,
        start_velocity=None,
        stop_when: Callable[[int, np.ndarray], bool] | None = None,
    ) -> Rollout:
        """Open-loop rollout of T samples at the control period.

        Parameters
        ----------
        n_steps : int, optional
            T, number of samples (>= 2); default the fitted length ``n_steps_``.
        start : array-like, shape (n_dims,), optional
            X0; default ``start_``.
        goal : array-like, shape (n_dims,), optional
            Xg; default ``goal_``.
        tau : float, optional
            Duration parameter; default (T - 1) dt. A larger T with the default tau is a
            slower replay of the same path; a T beyond tau * / dt + 1 with an explicit tau
            runs past the end of the motion (the spring settles on the goal).
        exploration : array-like, shape (n_dims, n_weights) or (T, n_dims, n_weights), optional
            eps added to the weights, constant or per step (eps[k] drives sample k -> k + 1).
        start_velocity : array-like, shape (n_dims,), optional
            dX/dt at t = 0; default zero.
        stop_when : callable(k, position) -> bool, optional
            Checked after each new sample k >= 1; True ends the rollout with that sample
            (iPoWER's "target reached before T").

        Returns
        -------
        rollout : Rollout
        """
        run = self.runner(
            n_steps, start=start, goal=goal, tau=tau, exploration=exploration,
            start_velocity=start_velocity,
        )
        stopped_early = False
        while not run.done:
            position = run.step()
            if stop_when is not None and not run.done and stop_when(run.step_index, position):
                stopped_early = True
                break
        return run.result(stopped_early=stopped_early)

    def reproduction_error(self, trajectory) -> dict:
        """How well the DMP reproduces a trajectory with the same start, goal and length.

        Parameters
        ----------
        trajectory : array-like, shape (T, n_dims)
            Typically the averaged demonstration the DMP was fitted to.

        Returns
        -------
        report : dict
            ``rmse`` (n_dims,), ``range`` (n_dims,), ``relative_rmse`` (n_dims,) = rmse /
            range (0 for a constant axis reproduced exactly), ``max_relative_rmse`` float;
            lists of floats, JSON-ready.
        """
        self._require_fitted()
        target = np.asarray(trajectory, dtype=float)
        if target.ndim != 2 or target.shape[1] != self.n_dims or target.shape[0] < 2:
            raise ValueError(
                f"trajectory must have shape (T >= 2, n_dims={self.n_dims}), got {target.shape}"
            )
        rollout = self.rollout(target.shape[0], start=target[0], goal=target[-1])
        rmse = np.sqrt(np.mean((rollout.positions - target) ** 2, axis=0))
        span = np.ptp(target, axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            relative = np.where(span > 0.0, rmse / np.where(span > 0.0, span, 1.0),
                                np.where(rmse > 0.0, np.inf, 0.0))
        return {
            "rmse": rmse.tolist(),
            "range": span.tolist(),
            "relative_rmse": relative.tolist(),
            "max_relative_rmse": float(relative.max()),
        }

    # --------------------------------------------------------------- parameters
    def copy(self) -> "DMP":
        """Deep copy (hyperparameters and fitted parameters)."""
        return DMP.from_dict(self.to_dict())

    def with_weights(self, weights) -> "DMP":
        """Copy of this DMP with other weights (e.g. after a PoWER update).

        Parameters
        ----------
        weights : array-like, shape (n_dims, n_weights)
        """
        self._require_fitted()
        weights = np.asarray(weights, dtype=float)
        if weights.shape != (self.n_dims, self.n_weights):
            raise ValueError(
                f"weights must have shape (n_dims, n_weights) = ({self.n_dims}, {self.n_weights}), "
                f"got {weights.shape}"
            )
        if not np.all(np.isfinite(weights)):
            raise ValueError("weights contain non-finite values (NaN or inf)")
        new = self.copy()
        new.weights_ = weights.copy()
        return new

    def hyperparameters(self) -> dict:
        """Constructor arguments, JSON-ready."""
        return {
            "n_dims": self.n_dims,
            "n_weights": self.n_weights,
            "stiffness": self.stiffness,
            "damping": self.damping,
            "alpha_phase": self.alpha_phase,
            "basis_overlap": self.basis_overlap,
            "dt": self.dt,
            "n_substeps": self.n_substeps,
            "regularization": self.regularization,
            "goal_scaling_threshold": self.goal_scaling_threshold,
            "scaling": self.scaling if isinstance(self.scaling, str) else list(self.scaling),
        }

    def to_dict(self) -> dict:
        """JSON-ready description: format, version, hyperparameters, fitted parameters.

        Floats are kept as Python floats, which ``json`` writes with round-trip precision,
        so ``from_dict(json.loads(json.dumps(d)))`` reproduces rollouts bit for bit.
        """
        fitted = None
        if self.is_fitted:
            fitted = {
                "weights_": self.weights_.tolist(),
                "start_": self.start_.tolist(),
                "goal_": self.goal_.tolist(),
                "n_steps_": self.n_steps_,
                "range_": self.range_.tolist(),
                "scale_with_goal_": [bool(b) for b in self.scale_with_goal_],
                "amplitude_": self.amplitude_.tolist(),
            }
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "hyperparameters": self.hyperparameters(),
            "fitted": fitted,
        }

    @classmethod
    def from_dict(cls, data: dict) -> "DMP":
        """Rebuild a DMP from :meth:`to_dict` output, validating everything.

        Raises
        ------
        ValueError
            Naming the bad field: wrong format or version, missing or unknown keys, wrong
            shapes, non-finite values, invalid hyperparameters.
        """
        if not isinstance(data, dict):
            raise ValueError(f"DMP description must be a dict, got {type(data).__name__}")
        if data.get("format") != FORMAT_NAME:
            raise ValueError(f"format must be {FORMAT_NAME!r}, got {data.get('format')!r}")
        if data.get("version") != FORMAT_VERSION:
            raise ValueError(f"unsupported version {data.get('version')!r}, expected {FORMAT_VERSION}")
        for key in ("hyperparameters", "fitted"):
            if key not in data:
                raise ValueError(f"DMP description lacks the key {key!r}")
        hyper = data["hyperparameters"]
        if not isinstance(hyper, dict):
            raise ValueError(f"hyperparameters must be a dict, got {type(hyper).__name__}")
        expected = {
            "n_dims", "n_weights", "stiffness", "damping", "alpha_phase", "basis_overlap", "dt",
            "n_substeps", "regularization", "goal_scaling_threshold", "scaling",
        }
        missing, unknown = expected - hyper.keys(), hyper.keys() - expected
        if missing or unknown:
            raise ValueError(
                f"hyperparameters: missing {sorted(missing)}, unknown {sorted(unknown)}"
            )
        hyper = dict(hyper)
        dmp = cls(hyper.pop("n_dims"), hyper.pop("n_weights"), **hyper)

        fitted = data["fitted"]
        if fitted is None:
            return dmp
        if not isinstance(fitted, dict):
            raise ValueError(f"fitted must be a dict or null, got {type(fitted).__name__}")
        expected_fitted = {
            "weights_", "start_", "goal_", "n_steps_", "range_", "scale_with_goal_", "amplitude_",
        }
        missing, unknown = expected_fitted - fitted.keys(), fitted.keys() - expected_fitted
        if missing or unknown:
            raise ValueError(f"fitted: missing {sorted(missing)}, unknown {sorted(unknown)}")

        def array(name: str, shape: tuple[int, ...], shape_text: str) -> np.ndarray:
            try:
                value = np.asarray(fitted[name], dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"fitted.{name} is not a numeric array") from None
            if value.shape != shape:
                raise ValueError(f"fitted.{name} has shape {value.shape}, expected {shape_text} = {shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"fitted.{name} contains non-finite values (NaN or inf)")
            return value

        n, L = dmp.n_dims, dmp.n_weights
        weights = array("weights_", (n, L), "(n_dims, n_weights)")
        start = array("start_", (n,), "(n_dims,)")
        goal = array("goal_", (n,), "(n_dims,)")
        demo_range = array("range_", (n,), "(n_dims,)")
        amplitude = array("amplitude_", (n,), "(n_dims,)")
        flags = fitted["scale_with_goal_"]
        if not isinstance(flags, list) or len(flags) != n or not all(isinstance(f, bool) for f in flags):
            raise ValueError(f"fitted.scale_with_goal_ must be a list of {n} booleans, got {flags!r}")
        n_steps = fitted["n_steps_"]
        if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 2:
            raise ValueError(f"fitted.n_steps_ must be an integer >= 2, got {n_steps!r}")
        if np.any(demo_range < 0.0):
            raise ValueError(f"fitted.range_ must be >= 0, got {demo_range}")
        if np.any(amplitude == 0.0):
            raise ValueError(f"fitted.amplitude_ must be non-zero on every axis, got {amplitude}")

        dmp.weights_ = weights
        dmp.start_ = start
        dmp.goal_ = goal
        dmp.n_steps_ = n_steps
        dmp.range_ = demo_range
        dmp.scale_with_goal_ = np.array(flags, dtype=bool)
        dmp.amplitude_ = amplitude
        return dmp

    def to_json(self) -> str:
        """:meth:`to_dict` as a JSON string (NaN/inf are refused)."""
        return json.dumps(self.to_dict(), allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> "DMP":
        """Inverse of :meth:`to_json`; malformed JSON raises ValueError."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"DMP JSON is malformed: {error}") from None
        return cls.from_dict(data)

    def save(self, path) -> None:
        """Write :meth:`to_json` to ``path`` atomically (temporary file + rename)."""
        path = Path(path)
        text = self.to_json()
        handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(handle, "w") as stream:
                stream.write(text)
                stream.flush()
                os.fsync(stream.fileno())
            os.replace(temporary, path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path) -> "DMP":
        """Read a DMP written by :meth:`save`."""
        return cls.from_json(Path(path).read_text())

    def __repr__(self) -> str:
        state = f"fitted, T={self.n_steps_}" if self.is_fitted else "not fitted"
        return f"DMP(n_dims={self.n_dims}, n_weights={self.n_weights}, {state})"


def _rk4_period_maps(stiffness: float, damping: float, tau: float, dt: float, n_substeps: int):
    """Precompose ``n_substeps`` RK4 sub-steps of one control period into linear maps.

    The transformation system in z = (X - Xg, V) per axis is z' = A z + b(t) with
    A = [[0, 1/tau], [-K/tau, -D/tau]] and b = [0, f(t)/tau], f = amplitude * zeta. One RK4
    sub-step of length h is linear in (z, b at its start, middle and end); composing them
    gives z(t + dt) = M z(t) + G f_grid, where f_grid holds f at the 2 n + 1 stage times
    t + j h / 2.

    Returns
    -------
    state_map : ndarray, shape (2, 2)
        M.
    forcing_map : ndarray, shape (2, 2 n_substeps + 1)
        G.
    """
    h = dt / n_substeps
    system = np.array([[0.0, 1.0 / tau], [-stiffness / tau, -damping / tau]])

    def rk4(z, b_start, b_middle, b_end):
        k1 = system @ z + b_start
        k2 = system @ (z + 0.5 * h * k1) + b_middle
        k3 = system @ (z + 0.5 * h * k2) + b_middle
        k4 = system @ (z + h * k3) + b_end
        return z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    zero = np.zeros(2)
    unit_input = np.array([0.0, 1.0 / tau])
    substep_map = np.column_stack([rk4(np.eye(2)[:, i], zero, zero, zero) for i in range(2)])
    from_start = rk4(zero, unit_input, zero, zero)
    from_middle = rk4(zero, zero, unit_input, zero)
    from_end = rk4(zero, zero, zero, unit_input)

    forcing_map = np.zeros((2, 2 * n_substeps + 1))
    propagate = np.eye(2)  # substep_map ** (n - 1 - j), built from the last sub-step back
    for j in reversed(range(n_substeps)):
        forcing_map[:, 2 * j] += propagate @ from_start
        forcing_map[:, 2 * j + 1] += propagate @ from_middle
        forcing_map[:, 2 * j + 2] += propagate @ from_end
        propagate = propagate @ substep_map
    return propagate, forcing_map


class DMPRunner:
    """Step-wise execution of a fitted DMP: one control period per :meth:`step`.

    The executor calls ``step()`` at the control rate and sends the returned set-point; it
    stops calling as soon as its stop signal arrives, and :meth:`result` returns the
    samples done so far (T~ of iPoWER). ``step()`` may continue past the horizon T (the
    spring settles on the goal, exploration keeps its last row).

    Parameters
    ----------
    dmp : DMP
        A fitted DMP (not modified).
    n_steps : int, optional
        Horizon T in samples (>= 2); default ``dmp.n_steps_``.
    start, goal : array-like, shape (n_dims,), optional
        X0 and Xg; default the fitted ones.
    tau : float, optional
        Duration parameter, default (T - 1) dt.
    exploration : array-like, shape (n_dims, n_weights) or (T, n_dims, n_weights), optional
        eps on the weights, constant or per step.
    start_velocity : array-like, shape (n_dims,), optional
        dX/dt at t = 0, default zero.
    phase_coupling : float, default 0
        alpha_e >= 0 of the phase stopping tau ds/dt = -alpha s / (1 + alpha_e e), with e the
        norm of (measured - X) / error_scale; 0 disables it.
    error_scale : array-like, shape (n_dims,), optional
        Per-axis unit of the tracking error; default the demonstration's range (1 on a
        constant axis).

    Attributes
    ----------
    position : ndarray, shape (n_dims,)
        Current set-point X.
    velocity : ndarray, shape (n_dims,)
        Current dX/dt.
    phase_value : float
        Current s.
    step_index : int
        Index k of the current sample (0 before the first step).
    time : float
        k dt.
    """

    def __init__(
        self,
        dmp: DMP,
        n_steps: int | None = None,
        *,
        start=None,
        goal=None,
        tau: float | None = None,
        exploration=None,
        start_velocity=None,
        phase_coupling: float = 0.0,
        error_scale=None,
    ):
        dmp._require_fitted()
        self._dmp = dmp
        n = dmp.n_dims
        self.n_steps = dmp.n_steps_ if n_steps is None else _positive_int(n_steps, "n_steps", minimum=2)
        self.tau = dmp.default_tau(self.n_steps) if tau is None else _positive_float(tau, "tau")
        self.start = dmp.start_.copy() if start is None else _vector(start, n, "start")
        self.goal = dmp.goal_.copy() if goal is None else _vector(goal, n, "goal")
        self.amplitude = dmp.amplitude(self.start, self.goal)
        self.exploration = self._check_exploration(exploration)
        coupling = float(phase_coupling)
        if not math.isfinite(coupling) or coupling < 0.0:
            raise ValueError(f"phase_coupling must be a finite number >= 0, got {phase_coupling!r}")
        self.phase_coupling = coupling
        if error_scale is None:
            self.error_scale = np.where(dmp.range_ > 0.0, dmp.range_, 1.0)
        else:
            self.error_scale = _vector(error_scale, n, "error_scale")
            if np.any(self.error_scale <= 0.0):
                raise ValueError(f"error_scale must be > 0 on every axis, got {self.error_scale}")

        self._substeps = dmp.substeps_per_period(self.tau)
        self._state_map, self._forcing_map = _rk4_period_maps(
            dmp.stiffness, dmp.damping, self.tau, dmp.dt, self._substeps
        )
        # Stage offsets within a period, in units of dt, for the phase at each RK4 stage.
        self._stage_fractions = np.arange(2 * self._substeps + 1) / (2 * self._substeps)

        self.position = self.start.copy()
        initial_velocity = (
            np.zeros(n) if start_velocity is None else _vector(start_velocity, n, "start_velocity")
        )
        self._scaled_velocity = self.tau * initial_velocity  # V = tau dX/dt
        self.phase_value = 1.0
        self.step_index = 0
        self._positions = [self.position.copy()]
        self._scaled_velocities = [self._scaled_velocity.copy()]
        self._phases = [1.0]

    def _check_exploration(self, exploration):
        n, L, T = self._dmp.n_dims, self._dmp.n_weights, self.n_steps
        if exploration is None:
            return None
        eps = np.asarray(exploration, dtype=float)
        if eps.shape == (n, L):
            eps = np.broadcast_to(eps, (T, n, L))
        elif eps.shape != (T, n, L):
            raise ValueError(
                f"exploration must have shape (n_dims, n_weights) = ({n}, {L}) or "
                f"(T, n_dims, n_weights) = ({T}, {n}, {L}), got {eps.shape}"
            )
        if not np.all(np.isfinite(eps)):
            raise ValueError("exploration contains non-finite values (NaN or inf)")
        return eps

    @property
    def velocity(self) -> np.ndarray:
        """dX/dt at the current sample, shape (n_dims,)."""
        return self._scaled_velocity / self.tau

    @property
    def time(self) -> float:
        """Seconds since the start (k dt)."""
        return self.step_index * self._dmp.dt

    @property
    def done(self) -> bool:
        """True once the horizon's last sample (k = T - 1) is reached."""
        return self.step_index >= self.n_steps - 1

    def _weights_at(self, k: int) -> np.ndarray:
        if self.exploration is None:
            return self._dmp.weights_
        return self._dmp.weights_ + self.exploration[min(k, self.n_steps - 1)]

    def step(self, measured_position=None) -> np.ndarray:
        """Advance one control period and return the next set-point.

        Parameters
        ----------
        measured_position : array-like, shape (n_dims,), optional
            X~, the measured state at the current sample; used only by the phase coupling.

        Returns
        -------
        setpoint : ndarray, shape (n_dims,)
            X(t_{k+1}).
        """
        dmp = self._dmp
        rate = dmp.alpha_phase / self.tau  # ds/dt = -rate s
        if self.phase_coupling > 0.0 and measured_position is not None:
            measured = _vector(measured_position, dmp.n_dims, "measured_position")
            error = float(np.linalg.norm((measured - self.position) / self.error_scale))
            rate /= 1.0 + self.phase_coupling * error
        # The error is held over the period, so the phase is exactly exponential within it.
        stage_phase = self.phase_value * np.exp(-rate * dmp.dt * self._stage_fractions)
        features = stage_phase[:, np.newaxis] * dmp.basis_activations(stage_phase)
        forcing = (features @ self._weights_at(self.step_index).T) * self.amplitude  # (2n+1, D)

        state = np.stack([self.position - self.goal, self._scaled_velocity])  # (2, D)
        state = self._state_map @ state + self._forcing_map @ forcing
        self.position = state[0] + self.goal
        self._scaled_velocity = state[1]
        self.phase_value = float(stage_phase[-1])
        self.step_index += 1

        self._positions.append(self.position.copy())
        self._scaled_velocities.append(self._scaled_velocity.copy())
        self._phases.append(self.phase_value)
        return self.position.copy()

    def result(self, stopped_early: bool = False) -> Rollout:
        """The samples produced so far as a :class:`Rollout` (k = 0 .. step_index).

        Parameters
        ----------
        stopped_early : bool
            Recorded in the result (set it when a stop signal ended the run).
        """
        dmp = self._dmp
        count = len(self._positions)
        positions = np.array(self._positions)
        scaled_velocities = np.array(self._scaled_velocities)
        phase = np.array(self._phases)
        activations = dmp.basis_activations(phase)
        features = phase[:, np.newaxis] * activations
        step_rows = np.minimum(np.arange(count), self.n_steps - 1)
        if self.exploration is None:
            exploration = np.broadcast_to(
                np.zeros((dmp.n_dims, dmp.n_weights)), (count, dmp.n_dims, dmp.n_weights)
            )
            forcing = features @ dmp.weights_.T
        else:
            exploration = self.exploration[step_rows]
            forcing = np.einsum("kl,kdl->kd", features, dmp.weights_ + exploration)
        forcing = forcing * self.amplitude
        accelerations = (
            dmp.stiffness * (self.goal - positions) - dmp.damping * scaled_velocities + forcing
        ) / self.tau**2
        return Rollout(
            times=np.arange(count) * dmp.dt,
            positions=positions,
            velocities=scaled_velocities / self.tau,
            accelerations=accelerations,
            phase=phase,
            activations=activations,
            features=features,
            exploration=exploration,
            start=self.start.copy(),
            goal=self.goal.copy(),
            amplitude=self.amplitude.copy(),
            tau=self.tau,
            stopped_early=stopped_early,
        )
