"""The threshold model (TM) of Lee and Kim (IEEE PAMI 1999), built from a library of skill HMMs.

Every state of every skill HMM is copied, emissions unchanged (in raw units, so the copies of
skills with different scalers stay comparable), and the copies are fully connected:

- ``variant="uniform"`` (the paper's wording): a_ij = 1 / N for all i, j.
- ``variant="lee_kim"``: keep each state's self-transition a_ii of its skill HMM and spread
  1 - a_ii uniformly over the N - 1 other states.

Either way each transition row is ``diag(u) + r 1^T`` (a diagonal plus one constant per row),
which the online scorer exploits: O(N) instead of O(N^2) per forward step.

The TM is a pure function of the skill models: :func:`build_threshold_model` is the only way
to make one, so "rebuild whenever the library changes" is "call it again".
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from .hmm_model import SkillHMM, make_gmmhmm

TM_VARIANTS = ("uniform", "lee_kim")
_MIN_OFF_DIAGONAL = 1e-9
START_DISTRIBUTIONS = ("uniform", "stationary", "model")


def check_library(skills: Sequence[SkillHMM]) -> int:
    """Validate that skills can share a TM and a scorer; return n_features.

    Raises
    ------
    ValueError
        Empty library, duplicate skill ids, or a model whose feature dimension differs from the
        first one (named).
    """
    if len(skills) == 0:
        raise ValueError("the library has no skill HMMs")
    first = skills[0]
    seen = set()
    for model in skills:
        if model.skill_id in seen:
            raise ValueError(f"duplicate skill id {model.skill_id!r} in the library")
        seen.add(model.skill_id)
        if model.n_features != first.n_features:
            raise ValueError(
                f"skill {model.skill_id!r} has n_features={model.n_features} (means shape "
                f"{model.means_.shape}) but skill {first.skill_id!r} has n_features={first.n_features}")
        if model.scaler_mean_.shape != (model.n_features,) or model.scaler_scale_.shape != (model.n_features,):
            raise ValueError(f"skill {model.skill_id!r}: scaler shape {model.scaler_mean_.shape} / "
                             f"{model.scaler_scale_.shape} does not match n_features={model.n_features}")
    return first.n_features


def stationary_distribution(transmat: np.ndarray) -> np.ndarray:
    """Left eigenvector of ``transmat`` (n, n) for eigenvalue 1, normalised, shape (n,).

    For a left-to-right model this is all mass on the absorbing last state: useless as a window
    start, which is why "uniform" is the scorer's default.
    """
    n = transmat.shape[0]
    # Solve pi (A - I) = 0 with sum(pi) = 1 as a least-squares system (robust to reducible A).
    system = np.vstack([transmat.T - np.eye(n), np.ones((1, n))])
    rhs = np.zeros(n + 1)
    rhs[-1] = 1.0
    pi, *_ = np.linalg.lstsq(system, rhs, rcond=None)
    pi = np.clip(pi, 0.0, None)
    return pi / pi.sum()


def window_start_distribution(model_startprob: np.ndarray, transmat: np.ndarray, mode: str) -> np.ndarray:
    """Start distribution used for sliding windows, shape (n_states,).

    ``"uniform"``: every state equally likely (a window may start mid-skill);
    ``"stationary"``: the chain's stationary distribution (sensible for ergodic models);
    ``"model"``: the trained start distribution (windows anchored at the skill's onset).
    """
    n = transmat.shape[0]
    if mode == "uniform":
        return np.full(n, 1.0 / n)
    if mode == "stationary":
        return stationary_distribution(transmat)
    if mode == "model":
        return np.asarray(model_startprob, dtype=np.float64).copy()
    raise ValueError(f"start distribution must be one of {START_DISTRIBUTIONS}, got {mode!r}")


@dataclasses.dataclass
class ThresholdModel:
    """Ergodic model over copies of all skill states (raw units, full covariances, padded mixtures).

    Attributes
    ----------
    variant : {"uniform", "lee_kim"}
    skill_ids : list of str
    state_owner_ : ndarray of int, shape (n_states,)
        Index into ``skill_ids`` of the skill each state was copied from.
    state_index_ : ndarray of int, shape (n_states,)
        State index within that skill.
    startprob_ : ndarray, shape (n_states,)
        Uniform (the stationary distribution of the uniform variant).
    transmat_ : ndarray, shape (n_states, n_states)
    self_transition_ : ndarray, shape (n_states,)
        Diagonal of ``transmat_``.
    off_diagonal_ : ndarray, shape (n_states,)
        The constant off-diagonal value of each row: ``transmat_ = diag(self - off) + off 1^T``.
    weights_ : ndarray, shape (n_states, n_mix_max)
        Zero for padding components of skills with fewer mixtures.
    means_ : ndarray, shape (n_states, n_mix_max, n_features)
    covars_ : ndarray, shape (n_states, n_mix_max, n_features, n_features)
    """

    variant: str
    skill_ids: list
    state_owner_: np.ndarray
    state_index_: np.ndarray
    startprob_: np.ndarray
    transmat_: np.ndarray
    self_transition_: np.ndarray
    off_diagonal_: np.ndarray
    weights_: np.ndarray
    means_: np.ndarray
    covars_: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.transmat_.shape[0])

    def to_hmmlearn(self, startprob: np.ndarray | None = None):
        """hmmlearn ``GMMHMM`` copy (raw units, full covariances) for verification."""
        start = self.startprob_ if startprob is None else startprob
        return make_gmmhmm(start, self.transmat_, self.weights_, self.means_, self.covars_, "full")


def build_threshold_model(skills: Sequence[SkillHMM], variant: str = "uniform") -> ThresholdModel:
    """Build the TM from all skill HMMs of a library.

    Parameters
    ----------
    skills : sequence of SkillHMM
    variant : {"uniform", "lee_kim"}

    Returns
    -------
    ThresholdModel
    """
    if variant not in TM_VARIANTS:
        raise ValueError(f"TM variant must be one of {TM_VARIANTS}, got {variant!r}")
    n_features = check_library(skills)
    n_total = sum(m.n_states for m in skills)
    if n_total < 2:
        raise ValueError("the threshold model needs at least 2 states in total")
    n_mix_max = max(m.n_mix for m in skills)
    weights = np.zeros((n_total, n_mix_max))
    means = np.zeros((n_total, n_mix_max, n_features))
    covars = np.zeros((n_total, n_mix_max, n_features, n_features))
    owner = np.empty(n_total, dtype=int)
    index = np.empty(n_total, dtype=int)
    self_transition = np.empty(n_total)
    row = 0
    for k, model in enumerate(skills):
        w, mu, cov = model.raw_emissions()
        n, m = model.n_states, model.n_mix
        weights[row:row + n, :m] = w
        means[row:row + n, :m] = mu
        covars[row:row + n, :m] = cov
        # Padding components: weight 0, a harmless valid copy of component 0.
        means[row:row + n, m:] = mu[:, :1]
        covars[row:row + n, m:] = cov[:, :1]
        owner[row:row + n] = k
        index[row:row + n] = np.arange(n)
        self_transition[row:row + n] = np.diag(model.transmat_)
        row += n

    if variant == "uniform":
        diag = np.full(n_total, 1.0 / n_total)
        off = np.full(n_total, 1.0 / n_total)
    else:
        # An absorbing skill state (a_ii = 1) would make its TM copy absorbing too: keep a
        # minimum way out so the TM stays ergodic (and its forward recursion well scaled).
        off = np.maximum((1.0 - self_transition) / (n_total - 1), _MIN_OFF_DIAGONAL)
        diag = 1.0 - (n_total - 1) * off
    transmat = np.repeat(off[:, None], n_total, axis=1)
    np.fill_diagonal(transmat, diag)
    return ThresholdModel(
        variant=variant,
        skill_ids=[m.skill_id for m in skills],
        state_owner_=owner,
        state_index_=index,
        startprob_=np.full(n_total, 1.0 / n_total),
        transmat_=transmat,
        self_transition_=diag.copy(),
        off_diagonal_=off,
        weights_=weights,
        means_=means,
        covars_=covars,
    )
