r"""PoWER (Kober and Peters 2008/2011) for multi-dimensional DMP weights, the core of iPoWER/gPoWER.

Update, per DMP dimension d (each with its own basis weighting)::

    theta_d' = theta_d + [sum_j sum_t W_jtd Q_jt]^-1 sum_j sum_t W_jtd eps_jtd Q_jt
    W_jtd    = phi_jt phi_jt^T / (phi_jt^T Sigma_d phi_jt)

over the ``n_best`` rollouts j of the pool with the highest return (importance sampling:
the pool holds every rollout added so far), with eps_jtd = theta_jtd - theta_d measured from the
*current* mean, phi_jt the normalised basis activations at step t and Sigma_d = diag(sigma_d^2).
Variance adaptation (Kober's code): sigma_dl^2 = sum_j J_j <eps_jtdl^2>_t / sum_j J_j over the
``n_best_variance`` best rollouts, eps from the mean before the update, clamped to
[0.1, 10] sigma0^2 (``variance_clamp``).

Choices where the sources are silent or differ:

- **Time indexing.** A rollout of n samples (k = 0 .. n-1) has n - 1 actions; action k (weights
  theta + eps_k, basis phi_k) moves sample k to k + 1, so it is credited with the rewards it can
  influence: Q_k = sum_{j > k} r_j (the paper's Algorithm 2 pairs a_t with r_{t+1}). r_0, the
  start, is the same for every rollout and enters no Q.
- **Scale of Q** (``q_normalisation``). Kober's code divides the reward to go by the episode
  length. iPoWER shortens episodes, so this must not change the scale: ``"mean"`` (default)
  divides by the number of actions n - 1, so the return J = Q_0 is the mean reward per step, in
  (0, 1] for the eq. 7-9 rewards, whatever the length (Table 2's expected returns, 0.62-0.96, are
  on this scale). ``"hold"`` instead pads an episode that stopped early to a fixed horizon H
  (the caller's; iPoWER passes the skill's initial length T_0) with its last reward (the robot
  stays at the target) and divides by H - 1, so stopping early with a good reward is worth more
  than a slow approach (config/learning.yaml uses it; the class default stays "mean").
- **Exploration** (``exploration``): ``"per_step"`` draws eps_t for every step (the paper's
  Algorithm 2, [eps_t]_ij ~ N(0, sigma_ij^2)); ``"per_rollout"`` (default) keeps one eps for the
  whole rollout (Kober's original). Default per rollout because white per-step noise on the
  forcing weights is largely averaged out by the DMP's second-order dynamics and by the
  overlapping bases, so returns barely tell rollouts apart: on the linear toy of
  tests/unit/test_power.py, 40 iterations of 10 rollouts reach a noise-free return of ~0.99
  per rollout against ~0.75-0.86 per step (from 0.23). The per-step variance estimate also
  includes the offset of older rollouts from the mean, so sigma tends to grow toward the clamp.
- **Matrix or diagonal** (``update``): ``"full"`` solves the L x L system above (minimum-norm
  least squares, so weights whose basis functions were never active in the best rollouts, e.g.
  late ones in episodes stopped early, are left unchanged rather than blown up); ``"diagonal"``
  keeps only the diagonal of W_t, as in Kober's published Matlab code.
- **Pool size.** Returns are fixed once computed and only the best ``max(n_best,
  n_best_variance)`` rollouts are ever used, so the pool keeps just those: lossless (the same
  updates as keeping all) and bounded in memory. Ties in return are broken by insertion order
  (older first), so the result never depends on sorting details.
- Rewards must be finite and >= 0 (0 is the paper's "failed" rollout); the eq. 7-9 rewards of
  :mod:`peghole_learner.rewards` are strictly positive. All randomness comes from a
  ``numpy.random.Generator`` passed in; the state round-trips bit-exactly through
  :meth:`PoWER.state` / :meth:`PoWER.from_state` (JSON + arrays).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "EXPLORATION_MODES",
    "Q_NORMALISATIONS",
    "UPDATE_FORMS",
    "PoWERConfig",
    "PoolEntry",
    "PoWER",
    "reward_to_go",
]

EXPLORATION_MODES = ("per_step", "per_rollout")
Q_NORMALISATIONS = ("mean", "hold")
UPDATE_FORMS = ("full", "diagonal")


@dataclass(frozen=True)
class PoWERConfig:
    """Settings of the PoWER update (config/learning.yaml, section ``power``).

    Attributes
    ----------
    n_best : int
        Rollouts of the pool used in the weight update (importance sampling; the paper's 10).
    n_best_variance : int
        Rollouts used in the variance update (Kober's code uses more, 100, to slow the decay).
    exploration : {"per_step", "per_rollout"}
    update : {"full", "diagonal"}
    q_normalisation : {"mean", "hold"}
    adapt_variance : bool
    variance_min_rollouts : int
        The variance is adapted only once the pool holds at least this many rollouts (1: from
        the first update on, as Kober's code). Why: gPoWER keeps only rollouts that beat the best
        reward so far (Algorithm 3 line 10), so its pool stays at 1-6 rollouts, and the variance
        measured from so few collapses: in the gPoWER runs of ``reproduce all --seeds 5``, sigma
        was down to 0.32-0.47 sigma0 by iteration 10 (the clamp's floor is 0.32). Keeping
        sigma0 there (10) did not make gPoWER find the triangle's or the star's hole, though: on
        Table 3's ten "from initial rect" runs, 13 of 40 final trials succeeded against 12 of
        40, and the four runs in which no rollout reached the target still had none.
    variance_clamp : (float, float)
        Lower and upper bound on sigma^2 as multiples of sigma0^2.
    rcond : float
        Relative cut-off of small singular values in the full update.
    """

    n_best: int = 10
    n_best_variance: int = 10
    exploration: str = "per_rollout"
    update: str = "full"
    q_normalisation: str = "mean"
    adapt_variance: bool = True
    variance_min_rollouts: int = 1
    variance_clamp: tuple = (0.1, 10.0)
    rcond: float = 1e-10

    def __post_init__(self):
        for name in ("n_best", "n_best_variance", "variance_min_rollouts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.variance_min_rollouts > self.pool_capacity:
            raise ValueError(f"variance_min_rollouts must be at most the pool's capacity max(n_best, n_best_variance) = "
                             f"{self.pool_capacity}, got {self.variance_min_rollouts}")
        if self.exploration not in EXPLORATION_MODES:
            raise ValueError(f"exploration must be one of {EXPLORATION_MODES}, got {self.exploration!r}")
        if self.update not in UPDATE_FORMS:
            raise ValueError(f"update must be one of {UPDATE_FORMS}, got {self.update!r}")
        if self.q_normalisation not in Q_NORMALISATIONS:
            raise ValueError(f"q_normalisation must be one of {Q_NORMALISATIONS}, got {self.q_normalisation!r}")
        clamp = tuple(float(v) for v in self.variance_clamp)
        if len(clamp) != 2 or not 0.0 < clamp[0] <= clamp[1] or not np.isfinite(clamp[1]):
            raise ValueError(f"variance_clamp must be (low, high) with 0 < low <= high, got {self.variance_clamp!r}")
        object.__setattr__(self, "variance_clamp", clamp)
        object.__setattr__(self, "n_best", int(self.n_best))
        object.__setattr__(self, "n_best_variance", int(self.n_best_variance))
        object.__setattr__(self, "variance_min_rollouts", int(self.variance_min_rollouts))
        object.__setattr__(self, "adapt_variance", bool(self.adapt_variance))
        object.__setattr__(self, "rcond", float(self.rcond))

    @classmethod
    def from_mapping(cls, section: Mapping | None) -> "PoWERConfig":
        """From a mapping such as the ``power`` section of config/learning.yaml (unknown keys fail)."""
        section = dict(section or {})
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(section) - known)
        if unknown:
            raise ValueError(f"unknown PoWER settings: {unknown}; known: {sorted(known)}")
        if "variance_clamp" in section:
            section["variance_clamp"] = tuple(section["variance_clamp"])
        return cls(**section)

    def to_dict(self) -> dict:
        doc = asdict(self)
        doc["variance_clamp"] = list(self.variance_clamp)
        return doc

    @property
    def pool_capacity(self) -> int:
        return max(self.n_best, self.n_best_variance)


def reward_to_go(rewards, normalisation: str = "mean", horizon: int | None = None) -> np.ndarray:
    """Normalised reward to go of the actions of one rollout.

    Parameters
    ----------
    rewards : array-like, shape (n,)
        r_k at samples k = 0 .. n-1 (n >= 2); finite, >= 0.
    normalisation : {"mean", "hold"}
        See the module docstring.
    horizon : int, optional
        H >= n for ``"hold"`` (default n, i.e. no padding).

    Returns
    -------
    q : ndarray, shape (n - 1,)
        Q_k for actions k = 0 .. n-2; q[0] is the return J.
    """
    r = np.asarray(rewards, dtype=float)
    if r.ndim != 1 or r.shape[0] < 2:
        raise ValueError(f"rewards must have shape (n,) with n >= 2 samples, got {r.shape}")
    if not np.all(np.isfinite(r)) or np.any(r < 0.0):
        raise ValueError("rewards must be finite and >= 0 (PoWER weights rollouts by their returns)")
    n = r.shape[0]
    # Q_k = sum_{j > k} r_j: reversed cumulative sum of r_1 .. r_{n-1}.
    tail = np.cumsum(r[:0:-1])[::-1]
    if normalisation == "mean":
        return tail / (n - 1)
    if normalisation == "hold":
        h = n if horizon is None else int(horizon)
        if h < n:
            raise ValueError(f"horizon ({h}) must be >= the number of samples ({n})")
        return (tail + (h - n) * r[-1]) / (h - 1)
    raise ValueError(f"normalisation must be one of {Q_NORMALISATIONS}, got {normalisation!r}")


@dataclass
class PoolEntry:
    """One rollout kept for importance sampling.

    Attributes
    ----------
    parameters : ndarray, shape (m, n_dims, n_weights) or (n_dims, n_weights)
        Absolute weights theta + eps used by each action (per step) or by the whole rollout.
    activations : ndarray, shape (m, n_weights)
        phi_k of the m = n - 1 actions.
    q : ndarray, shape (m,)
        Normalised reward to go.
    index : int
        Insertion counter (tie-break: older first).
    length : int
        A length attached by the caller (iPoWER: the stop step T~; default n).
    """

    parameters: np.ndarray
    activations: np.ndarray
    q: np.ndarray
    index: int
    length: int

    @property
    def return_(self) -> float:
        """J = Q_0."""
        return float(self.q[0])


def _as_variance(sigma0, n_dims: int, n_weights: int) -> np.ndarray:
    sigma = np.asarray(sigma0, dtype=float)
    try:
        sigma = np.broadcast_to(sigma, (n_dims, n_weights))
    except ValueError:
        raise ValueError(
            f"sigma0 must be a scalar or broadcast to (n_dims, n_weights) = ({n_dims}, {n_weights}), "
            f"got shape {sigma.shape}") from None
    if not np.all(np.isfinite(sigma)) or np.any(sigma <= 0.0):
        raise ValueError("sigma0 must be finite and > 0")
    return np.array(sigma**2)


class PoWER:
    """PoWER with a pool of past rollouts, for weights of shape (n_dims, n_weights).

    Parameters
    ----------
    weights : array-like, shape (n_dims, n_weights)
        Initial mean theta (the DMP's ``weights_``).
    sigma0 : float or array-like broadcastable to (n_dims, n_weights)
        Initial exploration standard deviation.
    config : PoWERConfig, optional

    Attributes
    ----------
    weights_ : ndarray, shape (n_dims, n_weights)
        Current mean theta.
    variance_ : ndarray, shape (n_dims, n_weights)
        Current exploration variance sigma^2 (diagonal Sigma per dimension).
    variance0 : ndarray, shape (n_dims, n_weights)
        sigma0^2, the reference of the clamp.
    pool_ : list of PoolEntry
        The best rollouts so far, best first.
    n_rollouts_ : int
        Rollouts added so far (kept or not).
    n_updates_ : int
    """

    def __init__(self, weights, sigma0, config: PoWERConfig | None = None):
        w = np.asarray(weights, dtype=float)
        if w.ndim != 2 or w.shape[1] < 1:
            raise ValueError(f"weights must have shape (n_dims, n_weights), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError("weights contain non-finite values (NaN or inf)")
        self.config = config or PoWERConfig()
        self.weights_ = w.copy()
        self.variance0 = _as_variance(sigma0, *w.shape)
        self.variance_ = self.variance0.copy()
        self.pool_: list[PoolEntry] = []
        self.n_rollouts_ = 0
        self.n_updates_ = 0

    @property
    def n_dims(self) -> int:
        return int(self.weights_.shape[0])

    @property
    def n_weights(self) -> int:
        return int(self.weights_.shape[1])

    @property
    def sigma_(self) -> np.ndarray:
        """Current exploration standard deviation, shape (n_dims, n_weights)."""
        return np.sqrt(self.variance_)

    # ------------------------------------------------------------------ sampling
    def sample_exploration(self, rng: np.random.Generator, n_steps: int) -> np.ndarray:
        """Draw eps ~ N(0, sigma^2) for one rollout.

        Parameters
        ----------
        rng : numpy.random.Generator
        n_steps : int
            T of the rollout (used in the per-step mode).

        Returns
        -------
        eps : ndarray, shape (n_steps, n_dims, n_weights) (per step) or (n_dims, n_weights)
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        shape = (self.n_dims, self.n_weights)
        if self.config.exploration == "per_step":
            shape = (int(n_steps),) + shape
        return rng.standard_normal(shape) * self.sigma_

    # ------------------------------------------------------------------ pool
    def add_rollout(self, exploration, activations, rewards, *, horizon: int | None = None,
                    length: int | None = None) -> PoolEntry:
        """Add a rollout run with weights ``weights_ + exploration``.

        Must be called before :meth:`update` changes ``weights_`` (eps is stored as absolute
        parameters, so later updates measure it from the new mean).

        Parameters
        ----------
        exploration : array-like, shape (T, n_dims, n_weights) with T >= n - 1, or (n_dims, n_weights)
            eps as sampled (per step rows beyond the executed actions are ignored).
        activations : array-like, shape (n, n_weights)
            phi_k at every sample; row n-1 (no action follows) is ignored.
        rewards : array-like, shape (n,)
            r_k at every sample.
        horizon : int, optional
            H for ``q_normalisation="hold"`` (the planned length).
        length : int, optional
            Stored with the entry (iPoWER's T~); default n.

        Returns
        -------
        entry : PoolEntry
        """
        r = np.asarray(rewards, dtype=float)
        phi = np.asarray(activations, dtype=float)
        if r.ndim != 1 or r.shape[0] < 2:
            raise ValueError(f"rewards must have shape (n,) with n >= 2, got {r.shape}")
        n = r.shape[0]
        if phi.shape != (n, self.n_weights):
            raise ValueError(f"activations must have shape (n, n_weights) = ({n}, {self.n_weights}), got {phi.shape}")
        if not np.all(np.isfinite(phi)):
            raise ValueError("activations contain non-finite values")
        eps = np.asarray(exploration, dtype=float)
        per_rollout_shape = (self.n_dims, self.n_weights)
        if self.config.exploration == "per_step":
            if eps.ndim != 3 or eps.shape[1:] != per_rollout_shape or eps.shape[0] < n - 1:
                raise ValueError(
                    f"per-step exploration must have shape (T >= {n - 1}, n_dims, n_weights) = "
                    f"(T, {self.n_dims}, {self.n_weights}), got {eps.shape}")
            parameters = self.weights_ + eps[: n - 1]
        else:
            if eps.shape != per_rollout_shape:
                raise ValueError(f"per-rollout exploration must have shape (n_dims, n_weights) = "
                                 f"{per_rollout_shape}, got {eps.shape}")
            parameters = self.weights_ + eps
        if not np.all(np.isfinite(parameters)):
            raise ValueError("exploration contains non-finite values")
        q = reward_to_go(r, self.config.q_normalisation, horizon)
        entry = PoolEntry(parameters=parameters, activations=phi[: n - 1].copy(), q=q,
                          index=self.n_rollouts_, length=int(n if length is None else length))
        self.n_rollouts_ += 1
        self.pool_.append(entry)
        self._prune()
        return entry

    def _prune(self) -> None:
        self.pool_.sort(key=lambda e: (-e.return_, e.index))
        del self.pool_[self.config.pool_capacity:]

    def best(self, n: int | None = None) -> list[PoolEntry]:
        """The n best entries by return (default ``n_best``), best first."""
        return self.pool_[: self.config.n_best if n is None else n]

    # ------------------------------------------------------------------ update
    def _relative(self, entry: PoolEntry) -> np.ndarray:
        return entry.parameters - self.weights_

    def update(self) -> dict:
        """One PoWER update of ``weights_`` (and ``variance_``) from the best rollouts.

        Returns
        -------
        info : dict
            ``n_used`` (rollouts in the weight update), ``delta_norm`` (Frobenius norm of the
            change), ``best_return``, ``skipped`` (True when the pool is empty or all Q are 0).
        """
        best = self.best()
        if not best or all(float(e.q.sum()) == 0.0 for e in best):
            return {"n_used": len(best), "delta_norm": 0.0, "skipped": True,
                    "best_return": best[0].return_ if best else float("nan")}
        D, L = self.n_dims, self.n_weights
        full = self.config.update == "full"
        lhs = np.zeros((D, L, L)) if full else np.zeros((D, L))
        rhs = np.zeros((D, L))
        for entry in best:
            phi, q = entry.activations, entry.q
            eps = self._relative(entry)
            # phi^T Sigma_d phi for every step and dimension: (m, D). With normalised phi (rows
            # sum to 1) this is >= min(sigma^2) / L > 0; a caller's all-zero row gets weight 0.
            denom = (phi**2) @ self.variance_.T
            c = np.divide(q[:, None], denom, out=np.zeros_like(denom), where=denom > 0.0)  # (m, D)
            if eps.ndim == 3:
                proj = np.einsum("kl,kdl->kd", phi, eps)  # phi_k . eps_kd
            else:
                proj = phi @ eps.T
            if full:
                lhs += np.einsum("kd,kl,km->dlm", c, phi, phi)
                rhs += np.einsum("kd,kl->dl", c * proj, phi)
            else:
                lhs += c.T @ (phi**2)
                if eps.ndim == 3:
                    rhs += np.einsum("kd,kl,kdl->dl", c, phi**2, eps)
                else:
                    rhs += (c.T @ (phi**2)) * eps
        delta = np.zeros((D, L))
        for d in range(D):
            if full:
                delta[d] = np.linalg.lstsq(lhs[d], rhs[d], rcond=self.config.rcond)[0]
            else:
                active = lhs[d] > 0.0
                delta[d, active] = rhs[d, active] / lhs[d, active]
        if self.config.adapt_variance and len(self.pool_) >= self.config.variance_min_rollouts:
            self._update_variance()  # measured from the mean before the update (Kober's code)
        self.weights_ = self.weights_ + delta
        self.n_updates_ += 1
        return {"n_used": len(best), "delta_norm": float(np.linalg.norm(delta)), "skipped": False,
                "best_return": best[0].return_}

    def _update_variance(self) -> None:
        entries = self.best(self.config.n_best_variance)
        returns = np.array([e.return_ for e in entries])
        total = float(returns.sum())
        if total <= 0.0:
            return
        numerator = np.zeros_like(self.variance_)
        for entry, ret in zip(entries, returns):
            eps = self._relative(entry)
            squared = np.mean(eps**2, axis=0) if eps.ndim == 3 else eps**2
            numerator += ret * squared
        low, high = self.config.variance_clamp
        self.variance_ = np.clip(numerator / total, low * self.variance0, high * self.variance0)

    # ------------------------------------------------------------------ state
    def state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """Serialisable state: (JSON-ready dict, dict of arrays for ``np.savez``).

        Floats in the dict are Python floats (``json`` writes them with round-trip precision);
        every array goes to the second dict, so the round trip is bit-exact.
        """
        meta = {
            "format": "peghole_learner.PoWER", "version": 1, "config": self.config.to_dict(),
            "n_rollouts": self.n_rollouts_, "n_updates": self.n_updates_,
            "pool": [{"index": e.index, "length": e.length} for e in self.pool_],
        }
        arrays = {"weights": self.weights_, "variance": self.variance_, "variance0": self.variance0}
        for i, e in enumerate(self.pool_):
            arrays[f"pool{i}_parameters"] = e.parameters
            arrays[f"pool{i}_activations"] = e.activations
            arrays[f"pool{i}_q"] = e.q
        return meta, arrays

    @classmethod
    def from_state(cls, meta: Mapping, arrays: Mapping[str, np.ndarray]) -> "PoWER":
        """Rebuild from :meth:`state` output (e.g. after JSON and npz round trips)."""
        if meta.get("format") != "peghole_learner.PoWER":
            raise ValueError(f"not a PoWER state (format={meta.get('format')!r})")
        try:
            obj = cls(np.array(arrays["weights"]), 1.0, PoWERConfig.from_mapping(meta["config"]))
            obj.variance0 = np.array(arrays["variance0"], dtype=float)
            obj.variance_ = np.array(arrays["variance"], dtype=float)
            obj.n_rollouts_ = int(meta["n_rollouts"])
            obj.n_updates_ = int(meta["n_updates"])
            obj.pool_ = [
                PoolEntry(parameters=np.array(arrays[f"pool{i}_parameters"], dtype=float),
                          activations=np.array(arrays[f"pool{i}_activations"], dtype=float),
                          q=np.array(arrays[f"pool{i}_q"], dtype=float),
                          index=int(p["index"]), length=int(p["length"]))
                for i, p in enumerate(meta["pool"])
            ]
        except KeyError as exc:
            raise ValueError(f"PoWER state is missing {exc}") from exc
        shape = obj.weights_.shape
        if obj.variance_.shape != shape or obj.variance0.shape != shape:
            raise ValueError(f"PoWER state: variance shapes {obj.variance_.shape}, {obj.variance0.shape} "
                             f"do not match weights {shape}")
        return obj

