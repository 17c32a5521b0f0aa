"""Online sliding-window scoring of every skill HMM and the threshold model, one sample at a time.

Algorithm: batched forward over all window offsets
---------------------------------------------------
An exact sliding-window likelihood p(x_{t-W+1..t} | lambda) cannot be updated from one forward
vector: dropping the oldest sample needs the joint over the oldest state. So the scorer keeps
``W`` forward vectors per model, one per window start offset (a ring of rows), each kept
scaled (renormalised periodically) with its log scale accumulated separately. Per new
sample x_t:

1. Log densities of every Gaussian component of every skill are computed once (full
   covariances; diagonal models are expanded to full, so the covariance type costs nothing
   here); the TM's states are copies, so it reuses them.
2. Skill models (padded to a common state count, layout (K, N, W)):
   ``alpha[:, j, w] <- b_j(x_t) sum_i A_ij alpha[:, i, w]`` for all W rows of all models;
   the row whose window fell out restarts as ``pi * b(x_t)``.
3. TM: its transitions are ``diag(u) + r 1^T`` (both variants), so
   ``alpha @ A = alpha * u + (alpha @ r) 1^T``: O(W N_TM) instead of O(W N_TM^2). The
   paper's uniform TM with a uniform start is even simpler: its states are i.i.d. uniform,
   so its window log-likelihood is a sliding sum of ``log mean_j b_j(x_t)``: O(N_TM).
4. Window log-likelihood = log(sum of the oldest row) + its accumulated log scale.

Steps 1, 2 and 4 of the skills run in compiled loops (:mod:`.scorer_kernels`, numba): as numpy
calls the same few thousand flops cost ~30 dispatches, 60-80 us per sample on a 2-core VM,
compiled ~15-20 us (``peghole bench classifier``). The exact log-space path and the Lee-Kim TM
below stay numpy (less common; slower but simple).

True complexity per sample: O(C D^2) emissions + O(W sum_k N_k^2) for the skills + O(W N_TM)
for the Lee-Kim TM (O(N_TM + W) for the uniform one); memory O(W (sum_k N_k + N_TM)). Not
O(N^2): an exact sliding window needs the W offsets. (A two-stack aggregation of transfer
matrices would be amortised O(N^3) per model, ~N_TM^3 = 40^3 for the TM, and needs log-space
products.)

Numerics: probabilities are scaled by each model's largest component density (so its best
state has b >= 1). Scaled recursions lose paths whose probability falls below ~1e-308 of the row's total,
which matters when such a path later becomes the best one (a strict left-to-right chain keeps
its states apart: measured errors of 40 % on off-model data). If every transition is
>= a_min (skills trained with ``transition_floor``, the TM by construction), every state is
re-entered with >= a_min of the row's mass each step, so a row's total shrinks by at most
a_min per step and what is dropped is < 1e-308 / a_min relative. Rows are therefore
renormalised only every ``floor(100 / log10(1 / a_min))`` steps (<= W), which keeps totals
above 1e-130. Relative component densities below e^-300 are
raised to e^-300 (relative effect < N M e^-300 / a_min): with the bounded totals entries stay
clear of subnormal numbers, whose arithmetic is ~100x slower on x86. Models with a transition
below 1e-30 (e.g. strict left-to-right ones loaded from disk) are scored by an exact
log-space recursion instead (O(W N^2) exps per sample per model: slower, never wrong).
Log-likelihoods are densities of the raw wrench (N, N m): each skill's scaler is folded into
its emissions, so models with different scalers compare fairly.

Start distribution of a window (``ScorerConfig.start``): ``"uniform"`` (default; a
left-to-right model would otherwise reject every window that starts mid-skill), ``"stationary"``
(sensible for ergodic models, degenerate for left-to-right ones) or ``"model"`` (the trained
start: windows anchored at the skill's onset).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np

from .hmm_model import SkillHMM
from .scorer_kernels import LOG_B_FLOOR as _LOG_B_FLOOR, component_log_densities, fast_forward_step
from .threshold_model import (START_DISTRIBUTIONS, ThresholdModel, build_threshold_model, check_library,
                              window_start_distribution)

# Fast (scaled) path only for models whose every transition is at least this likely: then
# each forward row's total shrinks by >= a_min per step, and what underflow and the emission
# clamp change is < 1e-308 / a_min and N e^-300 / a_min relative: far below the promised 1e-6.
_MIN_FAST_TRANSITION = 1e-30
# A new row started as start * b has total >= min(start) when the start has no tiny entries.
_MIN_SAFE_START = 1e-30
# Relative emissions below e^_LOG_B_FLOOR (-300) are raised to it (see update()).
_LOG_2PI = float(np.log(2.0 * np.pi))


@dataclasses.dataclass
class ScorerConfig:
    """Settings of :class:`OnlineScorer`.

    Attributes
    ----------
    window : int
        W, samples per window (50 = 1 s at 50 Hz).
    start : {"uniform", "stationary", "model"}
        Start distribution of every window, for skills and TM alike (see module docstring).
    delta : float
        Familiar when ``max_k log p(O|lambda_k) > log p(O|TM) + delta`` (nats per window).
    hysteresis : float
        Once familiar, stay familiar until the margin drops below ``delta - hysteresis``; once
        unfamiliar, stay until it rises above ``delta + hysteresis``.
    dwell_samples : int
        A decision flips only after the flip condition held this many consecutive samples.
    min_decision_samples : int or None
        Samples in the window before any decision (``None``: the full window). Earlier results
        say ``decision="pending"``.
    tm_variant : {"uniform", "lee_kim"}
        Used when the scorer builds the TM itself.
    min_loglik_per_sample : float or None
        Optional absolute gate: familiar also requires ``max_k log p(O|lambda_k) / n_window``
        above this (raw units, nats per sample). The TM only compares patterns: a reaction far
        from every state is explained best by one tolerant state of one skill, and the TM
        cannot beat that. ``None`` (the paper) disables it; :func:`calibrate_loglik_floor`
        suggests a value from familiar data.
    """

    window: int = 50
    start: str = "uniform"
    delta: float = 0.0
    hysteresis: float = 2.0
    dwell_samples: int = 1
    min_decision_samples: Optional[int] = None
    tm_variant: str = "uniform"
    min_loglik_per_sample: Optional[float] = None

    def validate(self) -> None:
        if int(self.window) != self.window or self.window < 1:
            raise ValueError(f"window must be a positive integer, got {self.window!r}")
        if self.start not in START_DISTRIBUTIONS:
            raise ValueError(f"start must be one of {START_DISTRIBUTIONS}, got {self.start!r}")
        if not np.isfinite(self.delta) or not np.isfinite(self.hysteresis) or self.hysteresis < 0:
            raise ValueError(f"delta must be finite and hysteresis finite >= 0, got {self.delta}, {self.hysteresis}")
        if self.dwell_samples < 1:
            raise ValueError(f"dwell_samples must be >= 1, got {self.dwell_samples}")
        if self.min_loglik_per_sample is not None and not np.isfinite(self.min_loglik_per_sample):
            raise ValueError(f"min_loglik_per_sample must be finite or None, got {self.min_loglik_per_sample}")
        if self.min_decision_samples is not None and not 1 <= self.min_decision_samples <= self.window:
            raise ValueError(f"min_decision_samples must be in [1, window], got {self.min_decision_samples}")


@dataclasses.dataclass(slots=True)
class ScoreResult:
    """What one :meth:`OnlineScorer.update` returns.

    Attributes
    ----------
    accepted : bool
        False when the sample was skipped (then ``skipped_reason`` says why and every other
        field repeats the last accepted result).
    skipped_reason : str or None
    sample_index : int
        Accepted samples since the last reset, minus one.
    n_window : int
        Samples in the scored window (< W until the window fills).
    window_full : bool
    skill_ids : tuple of str
    skill_logliks : ndarray, shape (n_skills,)
        log p(window | skill HMM), raw units.
    tm_loglik : float
    best_index : int
    best_skill : str
    margin : float
        ``max(skill_logliks) - tm_loglik``.
    decision : {"familiar", "unfamiliar", "pending"}
    """

    accepted: bool
    skipped_reason: Optional[str]
    sample_index: int
    n_window: int
    window_full: bool
    skill_ids: tuple
    skill_logliks: np.ndarray
    tm_loglik: float
    best_index: int
    best_skill: str
    margin: float
    decision: str

    @property
    def familiar(self) -> Optional[bool]:
        """True / False once decided, None while pending."""
        return None if self.decision == "pending" else self.decision == "familiar"


class FamiliarityDecision:
    """Familiar / unfamiliar with margin hysteresis, a dwell count and an optional likelihood gate.

    Pure logic (no models), so it is tested on its own. See :class:`ScorerConfig` for the
    parameters.
    """

    def __init__(self, config: ScorerConfig):
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.state = "pending"
        self._flip_count = 0

    def update(self, margin: float, n_window: int, best_loglik: float) -> str:
        """Feed one window's margin (nats), its length and the best skill log-likelihood."""
        cfg = self.config
        needed = cfg.window if cfg.min_decision_samples is None else cfg.min_decision_samples
        if n_window < needed:
            return "pending"
        plausible = cfg.min_loglik_per_sample is None or best_loglik / n_window > cfg.min_loglik_per_sample
        if self.state == "pending":
            self.state = "familiar" if (margin > cfg.delta and plausible) else "unfamiliar"
            self._flip_count = 0
            return self.state
        if self.state == "familiar":
            wants_flip = not (margin > cfg.delta - cfg.hysteresis and plausible)
        else:
            wants_flip = margin > cfg.delta + cfg.hysteresis and plausible
        self._flip_count = self._flip_count + 1 if wants_flip else 0
        if self._flip_count >= cfg.dwell_samples:
            self.state = "unfamiliar" if self.state == "familiar" else "familiar"
            self._flip_count = 0
        return self.state


class _EmissionBank:
    """Log densities of every Gaussian component of every skill, raw units (compiled kernel).

    Components are laid out padded by model, shape (K, Nmax * Mmax) (model k, state i, mixture
    component j at column ``i * Mmax + j``), so the per-model recursions need no gather.
    Padding components have a constant of -inf: zero density. Diagonal models are expanded to
    full covariances, so the covariance type costs nothing here.
    """

    def __init__(self, skills: Sequence[SkillHMM]):
        parts = [m.raw_emissions() for m in skills]
        n_features = skills[0].n_features
        self.n_models = len(skills)
        self.n_mix_max = max(m.n_mix for m in skills)
        self.n_states_max = max(m.n_states for m in skills)
        self.n_states = sum(m.n_states for m in skills)
        shape = (self.n_models, self.n_states_max, self.n_mix_max)
        whiten = np.zeros(shape + (n_features, n_features))
        centre = np.zeros(shape + (n_features,))
        const = np.full(shape, -np.inf)
        root_half = np.sqrt(0.5)   # folds the -1/2 of the Gaussian exponent into the squares
        for k, ((weights, means, covars), model) in enumerate(zip(parts, skills)):
            for i in range(model.n_states):
                for j in range(model.n_mix):
                    chol = np.linalg.cholesky(covars[i, j])
                    inv_chol = np.tril(np.linalg.inv(chol))
                    whiten[k, i, j] = inv_chol * root_half
                    centre[k, i, j] = inv_chol @ means[i, j] * root_half
                    with np.errstate(divide="ignore"):
                        const[k, i, j] = (np.log(weights[i, j]) - 0.5 * n_features * _LOG_2PI
                                          - np.log(np.diag(chol)).sum())
        n_comp = self.n_models * self.n_states_max * self.n_mix_max
        self.whiten = np.ascontiguousarray(whiten.reshape(n_comp, n_features, n_features))
        self.centre = np.ascontiguousarray(centre.reshape(n_comp, n_features))
        self.const = np.ascontiguousarray(const.reshape(n_comp))
        self.n_features = n_features
        self.state_shape = shape
        self.log_comp = np.empty((self.n_models, self.n_states_max * self.n_mix_max))
        self.shift = np.empty(self.n_models)
        real = np.zeros((self.n_models, self.n_states_max), dtype=bool)
        for k, model in enumerate(skills):
            real[k, :model.n_states] = True
        self.real_states = real.ravel()

    def evaluate(self, x: np.ndarray) -> float:
        """Fill ``log_comp`` (K, Nmax * Mmax) and ``shift`` (K,) for x (n_features,), C-contiguous float64.

        Returns log of the summed density of all components, NaN when x cannot be scored.
        """
        return component_log_densities(x, self.whiten, self.centre, self.const, self.log_comp, self.shift)

    def state_log_emissions(self, log_comp: np.ndarray) -> np.ndarray:
        """log b of every state from component log densities: (K, Nmax), padding states -inf."""
        per_state = log_comp.reshape(self.state_shape)
        if self.n_mix_max == 1:
            return per_state[..., 0].copy()
        with np.errstate(invalid="ignore"):   # -inf - -inf inside logaddexp for padding states
            return np.logaddexp.reduce(per_state, axis=2)

    def log_emissions(self, x: np.ndarray) -> np.ndarray:
        """x (n_features,) -> log b_s(x) for all states s in library order, shape (n_states,)."""
        self.evaluate(np.ascontiguousarray(x, dtype=np.float64))
        return self.state_log_emissions(self.log_comp).ravel()[self.real_states]


def _renormalisation_period(min_transition: float, window: int) -> int:
    """Steps a scaled forward row may go without renormalising: a_min**period >= 1e-100."""
    decades = -np.log10(min(max(min_transition, 1e-300), 1.0))
    return int(max(1, min(window, np.floor(100.0 / max(decades, 1e-9)))))


class OnlineScorer:
    """Sliding-window log-likelihoods of all skill HMMs and the TM, updated per 50 Hz sample.

    Parameters
    ----------
    skills : sequence of SkillHMM
        All models must share n_features (ValueError naming the odd one otherwise).
    threshold_model : ThresholdModel, optional
        Built from ``skills`` with ``config.tm_variant`` when omitted. Must have been built
        from the same skills (checked by skill id and state count).
    config : ScorerConfig, optional

    Examples
    --------
    >>> scorer = OnlineScorer(models, config=ScorerConfig(window=50))      # doctest: +SKIP
    >>> result = scorer.update(wrench)                                       # doctest: +SKIP
    >>> result.best_skill, result.decision                                   # doctest: +SKIP
    """

    def __init__(self, skills: Sequence[SkillHMM], threshold_model: ThresholdModel | None = None,
                 config: ScorerConfig | None = None):
        self.config = config or ScorerConfig()
        self.config.validate()
        self.skills = list(skills)
        self.n_features = check_library(self.skills)
        self.tm = threshold_model or build_threshold_model(self.skills, self.config.tm_variant)
        if list(self.tm.skill_ids) != [m.skill_id for m in self.skills] or \
                self.tm.n_states != sum(m.n_states for m in self.skills):
            raise ValueError("threshold_model was not built from these skills (rebuild it with "
                             "build_threshold_model(skills))")
        self.skill_ids = tuple(m.skill_id for m in self.skills)
        self._emissions = _EmissionBank(self.skills)
        self._decider = FamiliarityDecision(self.config)
        self._setup_models()
        self.counters = {"accepted": 0, "non_finite": 0, "out_of_range": 0, "resets": 0}
        self.reset()
        self.counters["resets"] = 0

    # ---------------------------------------------------------------- setup
    def _setup_models(self) -> None:
        window = self.config.window
        bank = self._emissions
        # Scaled forward is exact only when every state can be re-entered with probability
        # >= a_min (see module docstring); models with (near-)zero transitions, e.g. strict
        # left-to-right ones, go through the exact log-space path instead.
        self._fast = [k for k, m in enumerate(self.skills) if m.transmat_.min() >= _MIN_FAST_TRANSITION]
        self._slow = [k for k, m in enumerate(self.skills) if m.transmat_.min() < _MIN_FAST_TRANSITION]
        self._fast_transmat, self._fast_start = self._padded(self._fast, log=False)
        self._slow_log_transmat, self._slow_log_start = self._padded(self._slow, log=True)
        self._fast_idx = np.array(self._fast, dtype=np.int64)
        self._slow_idx = np.array(self._slow, dtype=int)

        tm = self.tm
        rebuilt = np.repeat(tm.off_diagonal_[:, None], tm.n_states, axis=1)
        np.fill_diagonal(rebuilt, tm.self_transition_)
        if not np.allclose(rebuilt, tm.transmat_, rtol=0, atol=1e-15) or tm.off_diagonal_.min() < _MIN_FAST_TRANSITION:
            raise ValueError("threshold_model.transmat_ is not diag(u) + r 1^T with r > 0; build it with "
                             "build_threshold_model(skills)")
        self._tm_start = window_start_distribution(tm.startprob_, tm.transmat_, self.config.start)
        self._tm_diag_minus_off = tm.self_transition_ - tm.off_diagonal_
        self._tm_off = tm.off_diagonal_.copy()
        self._tm_ones = np.ones(tm.n_states)
        # Each step multiplies a row's total by >= a_min (its best state has b >= 1 and is
        # entered with >= a_min), so rows may go `period` steps unnormalised while staying
        # above 1e-130 (start >= 1e-30 times a_min**period >= 1e-100); normalising is the
        # costliest broadcast, done once per period.
        self._fast_period = _renormalisation_period(
            min([self.skills[k].transmat_.min() for k in self._fast], default=1.0), window)
        self._tm_period = _renormalisation_period(tm.off_diagonal_.min(), window)
        # Padding entries of the start are 0 by design; only real states matter.
        real = bank.real_states.reshape(bank.n_models, bank.n_states_max)[self._fast_idx]
        self._fast_start_safe = bool(np.all(self._fast_start[real] >= _MIN_SAFE_START))
        self._tm_start_safe = bool(np.all(self._tm_start >= _MIN_SAFE_START))
        self._tm_iid = bool(np.all(tm.transmat_ == tm.transmat_[0, 0]) and np.all(self._tm_start == self._tm_start[0]))
        with np.errstate(divide="ignore"):
            self._fast_log_start = np.log(self._fast_start)
            self._tm_log_start = np.log(self._tm_start)
        self._tm_log_start_0 = float(self._tm_log_start[0])
        self._fast_ll = np.empty(len(self._fast))
        self._b_work = np.empty((len(self._fast), bank.n_states_max))

    def _padded(self, indices: list, log: bool):
        """Transition (n, Nmax, Nmax) and start (n, Nmax) arrays of a group, padded to the bank's Nmax.

        Padding states have zero start probability, so they never carry mass (their tiny
        floored emission only ever multiplies zero); identity rows keep the matrices stochastic.
        """
        n_max = self._emissions.n_states_max
        transmat = np.tile(np.eye(n_max), (len(indices), 1, 1))
        start = np.zeros((len(indices), n_max))
        for row, k in enumerate(indices):
            model = self.skills[k]
            n = model.n_states
            transmat[row, :n, :n] = model.transmat_
            start[row, :n] = window_start_distribution(model.startprob_, model.transmat_, self.config.start)
        if log:
            with np.errstate(divide="ignore"):
                return np.log(transmat), np.log(start)
        return transmat, start

    def reset(self) -> None:
        """Forget all samples (e.g. after a gap in the input stream or a new skill execution)."""
        window = self.config.window
        # Scaled forward rows, one per window start offset (ring indexed by t mod W).
        n_fast = len(self._fast)
        self._alpha = np.repeat(self._fast_start[:, :, None], window, axis=2)      # (K_fast, Nmax, W)
        self._alpha_next = np.empty_like(self._alpha)
        # A row's log-likelihood = log(sum alpha) + row_scale + base: base accumulates the
        # per-model emission shifts since the last renormalisation, row_scale the row's
        # renormalisations and folded shifts, minus the shifts from before the row started.
        self._row_scale = np.zeros((n_fast, window))
        self._base = np.zeros(n_fast)
        self._since_norm = 0
        # Log-space rows of the slow group.
        self._log_alpha = np.repeat(self._slow_log_start[:, None, :], window, axis=1)  # (K_slow, W, Nmax)
        self._tm_alpha = np.repeat(self._tm_start[None, :], window, axis=0)        # (W, N_tm)
        self._tm_alpha_next = np.empty_like(self._tm_alpha)
        self._tm_row_scale = np.zeros(window)
        self._tm_terms = [0.0] * window       # a list: Python's sum of 50 floats beats a numpy call
        self._tm_base = 0.0
        self._tm_since_norm = 0
        self._skill_ll = np.empty(len(self.skills))
        self._t = -1
        self._decider.reset()
        self._last: ScoreResult | None = None
        self.counters["resets"] = self.counters.get("resets", 0) + 1

    # ---------------------------------------------------------------- main loop
    def update(self, sample) -> ScoreResult:
        """Score the window ending with ``sample``.

        Parameters
        ----------
        sample : array-like, shape (n_features,)
            One wrench at the classification rate, raw units.

        Returns
        -------
        ScoreResult
            Samples that cannot be scored are skipped (``accepted=False``, counted in
            ``counters``) and leave the window unchanged: ``skipped_reason="non_finite"`` for
            NaN or inf, ``"out_of_range"`` for a finite wrench so large (|x| ~ 1e150) that a
            model's density of it is 0 in floating point.

        Raises
        ------
        ValueError
            If ``sample`` does not have shape (n_features,).
        """
        x = np.ascontiguousarray(sample, dtype=np.float64)
        if x.shape != (self.n_features,):
            raise ValueError(f"sample must have shape ({self.n_features},), got {x.shape}")
        bank = self._emissions
        log_total = bank.evaluate(x)           # fills bank.log_comp (K, Nmax * Mmax), bank.shift (K,)
        if not math.isfinite(log_total):
            reason = "non_finite" if not np.isfinite(x).all() else "out_of_range"
            self.counters[reason] += 1
            return self._skipped(reason)
        self.counters["accepted"] += 1
        window = self.config.window
        self._t += 1
        t = self._t
        slot = t % window
        oldest = 0 if t < window else (t + 1) % window

        if self._fast:
            self._since_norm += 1
            renormalise = self._since_norm >= self._fast_period
            if renormalise:
                self._since_norm = 0
            fast_forward_step(bank.log_comp, bank.shift, self._fast_idx, bank.n_mix_max, self._fast_transmat,
                              self._fast_start, self._fast_log_start, self._fast_start_safe, self._alpha,
                              self._alpha_next, self._row_scale, self._base, self._b_work, slot, oldest,
                              renormalise, self._fast_ll)
            self._alpha_next, self._alpha = self._alpha, self._alpha_next
        # Per-state log emissions only for the numpy paths (the compiled one works on components).
        state_log = bank.state_log_emissions(bank.log_comp) if (self._slow or not self._tm_iid) else None
        if self._slow:
            self._skill_ll[self._fast_idx] = self._fast_ll
            self._update_slow(state_log[self._slow_idx], slot, oldest)
            skill_ll = self._skill_ll.copy()
        else:
            skill_ll = self._fast_ll.copy()

        if self._tm_iid:
            # Uniform TM with a uniform start: its states are i.i.d. uniform, so the window
            # log-likelihood is a sliding sum of log(mean_j b_j(x_t)) = log(sum over every
            # component of every state) + log(1 / N_TM).
            self._tm_terms[slot] = log_total + self._tm_log_start_0
            tm_ll = sum(self._tm_terms)  # unused slots are 0 until the window fills
        else:
            top = float(bank.shift.max())
            per_state = state_log.ravel()[bank.real_states]
            tm_b = np.exp(np.maximum(per_state - top, _LOG_B_FLOOR))
            tm_ll = self._update_tm(tm_b, top, slot, oldest)

        n_window = min(t + 1, window)
        best = int(skill_ll.argmax())
        best_ll = float(skill_ll[best])
        margin = best_ll - tm_ll
        decision = self._decider.update(margin, n_window, best_ll)
        result = ScoreResult(True, None, t, n_window, n_window == window, self.skill_ids, skill_ll, tm_ll,
                             best, self.skill_ids[best], margin, decision)
        self._last = result
        return result

    def _update_tm(self, tm_b: np.ndarray, tm_shift: float, slot: int, oldest: int) -> float:
        """Scaled forward step of a general TM, tm_b (N_TM,) relative to tm_shift; returns the window log-likelihood."""
        # TM: transitions diag(u) + r 1^T, so alpha @ A = alpha * u + (alpha @ r) 1^T.
        tm_prev = self._tm_alpha
        tm_alpha = np.multiply(tm_prev, self._tm_diag_minus_off * tm_b, out=self._tm_alpha_next)
        tm_alpha += np.multiply.outer(tm_prev @ self._tm_off, tm_b)
        if self._tm_start_safe:
            tm_alpha[slot] = self._tm_start * tm_b
            self._tm_row_scale[slot] = -self._tm_base
        else:
            terms = self._tm_log_start + np.log(tm_b)
            row_shift = terms.max()
            tm_alpha[slot] = np.exp(terms - row_shift)
            self._tm_row_scale[slot] = row_shift - self._tm_base
        self._tm_base += tm_shift
        self._tm_alpha_next, self._tm_alpha = tm_prev, tm_alpha
        self._tm_since_norm += 1
        if self._tm_since_norm >= self._tm_period:
            self._renormalise_tm()
        return float(np.log(tm_alpha[oldest] @ self._tm_ones) + self._tm_row_scale[oldest] + self._tm_base)

    def _renormalise_tm(self) -> None:
        norm = self._tm_alpha @ self._tm_ones                              # (W,)
        self._tm_alpha /= norm[:, None]
        self._tm_row_scale += np.log(norm) + self._tm_base
        self._tm_base = 0.0
        self._tm_since_norm = 0

    def _update_slow(self, lb: np.ndarray, slot: int, oldest: int) -> None:
        """Exact log-space forward step for models with zero transitions, O(W N^2) exps per model.

        ``lb`` (K_slow, Nmax): the slow models' log emissions, padding states -inf.
        """
        # log sum_i exp(la_i + log A_ij), shifted per target state j: no path is ever dropped.
        terms = self._log_alpha[:, :, :, None] + self._slow_log_transmat[:, None, :, :]
        peak = terms.max(axis=2)
        peak = np.where(np.isfinite(peak), peak, 0.0)
        with np.errstate(divide="ignore", under="ignore"):
            log_alpha = np.log(np.exp(terms - peak[:, :, None, :]).sum(axis=2)) + peak + lb[:, None, :]
        log_alpha[:, slot] = self._slow_log_start + lb
        self._log_alpha = log_alpha
        final = log_alpha[:, oldest]
        top = final.max(axis=1)
        top_safe = np.where(np.isfinite(top), top, 0.0)
        with np.errstate(divide="ignore", under="ignore"):
            self._skill_ll[self._slow_idx] = np.log(np.exp(final - top_safe[:, None]).sum(axis=1)) + top_safe

    @property
    def samples_seen(self) -> int:
        """Samples accepted since the last reset."""
        return self._t + 1

    def score_sequence(self, samples: np.ndarray) -> list[ScoreResult]:
        """Feed (n_samples, n_features) samples one by one; one result per sample."""
        samples = np.asarray(samples, dtype=np.float64)
        if samples.ndim != 2 or samples.shape[1] != self.n_features:
            raise ValueError(f"samples must have shape (n_samples, {self.n_features}), got {samples.shape}")
        return [self.update(x) for x in samples]

    def _skipped(self, reason: str) -> ScoreResult:
        last = self._last
        if last is None:
            n_skills = len(self.skills)
            return ScoreResult(False, reason, -1, 0, False, self.skill_ids, np.full(n_skills, np.nan), float("nan"),
                               -1, "", float("nan"), "pending")
        return dataclasses.replace(last, accepted=False, skipped_reason=reason,
                                   skill_logliks=last.skill_logliks.copy())

    # ---------------------------------------------------------------- verification helpers
    def window_start_probabilities(self, skill_index: int | None = None) -> np.ndarray:
        """Start distribution the windows use: of skill ``skill_index``, or of the TM when None."""
        if skill_index is None:
            return self._tm_start.copy()
        model = self.skills[skill_index]
        return window_start_distribution(model.startprob_, model.transmat_, self.config.start)

    def reference_models(self) -> tuple[list, object]:
        """hmmlearn copies (raw units) with the scorer's window start distributions: (skills, TM)."""
        skills = [m.to_hmmlearn("raw", startprob=self.window_start_probabilities(k)) for k, m in enumerate(self.skills)]
        return skills, self.tm.to_hmmlearn(startprob=self._tm_start)


def calibrate_loglik_floor(scorer: OnlineScorer, familiar_sequences: Sequence[np.ndarray], quantile: float = 0.001,
                           slack: float = 2.0) -> float:
    """Suggest ``min_loglik_per_sample`` from familiar (held-out) data.

    Streams each sequence through ``scorer`` (reset before each), collects the best skill's
    log-likelihood per sample on full windows, and returns its ``quantile`` minus ``slack``
    nats per sample.

    Parameters
    ----------
    scorer : OnlineScorer
    familiar_sequences : sequence of ndarray, each (n_samples_i, n_features), >= window samples
    quantile : float in (0, 1)
    slack : float >= 0

    Returns
    -------
    float
    """
    values = []
    for seq in familiar_sequences:
        scorer.reset()
        for result in scorer.score_sequence(seq):
            if result.window_full:
                values.append(float(result.skill_logliks.max()) / result.n_window)
    scorer.reset()
    if not values:
        raise ValueError(f"no sequence is at least window={scorer.config.window} samples long")
    return float(np.quantile(values, quantile)) - slack
