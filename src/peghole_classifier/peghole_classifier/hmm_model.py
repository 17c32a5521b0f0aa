"""Per-skill HMMs over the 6-D reaction wrench, with the number of states chosen by BIC.

A :class:`SkillHMM` is the ``lambda`` of the paper's motor skill (eq. 6): an HMM whose states
emit Gaussian mixtures over ``{fx, fy, fz, mx, my, mz}``, trained by Baum-Welch (hmmlearn
``GMMHMM``) on standardised data. Everything that decides the model is recorded with it: the
scaler, the BIC curve over the candidate numbers of states, the training settings and seeds.

Why not hmmlearn's defaults:

- ``GMMHMM.bic()`` undercounts (mixture weights counted once instead of per state, no notion
  of a left-to-right topology), so :func:`count_free_parameters` counts them here.
- ``GMMHMM._init`` runs k-means with ``n_init=10`` for every fit and may draw from the global
  numpy RNG; we initialise all parameters ourselves from a seeded ``numpy.random.Generator``
  and guard the global RNG, so the same data and seed give the same model, bit for bit.
- ``min_covar`` only acts at initialisation; the M-step has no floor. :class:`_FlooredGMMHMM`
  clips covariance eigenvalues after every M-step (and once more at the end).
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import warnings
from typing import Iterator, Sequence

import numpy as np
from hmmlearn import _hmmc
from threadpoolctl import threadpool_limits
from hmmlearn import hmm as _hmm

COVARIANCE_TYPES = ("full", "diag")
TOPOLOGIES = ("left-right", "ergodic")
WRENCH_CHANNELS = ("fx", "fy", "fz", "mx", "my", "mz")


# --------------------------------------------------------------------------------------------
# Free parameters and BIC
# --------------------------------------------------------------------------------------------
def transition_mask(n_states: int, topology: str) -> np.ndarray:
    """Allowed transitions of a topology.

    Parameters
    ----------
    n_states : int
    topology : {"left-right", "ergodic"}
        ``left-right`` allows i -> i and i -> i+1 (the last state is absorbing).

    Returns
    -------
    mask : ndarray of bool, shape (n_states, n_states)
    """
    if topology == "ergodic":
        return np.ones((n_states, n_states), dtype=bool)
    if topology == "left-right":
        return np.eye(n_states, dtype=bool) | np.eye(n_states, k=1, dtype=bool)
    raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")


def start_mask(n_states: int, topology: str) -> np.ndarray:
    """Allowed start states: all for ergodic, only state 0 for left-right, shape (n_states,)."""
    if topology == "ergodic":
        return np.ones(n_states, dtype=bool)
    if topology == "left-right":
        mask = np.zeros(n_states, dtype=bool)
        mask[0] = True
        return mask
    raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")


def count_free_parameters(
    n_states: int,
    n_mix: int,
    n_features: int,
    covariance_type: str,
    topology: str = "ergodic",
) -> int:
    """Number of free scalar parameters of a GMM-HMM, for BIC.

    Each probability vector with ``m`` allowed entries has ``m - 1`` free parameters, so:
    start ``(#allowed starts - 1)``, transitions ``sum_i (#allowed in row i - 1)``, mixture
    weights ``n_states * (n_mix - 1)``, means ``n_states * n_mix * n_features`` and
    covariances ``n_states * n_mix * n_features * (n_features + 1) / 2`` (full) or
    ``n_states * n_mix * n_features`` (diag).

    Parameters
    ----------
    n_states, n_mix, n_features : int
    covariance_type : {"full", "diag"}
    topology : {"left-right", "ergodic"}

    Returns
    -------
    int
    """
    if covariance_type not in COVARIANCE_TYPES:
        raise ValueError(f"covariance_type must be one of {COVARIANCE_TYPES}, got {covariance_type!r}")
    if min(n_states, n_mix, n_features) < 1:
        raise ValueError("n_states, n_mix and n_features must be >= 1")
    n_start = int(start_mask(n_states, topology).sum()) - 1
    n_trans = int(np.maximum(transition_mask(n_states, topology).sum(axis=1) - 1, 0).sum())
    n_weights = n_states * (n_mix - 1)
    n_means = n_states * n_mix * n_features
    if covariance_type == "full":
        n_covars = n_states * n_mix * n_features * (n_features + 1) // 2
    else:
        n_covars = n_states * n_mix * n_features
    return n_start + n_trans + n_weights + n_means + n_covars


def bic(log_likelihood: float, n_parameters: int, n_samples: int) -> float:
    """Bayesian information criterion ``-2 log L + p log n`` (lower is better)."""
    return -2.0 * float(log_likelihood) + n_parameters * math.log(n_samples)


# --------------------------------------------------------------------------------------------
# Data validation, standardisation
# --------------------------------------------------------------------------------------------
def validate_sequences(sequences: Sequence[np.ndarray], n_features: int | None = None) -> list[np.ndarray]:
    """Check a list of demonstrations, each ``(n_samples_i, n_features)``, finite, >= 2 samples.

    Returns
    -------
    list of ndarray of float64
    """
    if isinstance(sequences, np.ndarray) and sequences.ndim == 2:
        sequences = [sequences]
    if len(sequences) == 0:
        raise ValueError("need at least one sequence")
    checked = []
    for i, seq in enumerate(sequences):
        arr = np.asarray(seq, dtype=np.float64)
        if arr.ndim != 2:
            raise ValueError(f"sequence {i} must have shape (n_samples, n_features), got {arr.shape}")
        if n_features is None:
            n_features = arr.shape[1]
        if arr.shape[1] != n_features:
            raise ValueError(f"sequence {i} has {arr.shape[1]} features, expected {n_features} (shape {arr.shape})")
        if arr.shape[0] < 2:
            raise ValueError(f"sequence {i} has {arr.shape[0]} samples, need >= 2")
        if not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise ValueError(f"sequence {i} has a non-finite value at sample {bad[0]}, feature {bad[1]}")
        checked.append(arr)
    return checked


def fit_scaler(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature mean and scale of ``data`` (n_samples, n_features); constant features get scale 1.

    Forces (N) and moments (N m) differ by an order of magnitude; one covariance floor only
    makes sense in standardised units.
    """
    mean = data.mean(axis=0)
    scale = data.std(axis=0)
    # A channel that never moves (e.g. a simulated mz of exactly 0) would divide by zero.
    scale = np.where(scale > 1e-9 * np.maximum(1.0, np.abs(mean)), scale, 1.0)
    return mean, scale


# --------------------------------------------------------------------------------------------
# hmmlearn glue
# --------------------------------------------------------------------------------------------
def floor_covariances(covars: np.ndarray, covariance_type: str, floor: float) -> np.ndarray:
    """Clip covariance eigenvalues (full) or variances (diag) from below at ``floor``.

    Parameters
    ----------
    covars : ndarray, shape (n_states, n_mix, n_features, n_features) or (n_states, n_mix, n_features)
    covariance_type : {"full", "diag"}
    floor : float

    Returns
    -------
    ndarray, same shape, symmetric positive definite.
    """
    if covariance_type == "diag":
        return np.maximum(covars, floor)
    sym = 0.5 * (covars + np.swapaxes(covars, -1, -2))
    eigval, eigvec = np.linalg.eigh(sym)
    if np.all(eigval >= floor):
        return sym
    eigval = np.maximum(eigval, floor)
    return np.einsum("...ij,...j,...kj->...ik", eigvec, eigval, eigvec)


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    """logsumexp that tolerates all -inf slices (returns -inf there)."""
    peak = np.max(a, axis=axis, keepdims=True)
    peak = np.where(np.isfinite(peak), peak, 0.0)
    with np.errstate(divide="ignore", under="ignore"):
        out = np.log(np.sum(np.exp(a - peak), axis=axis, keepdims=True)) + peak
    return np.squeeze(out, axis=axis)


def log_component_densities(
    X: np.ndarray, weights: np.ndarray, means: np.ndarray, covars: np.ndarray, covariance_type: str
) -> np.ndarray:
    """Weighted log densities of every mixture component.

    Parameters
    ----------
    X : ndarray, shape (n_samples, n_features)
    weights : ndarray, shape (n_states, n_mix)
    means : ndarray, shape (n_states, n_mix, n_features)
    covars : ndarray, shape (n_states, n_mix, n_features, n_features) or (n_states, n_mix, n_features)
    covariance_type : {"full", "diag"}

    Returns
    -------
    ndarray, shape (n_samples, n_states, n_mix)
        ``log w_km + log N(x_t; mu_km, S_km)``.
    """
    n_features = X.shape[1]
    centered = X[:, None, None, :] - means[None]
    if covariance_type == "full":
        chol = np.linalg.cholesky(covars)
        inv_chol = np.linalg.inv(chol)
        solved = np.einsum("jkab,ijkb->ijka", inv_chol, centered, optimize=True)
        log_det = 2.0 * np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(axis=-1)
    else:
        solved = centered / np.sqrt(covars)[None]
        log_det = np.log(covars).sum(axis=-1)
    maha = np.einsum("ijka,ijka->ijk", solved, solved)
    with np.errstate(divide="ignore"):
        log_w = np.log(weights)
    return log_w[None] - 0.5 * (n_features * np.log(2 * np.pi) + log_det[None] + maha)


class _FlooredGMMHMM(_hmm.GMMHMM):
    """GMMHMM that keeps the caller's initial parameters and floors covariances in every M-step."""

    def __init__(self, *args, covar_floor: float = 1e-3, **kwargs):
        super().__init__(*args, **kwargs)
        self.covar_floor = covar_floor

    def _init(self, X, lengths=None):
        # All parameters are set by the caller; skip hmmlearn's k-means (slow, global RNG).
        self._check_and_set_n_features(X)
        self._init_covar_priors()
        self._fix_priors_shape()

    def _log_component_densities(self, X: np.ndarray) -> np.ndarray:
        """log(w_km N(x_t; mu_km, S_km)) for all states and mixtures at once, shape (n_samples, n_states, n_mix)."""
        return log_component_densities(X, self.weights_, self.means_, self.covars_, self.covariance_type)

    def _do_estep(self, X, lengths):
        # Same statistics as hmmlearn's GMMHMM E-step, but the Gaussian densities are
        # computed once for all samples and states (hmmlearn loops per sequence and per
        # state, twice); forward/backward and xi sums still use hmmlearn's C code.
        stats = self._initialize_sufficient_statistics()
        log_comp = self._log_component_densities(X)
        log_frame = _logsumexp(log_comp, axis=2)
        post_comp = np.empty_like(log_frame)
        curr_logprob = 0.0
        start = 0
        for length in lengths:
            end = start + int(length)
            lattice = log_frame[start:end]
            logprob, fwd = _hmmc.forward_log(self.startprob_, self.transmat_, lattice)
            bwd = _hmmc.backward_log(self.startprob_, self.transmat_, lattice)
            posteriors = self._compute_posteriors_log(fwd, bwd)
            self._accumulate_sufficient_statistics_log(
                stats=stats, X=X[start:end], lattice=lattice, posteriors=posteriors,
                fwdlattice=fwd, bwdlattice=bwd)
            post_comp[start:end] = posteriors
            curr_logprob += logprob
            start = end
        with np.errstate(under="ignore"):
            post_comp_mix = post_comp[:, :, None] * np.exp(log_comp - log_frame[:, :, None])
        stats["post_mix_sum"] += post_comp_mix.sum(axis=0)
        stats["post_sum"] += post_comp.sum(axis=0)
        if "m" in self.params:
            stats["m_n"] += np.einsum("ijk,il->jkl", post_comp_mix, X)
        if "c" in self.params:
            centered = X[:, None, None, :] - self.means_
            if self.covariance_type == "full":
                weighted = centered * post_comp_mix[..., None]
                stats["c_n"] += np.einsum("ijka,ijkb->jkab", weighted, centered, optimize=True)
            else:
                stats["c_n"] += np.einsum("ijk,ijkl->jkl", post_comp_mix, centered ** 2)
        return stats, curr_logprob

    def _do_mstep(self, stats):
        super()._do_mstep(stats)
        self.covars_ = floor_covariances(self.covars_, self.covariance_type, self.covar_floor)
        # A mixture component nobody visits gets weight 0 and an arbitrary mean; keep a tiny
        # weight so log-likelihoods stay finite and the model stays a valid mixture.
        w = np.maximum(self.weights_, 1e-12)
        self.weights_ = w / w.sum(axis=1, keepdims=True)


def make_gmmhmm(
    startprob: np.ndarray,
    transmat: np.ndarray,
    weights: np.ndarray,
    means: np.ndarray,
    covars: np.ndarray,
    covariance_type: str,
) -> _hmm.GMMHMM:
    """A plain, scoring-ready hmmlearn ``GMMHMM`` with the given parameters (copies them)."""
    n_states, n_mix, n_features = means.shape
    model = _hmm.GMMHMM(n_components=n_states, n_mix=n_mix, covariance_type=covariance_type,
                        init_params="", params="")
    model.n_features = n_features
    model.startprob_ = np.array(startprob, dtype=np.float64)
    model.transmat_ = np.array(transmat, dtype=np.float64)
    model.weights_ = np.array(weights, dtype=np.float64)
    model.means_ = np.array(means, dtype=np.float64)
    model.covars_ = np.array(covars, dtype=np.float64)
    return model


@contextlib.contextmanager
def _seeded_global_numpy_rng(seed: int) -> Iterator[None]:
    """Seed numpy's legacy global RNG for the duration (hmmlearn may draw from it), then restore."""
    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(saved)


# --------------------------------------------------------------------------------------------
# Initialisation (seeded, ours)
# --------------------------------------------------------------------------------------------
def _kmeans(data: np.ndarray, n_clusters: int, rng: np.random.Generator, n_iter: int = 20) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding; returns centres (n_clusters, n_features)."""
    n = data.shape[0]
    if n <= n_clusters:
        # Too few points: jitter copies of the points so every centre is distinct.
        idx = rng.integers(0, n, size=n_clusters)
        return data[idx] + 1e-3 * rng.standard_normal((n_clusters, data.shape[1]))
    centres = [data[rng.integers(n)]]
    d2 = ((data - centres[0]) ** 2).sum(axis=1)
    for _ in range(1, n_clusters):
        total = d2.sum()
        pick = rng.integers(n) if total <= 0 else rng.choice(n, p=d2 / total)
        centres.append(data[pick])
        d2 = np.minimum(d2, ((data - data[pick]) ** 2).sum(axis=1))
    centres = np.array(centres)
    for _ in range(n_iter):
        labels = ((data[:, None, :] - centres[None]) ** 2).sum(axis=2).argmin(axis=1)
        new = np.array([data[labels == k].mean(axis=0) if np.any(labels == k) else centres[k]
                        for k in range(n_clusters)])
        if np.allclose(new, centres):
            break
        centres = new
    return centres


def _segment_labels(lengths: Sequence[int], n_states: int, rng: np.random.Generator, jitter: bool) -> np.ndarray:
    """State labels from a (jittered) uniform split of every sequence into n_states segments."""
    labels = []
    for length in lengths:
        if jitter:
            fractions = np.cumsum(rng.dirichlet(np.full(n_states, 4.0)))[:-1]
        else:
            fractions = np.arange(1, n_states) / n_states
        bounds = np.concatenate([[0], np.round(fractions * length).astype(int), [length]])
        seq = np.empty(length, dtype=int)
        for k in range(n_states):
            seq[bounds[k]:bounds[k + 1]] = k
        labels.append(seq)
    return np.concatenate(labels)


def _initial_parameters(
    data: np.ndarray,
    lengths: Sequence[int],
    n_states: int,
    n_mix: int,
    covariance_type: str,
    topology: str,
    covar_floor: float,
    rng: np.random.Generator,
    restart: int,
) -> dict:
    """Starting point for EM in standardised units (dict of startprob, transmat, weights, means, covars)."""
    n_features = data.shape[1]
    if topology == "left-right":
        # Phases follow each other in time: a (jittered) time split puts state k on phase k.
        labels = _segment_labels(lengths, n_states, rng, jitter=restart > 0)
    else:
        centres = _kmeans(data, n_states, rng)
        labels = ((data[:, None, :] - centres[None]) ** 2).sum(axis=2).argmin(axis=1)
    global_cov = np.cov(data.T) + covar_floor * np.eye(n_features)
    means = np.empty((n_states, n_mix, n_features))
    covars_full = np.empty((n_states, n_mix, n_features, n_features))
    for k in range(n_states):
        members = data[labels == k]
        if members.shape[0] < max(2 * n_features, n_mix):
            members = data[rng.choice(data.shape[0], size=max(2 * n_features, n_mix), replace=False)]
        means[k] = _kmeans(members, n_mix, rng)
        cov = np.cov(members.T) + covar_floor * np.eye(n_features)
        # Shrink towards the global covariance: a small state should not start degenerate.
        covars_full[k] = 0.8 * cov + 0.2 * global_cov
    covars_full = floor_covariances(covars_full, "full", covar_floor)
    covars = covars_full if covariance_type == "full" else np.diagonal(covars_full, axis1=2, axis2=3).copy()

    mask = transition_mask(n_states, topology)
    mean_length = float(np.mean(lengths))
    if topology == "left-right":
        stay = float(np.clip(1.0 - n_states / mean_length, 0.5, 0.99))
        transmat = np.where(np.eye(n_states, dtype=bool), stay, 0.0) + np.eye(n_states, k=1) * (1 - stay)
        transmat[-1, -1] = 1.0
        startprob = start_mask(n_states, topology).astype(float)
    else:
        counts = np.full((n_states, n_states), 1.0)
        starts = np.full(n_states, 1.0)
        offset = 0
        for length in lengths:
            seq = labels[offset:offset + length]
            np.add.at(counts, (seq[:-1], seq[1:]), 1.0)
            starts[seq[0]] += 1.0
            offset += length
        transmat = counts * mask
        startprob = starts
    transmat = transmat / transmat.sum(axis=1, keepdims=True)
    startprob = startprob / startprob.sum()
    weights = np.full((n_states, n_mix), 1.0 / n_mix)
    return dict(startprob=startprob, transmat=transmat, weights=weights, means=means, covars=covars)


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass
class TrainingConfig:
    """Settings of :func:`fit_skill_hmm`.

    Attributes
    ----------
    n_states_candidates : tuple of int
        Numbers of hidden states tried; BIC picks one.
    n_mix : int
        Gaussians per state.
    covariance_type : {"full", "diag"}
        ``full`` by default: moments are lever arm x force, so the channels are strongly
        correlated and a diagonal model double-counts evidence. Measured on the synthetic
        8-skill library: same direction accuracy (1.0), but the median TM margin on
        unfamiliar windows is -838 nats (full) vs +136 (diag, i.e. mostly accepted);
        training ~3x slower; scoring cost identical (the scorer expands diag to full).
    topology : {"left-right", "ergodic"}
        ``left-right`` (i -> i, i -> i+1): a skill's reaction goes through its phases in order.
    n_restarts : int
        EM restarts per candidate (restart 0 deterministic time split, others jittered).
    n_iter, tol : EM limits (hmmlearn semantics; ``tol`` in nats of total log-likelihood).
    covar_floor : float
        Lower bound on covariance eigenvalues in standardised units, enforced in every M-step.
    transition_floor : float
        After EM, every transition gets at least this probability,
        ``A <- (1 - N eps) A + eps``: a left-to-right model keeps its shape but a window that
        steps back a phase costs log(eps) instead of -inf, and the forward recursion's dynamic
        range stays bounded (the online scorer's fast path is exact only then). Not a fitted
        parameter, so the BIC count ignores it. 0 keeps strict zeros (scored on a slower
        log-space path).
    seed : int
    """

    n_states_candidates: tuple[int, ...] = (2, 3, 4, 5, 6)
    n_mix: int = 2
    covariance_type: str = "full"
    topology: str = "left-right"
    n_restarts: int = 3
    n_iter: int = 50
    tol: float = 1e-2
    covar_floor: float = 1e-3
    transition_floor: float = 1e-6
    seed: int = 0

    def validate(self) -> None:
        if self.covariance_type not in COVARIANCE_TYPES:
            raise ValueError(f"covariance_type must be one of {COVARIANCE_TYPES}, got {self.covariance_type!r}")
        if self.topology not in TOPOLOGIES:
            raise ValueError(f"topology must be one of {TOPOLOGIES}, got {self.topology!r}")
        if not self.n_states_candidates or min(self.n_states_candidates) < 1:
            raise ValueError(f"n_states_candidates must be non-empty and >= 1, got {self.n_states_candidates}")
        if self.n_mix < 1 or self.n_restarts < 1 or self.n_iter < 1:
            raise ValueError("n_mix, n_restarts and n_iter must be >= 1")
        if not self.covar_floor > 0:
            raise ValueError(f"covar_floor must be > 0, got {self.covar_floor}")
        if not 0 <= self.transition_floor * max(self.n_states_candidates) < 1:
            raise ValueError(f"transition_floor must be in [0, 1/n_states), got {self.transition_floor}")


@dataclasses.dataclass
class SkillHMM:
    """One skill's HMM, parameters in standardised units ``z = (x - scaler_mean_) / scaler_scale_``.

    Attributes
    ----------
    skill_id : str
    covariance_type : {"full", "diag"}
    topology : {"left-right", "ergodic"}
    startprob_ : ndarray, shape (n_states,)
    transmat_ : ndarray, shape (n_states, n_states)
    weights_ : ndarray, shape (n_states, n_mix)
    means_ : ndarray, shape (n_states, n_mix, n_features)
    covars_ : ndarray, shape (n_states, n_mix, n_features, n_features) (full) or
        (n_states, n_mix, n_features) (diag)
    scaler_mean_, scaler_scale_ : ndarray, shape (n_features,)
        In raw units (N, N m).
    bic_curve_ : list of dict
        One entry per candidate: n_states, bic, log_likelihood, n_parameters, restart_log_likelihoods.
    training_info_ : dict
        Settings, seed, data sizes, convergence; JSON-serialisable.
    """

    skill_id: str
    covariance_type: str
    topology: str
    startprob_: np.ndarray
    transmat_: np.ndarray
    weights_: np.ndarray
    means_: np.ndarray
    covars_: np.ndarray
    scaler_mean_: np.ndarray
    scaler_scale_: np.ndarray
    bic_curve_: list = dataclasses.field(default_factory=list)
    training_info_: dict = dataclasses.field(default_factory=dict)

    @property
    def n_states(self) -> int:
        return int(self.means_.shape[0])

    @property
    def n_mix(self) -> int:
        return int(self.means_.shape[1])

    @property
    def n_features(self) -> int:
        return int(self.means_.shape[2])

    def standardise(self, X: np.ndarray) -> np.ndarray:
        """Raw (n_samples, n_features) -> standardised units."""
        return (np.asarray(X, dtype=np.float64) - self.scaler_mean_) / self.scaler_scale_

    def raw_emissions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Emission mixtures in raw units (N, N m), full covariances.

        The scaler is affine, so ``x = mean + scale * z`` maps N(mu, S) to
        N(mean + scale * mu, D S D) with D = diag(scale): exact, and it makes log-likelihoods of
        models with different scalers comparable (all are densities of the raw wrench).

        Returns
        -------
        weights : ndarray, shape (n_states, n_mix)
        means : ndarray, shape (n_states, n_mix, n_features)
        covars : ndarray, shape (n_states, n_mix, n_features, n_features)
        """
        scale = self.scaler_scale_
        means = self.scaler_mean_ + self.means_ * scale
        if self.covariance_type == "full":
            full = self.covars_
        else:
            full = self.covars_[..., :, None] * np.eye(self.n_features)
        covars = full * scale[:, None] * scale[None, :]
        return self.weights_.copy(), means, covars

    def to_hmmlearn(self, units: str = "raw", startprob: np.ndarray | None = None) -> _hmm.GMMHMM:
        """An hmmlearn copy for scoring, in ``"raw"`` (full covariances) or ``"standardised"`` units.

        ``startprob`` overrides the start distribution (e.g. the one the online scorer uses
        for sliding windows).
        """
        start = self.startprob_ if startprob is None else np.asarray(startprob, dtype=np.float64)
        if units == "raw":
            weights, means, covars = self.raw_emissions()
            return make_gmmhmm(start, self.transmat_, weights, means, covars, "full")
        if units == "standardised":
            return make_gmmhmm(start, self.transmat_, self.weights_, self.means_, self.covars_,
                               self.covariance_type)
        raise ValueError(f"units must be 'raw' or 'standardised', got {units!r}")

    def score(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> float:
        """Log-likelihood of raw data (n_samples, n_features) with the model's own start distribution."""
        X = validate_sequences([X], self.n_features)[0]
        jacobian = -np.log(self.scaler_scale_).sum() * X.shape[0]
        return float(self.to_hmmlearn("standardised").score(self.standardise(X), lengths)) + jacobian


def fit_skill_hmm(
    sequences: Sequence[np.ndarray],
    skill_id: str,
    config: TrainingConfig | None = None,
) -> SkillHMM:
    """Train one skill's HMM with Baum-Welch, choosing the number of states by BIC.

    Parameters
    ----------
    sequences : list of ndarray, each shape (n_samples_i, n_features)
        Reaction wrenches of the skill's demonstrations / self-reproductions, raw units.
    skill_id : str
    config : TrainingConfig, optional

    Returns
    -------
    SkillHMM
        The candidate with the lowest BIC (ties -> fewer states), best of its restarts by
        log-likelihood. Deterministic given the data and ``config.seed``.
    """
    config = config or TrainingConfig()
    config.validate()
    seqs = validate_sequences(sequences)
    raw = np.concatenate(seqs)
    lengths = [len(s) for s in seqs]
    n_samples, n_features = raw.shape
    scaler_mean, scaler_scale = fit_scaler(raw)
    data = (raw - scaler_mean) / scaler_scale

    # One BLAS thread: the E-step's small products are 2-3x faster without OpenBLAS thread
    # hand-offs, and a fixed reduction order keeps results identical across machines' core counts.
    with threadpool_limits(limits=1):
        curve, best_by_k = _bic_sweep(data, lengths, n_features, n_samples, config)

    chosen = min(curve, key=lambda c: (c["bic"], c["n_states"]))
    if not math.isfinite(chosen["bic"]):
        raise ValueError(f"skill {skill_id!r}: every EM fit diverged (non-finite log-likelihood)")
    params = best_by_k[chosen["n_states"]]
    n_chosen = chosen["n_states"]
    transmat = params["transmat"] * (1.0 - n_chosen * config.transition_floor) + config.transition_floor
    floored_ll = float(make_gmmhmm(params["startprob"], transmat, params["weights"], params["means"],
                                   params["covars"], config.covariance_type).score(data, lengths))
    # Standardised -> raw log-likelihood: subtract log|det D| per sample.
    raw_ll = floored_ll - n_samples * float(np.log(scaler_scale).sum())
    info = dict(
        config=dataclasses.asdict(config),
        n_sequences=len(seqs),
        n_samples=n_samples,
        n_features=n_features,
        chosen_n_states=chosen["n_states"],
        # BIC still falling at the edge of the range: widen n_states_candidates.
        chosen_at_range_edge=chosen["n_states"] in (min(config.n_states_candidates),
                                                    max(config.n_states_candidates)) and
        len(set(config.n_states_candidates)) > 1,
        log_likelihood_standardised_em=chosen["log_likelihood"],
        log_likelihood_standardised=floored_ll,
        log_likelihood_raw=raw_ll,
        em_iterations=params["n_iter"],
        em_converged=params["converged"],
        restart=params["restart"],
    )
    info["config"]["n_states_candidates"] = list(config.n_states_candidates)
    return SkillHMM(
        skill_id=str(skill_id),
        covariance_type=config.covariance_type,
        topology=config.topology,
        startprob_=params["startprob"],
        transmat_=transmat,
        weights_=params["weights"],
        means_=params["means"],
        covars_=params["covars"],
        scaler_mean_=scaler_mean,
        scaler_scale_=scaler_scale,
        bic_curve_=curve,
        training_info_=info,
    )


def _bic_sweep(data, lengths, n_features, n_samples, config: TrainingConfig):
    """Best-of-restarts fit per candidate K; returns (BIC curve, {K: fitted params})."""
    curve = []
    best_by_k = {}
    for n_states in sorted(set(config.n_states_candidates)):
        n_params = count_free_parameters(n_states, config.n_mix, n_features, config.covariance_type,
                                         config.topology)
        restart_lls = []
        best = None
        for restart in range(config.n_restarts):
            # One generator per (seed, K, restart): a candidate's result does not depend on
            # which other candidates were tried.
            rng = np.random.default_rng([config.seed, n_states, restart])
            fitted = _fit_once(data, lengths, n_states, config, rng, restart)
            restart_lls.append(fitted["log_likelihood"])
            if best is None or fitted["log_likelihood"] > best["log_likelihood"]:
                best = fitted
        finite = np.isfinite(best["log_likelihood"])
        score = bic(best["log_likelihood"], n_params, n_samples) if finite else math.inf
        curve.append(dict(n_states=n_states, bic=score, log_likelihood=best["log_likelihood"],
                          n_parameters=n_params, restart_log_likelihoods=restart_lls))
        best_by_k[n_states] = best
    return curve, best_by_k


def _fit_once(data, lengths, n_states, config: TrainingConfig, rng: np.random.Generator, restart: int) -> dict:
    init = _initial_parameters(data, lengths, n_states, config.n_mix, config.covariance_type,
                               config.topology, config.covar_floor, rng, restart)
    model = _FlooredGMMHMM(
        n_components=n_states, n_mix=config.n_mix, covariance_type=config.covariance_type,
        n_iter=config.n_iter, tol=config.tol, init_params="", params="stmcw",
        random_state=int(rng.integers(2**31 - 1)), covar_floor=config.covar_floor,
    )
    model.startprob_ = init["startprob"]
    model.transmat_ = init["transmat"]
    model.weights_ = init["weights"]
    model.means_ = init["means"]
    model.covars_ = init["covars"]
    with _seeded_global_numpy_rng(int(rng.integers(2**31 - 1))), warnings.catch_warnings(), \
            np.errstate(divide="ignore", under="ignore"):
        warnings.simplefilter("ignore")
        try:
            model.fit(data, lengths)
            ll = float(model.score(data, lengths))
        except (ValueError, np.linalg.LinAlgError):
            ll = -math.inf
    transmat = np.array(model.transmat_)
    # A state EM never visits leaves a zero (then NaN) row; make it absorbing instead.
    bad_rows = ~np.isfinite(transmat).all(axis=1) | (transmat.sum(axis=1) <= 0)
    if bad_rows.any():
        transmat[bad_rows] = np.eye(n_states)[bad_rows]
        ll = -math.inf  # a degenerate fit never wins
    finite = all(np.isfinite(getattr(model, a)).all() for a in ("startprob_", "weights_", "means_", "covars_"))
    covars = np.array(model.covars_)
    if not finite:
        ll = -math.inf
        # A diverged fit (NaN covariances) never wins; keep its record well-formed.
        covars = np.where(np.isfinite(covars), covars, 0.0)
        if config.covariance_type == "full":
            covars = covars + np.eye(covars.shape[-1])
        else:
            covars = covars + 1.0
    return dict(
        startprob=np.array(model.startprob_), transmat=transmat, weights=np.array(model.weights_),
        means=np.array(model.means_),
        covars=floor_covariances(covars, config.covariance_type, config.covar_floor),
        log_likelihood=ll, n_iter=int(model.monitor_.iter), converged=bool(model.monitor_.converged),
        restart=restart,
    )
