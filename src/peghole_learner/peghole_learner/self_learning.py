r"""Self-learning: iPoWER (Algorithm 2), gPoWER (Algorithm 3) and Algorithm 1's decision.

Pure library code: an episode is whatever a :data:`RolloutFn` does with a :class:`RolloutRequest`
(the MuJoCo runner or the real robot plug in there) and it answers with a
:class:`RolloutOutcome`. Rollouts of one iteration go through a ``map_fn(fn, requests) -> list``
(default serial); every random draw is made before the map from a generator seeded by
(run seed, stage, iteration, rollout index), so a process pool, any order, or a resumed run gives
bit-identical results.

Definitions the paper leaves open, as chosen here (state them with any reported number):

- **Iteration** k: evaluate Theta_k once without exploration (the "expected return" of Table 2;
  only every ``evaluate_every`` iterations, and always at k = 0), run K = ``rollouts_per_iteration`` exploration rollouts of Theta_k, add the collected ones to the
  PoWER pool, one PoWER update (:mod:`peghole_learner.power`), update T (and X^g for gPoWER). The
  metrics of iteration k describe Theta_k, so iteration 0 is the initial skill (Table 2's row 1).
- **Expected return** J: mean reward per action step of the noise-free rollout (the PoWER Q
  normalisation, in (0, 1] for the eq. 7-9 rewards), and its executed steps.
- **Converged** ("Theta_{k+1} ~ Theta_k"): for ``patience`` consecutive iterations the relative
  change of the weights ||Omega_{k+1} - Omega_k||_F / ||Omega_k||_F <= ``weight_tolerance``,
  |T_{k+1} - T_k| <= ``length_tolerance`` and (gPoWER) ||X^g_{k+1} - X^g_k||_inf <=
  ``target_tolerance``. An iteration that collected no rollout counts like any other (its
  update reuses the same pool, so Theta hardly moves: for gPoWER, whose r_max ratchet collects
  ever more rarely, "no rollout beat r_max for ``patience`` iterations" is how Theta_{k+1} =
  Theta_k comes about), but only once the run has collected a rollout at all: a run that never
  collected one has not left its start, which is not convergence. The HMM lambda is not part
  of the test: it is retrained once after convergence (:meth:`SelfLearner.finish`) from the
  reactions of rollouts of the final policy
  (Algorithm 2 line 15 re-estimates it from motions of Omega_{k+1} + eps), through a callback.
  Otherwise the run stops after ``max_iterations`` (the paper: 300) unconverged.
- **iPoWER stop signal**: the runner stops a rollout when it reaches the target within
  ``stop_tolerance`` (the paper: X^g +- 0.001) and reports ``reached_target``; T~ is its number of
  samples. Rollouts that did not reach the target are discarded (Algorithm 2 line 9;
  ``failure_policy="keep"`` keeps them with T~ = n). T_{k+1} = T~ (Algorithm 2 line 16): with
  ``length_update="iteration"`` the return-weighted mean T~ of this iteration's collected
  rollouts (with K = 1, the paper's T~ itself; T stays when none was collected); with
  ``"pool"`` the return-weighted mean over the rollouts PoWER uses (the best ``n_best`` of all
  iterations: a slower, smoothed shortening, anchored by the old long rollouts of the pool);
  with ``"guarded"`` (ours) as "iteration", but a rollout's T~ is taken only if its return is
  among the ``n_best`` of all iterations that PoWER's update used: a shorter rollout that pays
  less than those does not shorten T (as printed, T~ is taken whatever the rollout earned, and
  T runs on past the point where shortening costs return: ``peghole reproduce landscape``).
  Never above T_k (iPoWER only shortens) nor below ``min_length``; with ``length_recovery`` > 0
  an iteration whose rollouts all missed the target lengthens T by that many samples instead
  (up to T_0: ours, against the ratchet described there). With ``length_exploration`` > 0
  (ours, off by default) the exploration rollouts also vary T_k by up to that fraction and the
  same weighted mean may lengthen T, up to T_0: for a skill whose goal is reached only at its
  horizon, where T~ = T and the stop signal alone never moves T.
- **Returns with** ``q_normalisation="hold"``: iPoWER pads every rollout to the initial length
  T_0 with its last reward (the robot holds at the target), one horizon for the whole run, so
  that a rollout reaching the target earlier is worth more; ``"mean"`` (mean reward per executed
  step) is indifferent to speed when the reward along the way does not depend on it. With
  ``target_hold="measured"`` the runner really holds the target to T_0 samples after the stop
  signal and the last (held) sample's reward is the mean of what was measured meanwhile, so the
  padding repeats a measured reward instead of the transient one at the moment of the stop.
- **gPoWER**: r_max starts as r(T_0), the last reward of the initial noise-free rollout. Each
  exploration rollout runs T_k + eps_T samples, eps_T uniform integer in [1, max(1, T_k // 4)];
  one whose best per-step reward (after the start sample) is >= r_max *as it was at the start of
  the iteration* is collected, truncated at its argmax step t* (the threshold is per iteration, not
  updated rollout by rollout, so the result does not depend on rollout order). The best of them
  sets r_max, T_{k+1} = t* + 1 samples and X^g_{k+1} = X(t*). The length is capped at
  ``max_length_factor`` T_0.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from peghole_learner.power import PoWER, PoWERConfig, reward_to_go

__all__ = [
    "DEFAULT_LEARNING_YAML",
    "RolloutRequest",
    "RolloutOutcome",
    "RolloutFn",
    "serial_map",
    "LearnerConfig",
    "IterationMetrics",
    "SelfLearner",
    "IPoWER",
    "GPoWER",
    "Decision",
    "decide",
    "make_learner",
    "learned_skill",
    "SelfLearningResult",
    "algorithm1",
    "load_learning_config",
]

DEFAULT_LEARNING_YAML = Path(__file__).resolve().parents[3] / "config" / "learning.yaml"
CHECKPOINT_FORMAT = "peghole_learner.self_learning"
CHECKPOINT_VERSION = 1

# Stages of the seed derivation: learning iterations and the final (HMM retraining) rollouts.
_STAGE_LEARN, _STAGE_FINAL = 0, 1
#: iPoWER's T updates (:attr:`LearnerConfig.length_update`, module docstring).
LENGTH_UPDATES = ("iteration", "pool", "guarded")
# Streams: exploration noise (drawn here) and the runner's own seed.
_STREAM_NOISE, _STREAM_RUNNER = 0, 1


# ============================================================================ episode interface
@dataclass(frozen=True)
class RolloutRequest:
    """What one episode must execute.

    Attributes
    ----------
    weights : ndarray, shape (n_dims, n_weights)
        Omega_k, the policy mean (the DMP's ``weights_`` layout).
    exploration : ndarray or None
        eps added to ``weights``: shape (length, n_dims, n_weights) (per step, eps[k] drives
        sample k -> k + 1, as ``DMP.rollout(exploration=...)`` takes it), (n_dims, n_weights)
        (per rollout), or None for the noise-free evaluation.
    length : int
        T, samples to run (DMP ``n_steps``).
    target : ndarray, shape (n_dims,)
        X^g, the DMP goal.
    seed : int
        For the runner's own randomness (sensor noise, perturbed start); derived from the run
        seed, so the same request always carries the same seed.
    stop_at_target : bool
        True (iPoWER): stop as soon as |X^g - X| <= ``stop_tolerance``; False (gPoWER): run all
        ``length`` samples.
    stop_tolerance : float
        The stop margin (state units).
    iteration, index : int
        Where the request comes from (index 0 is the noise-free evaluation).
    hold_until : int
        With ``stop_at_target``: after an early stop, hold the target until this many samples
        have run and reward the held sample with what is measured meanwhile (0: no hold; see
        :attr:`LearnerConfig.target_hold`).
    partner : tuple or None
        ``(weights, target, length)`` of the fixed partner skill (the search that stages an
        insertion, the insertion that verifies a search) instead of the library's: a pair of
        policies neither of which is in the library yet, as Figures 10/11 try a generalised
        search with a generalised insertion. None (the learner's requests): the library's.
    """

    weights: np.ndarray
    exploration: np.ndarray | None
    length: int
    target: np.ndarray
    seed: int
    stop_at_target: bool
    stop_tolerance: float
    iteration: int
    index: int
    hold_until: int = 0
    partner: tuple | None = None


@dataclass(frozen=True)
class RolloutOutcome:
    """What an episode returns.

    Attributes
    ----------
    rewards : ndarray, shape (n,)
        r_k at samples k = 0 .. n-1 (n >= 2 executed samples, n <= request length); finite, >= 0
        (the eq. 7-9 rewards are > 0).
    activations : ndarray, shape (n, n_weights)
        Normalised DMP basis activations phi_k at each sample (``Rollout.activations``).
    states : ndarray, shape (n, n_dims)
        DMP state X(t_k) visited (gPoWER takes its new target from here: the paper's "robot
        configuration" at T~). The cell's runners give the hole search's set-point and the
        insertion's measured state (:func:`peghole_learner.rollouts.skill_outcome`).
    reached_target : bool
        The stop signal fired (target reached) or, for runners with a task check, success.
    reactions : ndarray, shape (n, 6) or None
        Measured wrench {fx, fy, fz, mx, my, mz} per sample, for retraining the HMM.
    info : dict
        Free-form diagnostics (not used by the learner, not checkpointed).
    """

    rewards: np.ndarray
    activations: np.ndarray
    states: np.ndarray
    reached_target: bool
    reactions: np.ndarray | None = None
    info: dict = field(default_factory=dict, compare=False)

    @property
    def n_steps(self) -> int:
        """n, the executed samples (T~ of a rollout stopped early)."""
        return int(np.shape(self.rewards)[0])

    def validated(self, request: RolloutRequest, n_weights: int) -> "RolloutOutcome":
        """Check shapes and values against the request; raise ValueError naming what is wrong."""
        where = f"rollout (iteration {request.iteration}, index {request.index})"
        rewards = np.asarray(self.rewards, dtype=float)
        if rewards.ndim != 1 or not 2 <= rewards.shape[0] <= request.length:
            raise ValueError(f"{where}: rewards must have shape (n,) with 2 <= n <= length={request.length}, "
                             f"got {rewards.shape}")
        n = rewards.shape[0]
        if not np.all(np.isfinite(rewards)) or np.any(rewards < 0.0):
            raise ValueError(f"{where}: rewards must be finite and >= 0")
        n_dims = request.target.shape[0]
        expected = {"activations": (n, n_weights), "states": (n, n_dims)}
        arrays = {}
        for name, shape in expected.items():
            arrays[name] = np.asarray(getattr(self, name), dtype=float)
            if arrays[name].shape != shape:
                raise ValueError(f"{where}: {name} must have shape {shape}, got {arrays[name].shape}")
            if not np.all(np.isfinite(arrays[name])):
                raise ValueError(f"{where}: {name} contains non-finite values")
        reactions = None
        if self.reactions is not None:
            reactions = np.asarray(self.reactions, dtype=float)
            if reactions.shape != (n, 6):
                raise ValueError(f"{where}: reactions must have shape (n, 6) = ({n}, 6), got {reactions.shape}")
        return RolloutOutcome(rewards=rewards, activations=arrays["activations"], states=arrays["states"],
                              reached_target=bool(self.reached_target), reactions=reactions, info=self.info)


class RolloutFn(Protocol):
    """An episode runner: ``outcome = rollout_fn(request)``. Must be a pure function of the
    request (including its seed) for runs to be reproducible; picklable for a process pool."""

    def __call__(self, request: RolloutRequest) -> RolloutOutcome: ...


MapFn = Callable[[Callable, list], Sequence]


def serial_map(fn: Callable, items: list) -> list:
    """The default map: ``[fn(x) for x in items]``."""
    return [fn(item) for item in items]


# ============================================================================ configuration
def load_learning_config(path: str | os.PathLike | None = None) -> dict:
    """Read config/learning.yaml (or ``path``) as a dict with sections rewards, power, self_learning."""
    import yaml

    path = Path(path or DEFAULT_LEARNING_YAML)
    doc = yaml.safe_load(path.read_text()) or {}
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a mapping at the top level")
    return doc


@dataclass(frozen=True)
class LearnerConfig:
    """Settings of iPoWER/gPoWER (config/learning.yaml, sections ``self_learning`` and ``power``).

    Attributes
    ----------
    rollouts_per_iteration : int
        K exploration rollouts per iteration (plus one noise-free evaluation).
    max_iterations : int
    sigma0 : float
        Initial exploration standard deviation.
    sigma0_scale : {"weights_rms", "absolute"}
        "weights_rms": sigma0 times the RMS of each dimension's initial weights (the weights of
        eq. 3 are in units of the amplitude and differ per axis); "absolute": sigma0 as is.
    weight_tolerance, length_tolerance, target_tolerance, patience
        The convergence test (module docstring).
    stop_tolerance : float
        iPoWER's stop margin, passed to the runner.
    failure_policy : {"discard", "keep"}
        iPoWER: what to do with rollouts that did not reach the target.
    min_length : int
        Lower bound on T.
    length_recovery : int
        iPoWER: samples T grows back (never above T_0) after an iteration in which every
        exploration rollout missed the target. 0: the paper's rule, T only shortens. Why: a
        rollout is collected, and proposes its stop step as the next T, only if it reached the
        target; the failures that a too-short T causes are discarded and never push back, so T
        ratchets down one stop step per iteration until most rollouts fail (measured,
        ``reproduce table2`` 60 iterations, hole search seed 0: T 61 -> 11, J 0.54 -> 0.11,
        successes 4/4 -> 1/4).
    max_length_factor : float
        Upper bound on T as a multiple of the initial length (gPoWER grows T).
    length_exploration : float
        iPoWER: each exploration rollout runs T_k + u samples, u a uniform integer in [-m, m],
        m = max(1, round(``length_exploration`` T_k)), clipped to [``min_length``, T_0]; the T
        update (``length_update``: the return-weighted T~ of the iteration's or the pool's
        rollouts) may then also lengthen T, up to T_0: PoWER's return-weighted average applied
        to the length. 0 (the default): Algorithm 2 as printed, T changes only through the stop
        signal. Why: a skill whose goal is reached only at its horizon (the insertion: the peg
        arrives at depth at T or in the overrun after it) has T~ = T whatever T is, so the stop
        signal never shortens it, although a shorter T can pay (``peghole reproduce
        landscape``: the insertions' return 0.570 at T_0, 0.716 at T_0 / 3).
    evaluate_every : int
        The noise-free evaluation rollout runs at iterations k = 0, n, 2n ... (1: every
        iteration). Skipping it halves the cost of K = 1 iterations; the metrics of the others
        have no expected return.
    length_update : {"iteration", "pool", "guarded"}
        iPoWER's T_{k+1} (module docstring).
    hmm_rollouts : int
        Exploration rollouts of the learned policy (plus the noise-free one) whose reactions
        retrain the HMM in :meth:`SelfLearner.finish`; 0: ``rollouts_per_iteration``.
    min_successes_to_commit : int
        :func:`algorithm1` puts the learned skill into the library only if at least this many of
        the run's rollouts reached the target (:func:`rollouts_that_reached`); else the library is
        left as it was and the result says why. 0: always commit (Algorithm 1 as printed, which
        would add a gPoWER "skill" that never once found the hole).
    target_hold : {"padded", "measured"}
        iPoWER with ``q_normalisation: hold``: a rollout that stops at the target early is held
        to T_0 by padding with its last reward ("padded"), or the runner holds the target that
        many more samples and the held sample's reward is the mean of what the sensor reads
        meanwhile ("measured"; the in-process runner only, :attr:`RolloutRequest.hold_until`):
        a search stopped early has not settled, and its last reward is a transient.
    power : PoWERConfig
    """

    rollouts_per_iteration: int = 10
    max_iterations: int = 300
    sigma0: float = 0.05
    sigma0_scale: str = "weights_rms"
    weight_tolerance: float = 1e-3
    length_tolerance: int = 0
    target_tolerance: float = 1e-3
    patience: int = 5
    stop_tolerance: float = 1e-3
    failure_policy: str = "discard"
    min_length: int = 5
    length_recovery: int = 0
    max_length_factor: float = 4.0
    length_exploration: float = 0.0
    evaluate_every: int = 1
    length_update: str = "pool"
    hmm_rollouts: int = 0
    min_successes_to_commit: int = 1
    target_hold: str = "padded"
    power: PoWERConfig = field(default_factory=PoWERConfig)

    def __post_init__(self):
        for name in ("rollouts_per_iteration", "max_iterations", "patience", "min_length", "evaluate_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.min_length < 2:
            raise ValueError(f"min_length must be >= 2 (a rollout needs one action), got {self.min_length}")
        if isinstance(self.length_recovery, bool) or int(self.length_recovery) != self.length_recovery \
                or self.length_recovery < 0:
            raise ValueError(f"length_recovery must be an integer >= 0, got {self.length_recovery!r}")
        object.__setattr__(self, "length_recovery", int(self.length_recovery))
        for name, low in (("sigma0", None), ("weight_tolerance", 0.0), ("target_tolerance", 0.0),
                          ("stop_tolerance", 0.0), ("max_length_factor", 1.0)):
            value = float(getattr(self, name))
            if not math.isfinite(value) or (value <= 0.0 if low is None else value < low):
                bound = "> 0" if low is None else f">= {low}"
                raise ValueError(f"{name} must be a finite number {bound}, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        exploration = float(self.length_exploration)
        if not (math.isfinite(exploration) and 0.0 <= exploration <= 0.5):
            raise ValueError(f"length_exploration must be a fraction of T in [0, 0.5], got {self.length_exploration!r}")
        object.__setattr__(self, "length_exploration", exploration)
        if isinstance(self.length_tolerance, bool) or int(self.length_tolerance) != self.length_tolerance \
                or self.length_tolerance < 0:
            raise ValueError(f"length_tolerance must be an integer >= 0, got {self.length_tolerance!r}")
        object.__setattr__(self, "length_tolerance", int(self.length_tolerance))
        if isinstance(self.hmm_rollouts, bool) or int(self.hmm_rollouts) != self.hmm_rollouts or self.hmm_rollouts < 0:
            raise ValueError(f"hmm_rollouts must be an integer >= 0, got {self.hmm_rollouts!r}")
        object.__setattr__(self, "hmm_rollouts", int(self.hmm_rollouts))
        if isinstance(self.min_successes_to_commit, bool) or int(self.min_successes_to_commit) \
                != self.min_successes_to_commit or self.min_successes_to_commit < 0:
            raise ValueError(f"min_successes_to_commit must be an integer >= 0, got {self.min_successes_to_commit!r}")
        object.__setattr__(self, "min_successes_to_commit", int(self.min_successes_to_commit))
        if self.sigma0_scale not in ("weights_rms", "absolute"):
            raise ValueError(f"sigma0_scale must be 'weights_rms' or 'absolute', got {self.sigma0_scale!r}")
        if self.length_update not in LENGTH_UPDATES:
            raise ValueError(f"length_update must be one of {LENGTH_UPDATES}, got {self.length_update!r}")
        if self.target_hold not in ("padded", "measured"):
            raise ValueError(f"target_hold must be 'padded' or 'measured', got {self.target_hold!r}")
        if self.failure_policy not in ("discard", "keep"):
            raise ValueError(f"failure_policy must be 'discard' or 'keep', got {self.failure_policy!r}")
        if isinstance(self.power, Mapping):
            object.__setattr__(self, "power", PoWERConfig.from_mapping(self.power))

    @classmethod
    def from_mapping(cls, section: Mapping | None, power: Mapping | PoWERConfig | None = None) -> "LearnerConfig":
        """From the ``self_learning`` mapping (and the ``power`` one); unknown keys fail."""
        section = dict(section or {})
        if power is not None:
            section["power"] = power
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(section) - known)
        if unknown:
            raise ValueError(f"unknown self-learning settings: {unknown}; known: {sorted(known)}")
        return cls(**section)

    @classmethod
    def from_yaml(cls, path: str | os.PathLike | None = None) -> "LearnerConfig":
        doc = load_learning_config(path)
        return cls.from_mapping(doc.get("self_learning"), doc.get("power"))

    def to_dict(self) -> dict:
        doc = {k: v for k, v in asdict(self).items() if k != "power"}
        doc["power"] = self.power.to_dict()
        return doc


# ============================================================================ metrics
def _json_float(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class IterationMetrics:
    """What one iteration k reports (all about Theta_k, the policy that was run).

    Attributes
    ----------
    iteration : int
        k (0 = the initial skill).
    expected_return : float or None
        J of the noise-free rollout of Theta_k (Table 2's "expected return"); None in an
        iteration without evaluation (``evaluate_every``).
    steps : int or None
        Samples executed by that rollout (Table 2's "execution time steps").
    reached_target : bool or None
        Whether that rollout reached the target.
    length : int
        T_k.
    target : list of float
        X^g_k.
    sigma_mean : float
        Mean exploration standard deviation over all weights (before this iteration's update).
    sigma_per_dim : list of float
        The same per DMP dimension.
    rollout_return_mean, rollout_return_max : float
        J of the K exploration rollouts.
    rollout_steps_mean : float
        Mean samples they executed.
    rollout_reached : int
        How many of them reached the target.
    n_collected : int
        Exploration rollouts added to the pool.
    best_return : float or None
        Best J in the pool after adding them.
    weight_change : float
        ||Omega_{k+1} - Omega_k||_F / ||Omega_k||_F.
    length_change : int
        T_{k+1} - T_k.
    target_change : float
        ||X^g_{k+1} - X^g_k||_inf.
    stable : bool
        All three within their tolerances.
    r_max : float or None
        gPoWER's r_max after the iteration.
    """

    iteration: int
    expected_return: float | None
    steps: int | None
    reached_target: bool | None
    length: int
    target: list
    sigma_mean: float
    sigma_per_dim: list
    rollout_return_mean: float
    rollout_return_max: float
    n_collected: int
    best_return: float | None
    weight_change: float
    length_change: int
    target_change: float
    stable: bool
    r_max: float | None = None
    rollout_steps_mean: float | None = None
    rollout_reached: int | None = None

    def to_dict(self) -> dict:
        return asdict(self)


# ============================================================================ helpers
def _atomic_write_bytes(path: Path, payload: bytes) -> None:
    """Temporary file in the same directory, fsync, os.replace: readers see old or new, never torn."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _seed_sequence(seed: int, stage: int, iteration: int, index: int, stream: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, stage, iteration, index, stream])


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


# ============================================================================ learners
class SelfLearner:
    """Common loop of iPoWER and gPoWER (use :class:`IPoWER` or :class:`GPoWER`).

    Parameters
    ----------
    rollout_fn : RolloutFn
        ``rollout_fn(RolloutRequest) -> RolloutOutcome``.
    weights : array-like, shape (n_dims, n_weights)
        Omega_0 (the skill's ``dmp.weights_``).
    target : array-like, shape (n_dims,)
        X^g_0.
    length : int
        T_0 (samples).
    seed : int
        Run seed; all randomness derives from it.
    config : LearnerConfig, optional
    map_fn : callable(fn, list) -> list, optional
        Runs the requests of one iteration (e.g. a process pool's map); default serial.
    retrain_hmm : callable(list of ndarray (n, 6)) -> object, optional
        Re-estimates the HMM from reactions of the final policy (:meth:`finish`).

    Attributes
    ----------
    weights_ : ndarray, shape (n_dims, n_weights)
        Omega_k.
    target_ : ndarray, shape (n_dims,)
        X^g_k.
    length_ : int
        T_k.
    iteration_ : int
        Iterations done (k of the next one).
    power_ : PoWER
    history_ : list of IterationMetrics
    converged_ : bool
    stable_count_ : int
        Consecutive stable iterations so far.
    r_max_ : float or None
        gPoWER's best reward so far.
    hmm_ : object or None
        Result of :meth:`finish`.
    """

    algorithm = "base"
    stop_at_target = True

    def __init__(self, rollout_fn: RolloutFn, weights, target, length: int, *, seed: int,
                 config: LearnerConfig | None = None, map_fn: MapFn | None = None,
                 retrain_hmm: Callable[[list], object] | None = None):
        self.rollout_fn = rollout_fn
        self.map_fn = map_fn or serial_map
        self.retrain_hmm = retrain_hmm
        self.config = config or LearnerConfig()
        self.seed = _check_seed(seed)
        w = np.asarray(weights, dtype=float)
        if w.ndim != 2:
            raise ValueError(f"weights must have shape (n_dims, n_weights), got {w.shape}")
        x = np.asarray(target, dtype=float)
        if x.shape != (w.shape[0],) or not np.all(np.isfinite(x)):
            raise ValueError(f"target must be finite with shape (n_dims,) = ({w.shape[0]},), got {x.shape}")
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or length < 2:
            raise ValueError(f"length must be an integer >= 2, got {length!r}")
        self.power_ = PoWER(w, self._sigma0(w), self.config.power)
        self.target_ = x.copy()
        self.length_ = int(length)
        self.initial_length = int(length)
        self.iteration_ = 0
        self.history_: list[IterationMetrics] = []
        self.converged_ = False
        self.stable_count_ = 0
        self.r_max_: float | None = None
        self.hmm_ = None

    def _sigma0(self, weights: np.ndarray) -> np.ndarray:
        sigma = np.full(weights.shape, self.config.sigma0)
        if self.config.sigma0_scale == "weights_rms":
            rms = np.sqrt(np.mean(weights**2, axis=1))
            # An all-zero dimension has no scale: fall back to the absolute sigma0 there.
            sigma *= np.where(rms > 0.0, rms, 1.0)[:, None]
        return sigma

    @property
    def weights_(self) -> np.ndarray:
        return self.power_.weights_

    @property
    def n_dims(self) -> int:
        return self.power_.n_dims

    @property
    def n_weights(self) -> int:
        return self.power_.n_weights

    @property
    def max_length(self) -> int:
        return max(self.config.min_length, int(math.floor(self.config.max_length_factor * self.initial_length)))

    @property
    def done(self) -> bool:
        """Converged or out of iterations."""
        return self.converged_ or self.iteration_ >= self.config.max_iterations

    # ------------------------------------------------------------------ requests
    def _runner_seed(self, stage: int, iteration: int, index: int) -> int:
        state = _seed_sequence(self.seed, stage, iteration, index, _STREAM_RUNNER).generate_state(1, np.uint32)
        return int(state[0])

    def _rollout_length(self, rng: np.random.Generator) -> int:
        return self.length_

    def _hold_until(self) -> int:
        """RolloutRequest.hold_until: T_0 for iPoWER with a measured hold, else 0."""
        if self.stop_at_target and self.config.target_hold == "measured" \
                and self.config.power.q_normalisation == "hold":
            return int(self.initial_length)
        return 0

    def _requests(self, stage: int, iteration: int, n_explore: int | None = None) -> list[RolloutRequest]:
        common = dict(weights=self.weights_.copy(), target=self.target_.copy(), iteration=iteration,
                      stop_at_target=self.stop_at_target, stop_tolerance=self.config.stop_tolerance,
                      hold_until=self._hold_until())
        requests = [RolloutRequest(exploration=None, length=self.length_, index=0,
                                   seed=self._runner_seed(stage, iteration, 0), **common)]
        n_explore = self.config.rollouts_per_iteration if n_explore is None else int(n_explore)
        for j in range(1, n_explore + 1):
            rng = np.random.default_rng(_seed_sequence(self.seed, stage, iteration, j, _STREAM_NOISE))
            length = self._rollout_length(rng)
            eps = self.power_.sample_exploration(rng, length)
            requests.append(RolloutRequest(exploration=eps, length=length, index=j,
                                           seed=self._runner_seed(stage, iteration, j), **common))
        return requests

    def _run(self, requests: list[RolloutRequest]) -> list[RolloutOutcome]:
        outcomes = list(self.map_fn(self.rollout_fn, requests))
        if len(outcomes) != len(requests):
            raise ValueError(f"map_fn returned {len(outcomes)} outcomes for {len(requests)} requests")
        return [o.validated(r, self.n_weights) for r, o in zip(requests, outcomes)]

    def _horizon(self, planned: int) -> int:
        """H of ``q_normalisation="hold"`` for a rollout planned ``planned`` samples long."""
        return int(planned)

    def _return(self, outcome: RolloutOutcome, horizon: int) -> float:
        return float(reward_to_go(outcome.rewards, self.config.power.q_normalisation,
                                  max(self._horizon(horizon), outcome.n_steps))[0])

    def evaluate(self) -> RolloutOutcome:
        """One noise-free rollout of the current policy (not recorded; seed of the next iteration)."""
        return self._run(self._requests(_STAGE_LEARN, self.iteration_)[:1])[0]

    # ------------------------------------------------------------------ one iteration
    def _collect(self, requests, outcomes, evaluation) -> tuple[int, dict]:
        raise NotImplementedError

    def _after_update(self, info: dict, chosen: dict) -> None:
        raise NotImplementedError

    def iteration(self) -> IterationMetrics:
        """Run one iteration (see the module docstring) and return its metrics."""
        k = self.iteration_
        requests = self._requests(_STAGE_LEARN, k)
        if k % self.config.evaluate_every == 0:
            outcomes = self._run(requests)
        else:  # no evaluation this iteration: the same requests (and seeds) without index 0
            outcomes = [None] + self._run(requests[1:])
        evaluation = outcomes[0]
        sigma = self.power_.sigma_
        old_weights, old_length, old_target = self.weights_.copy(), self.length_, self.target_.copy()

        returns = [self._return(o, r.length) for r, o in zip(requests[1:], outcomes[1:])]
        n_collected, chosen = self._collect(requests, outcomes, evaluation)
        info = self.power_.update()
        self._after_update(info, chosen)

        scale = float(np.linalg.norm(old_weights))
        weight_change = float(np.linalg.norm(self.weights_ - old_weights)) / (scale if scale > 0.0 else 1.0)
        length_change = self.length_ - old_length
        target_change = float(np.max(np.abs(self.target_ - old_target)))
        # Not before the first collected rollout (module docstring: "Converged").
        stable = (self.power_.n_rollouts_ > 0 and weight_change <= self.config.weight_tolerance
                  and abs(length_change) <= self.config.length_tolerance
                  and target_change <= self.config.target_tolerance)
        self.stable_count_ = self.stable_count_ + 1 if stable else 0
        self.converged_ = self.stable_count_ >= self.config.patience
        best = self.power_.best(1)
        evaluated = evaluation is not None
        metrics = IterationMetrics(
            iteration=k, expected_return=self._return(evaluation, old_length) if evaluated else None,
            steps=evaluation.n_steps if evaluated else None,
            reached_target=bool(evaluation.reached_target) if evaluated else None,
            length=old_length, target=old_target.tolist(),
            sigma_mean=float(sigma.mean()), sigma_per_dim=sigma.mean(axis=1).tolist(),
            rollout_return_mean=float(np.mean(returns)), rollout_return_max=float(np.max(returns)),
            n_collected=n_collected, best_return=_json_float(best[0].return_) if best else None,
            weight_change=weight_change, length_change=int(length_change), target_change=target_change,
            stable=bool(stable), r_max=None if self.r_max_ is None else float(self.r_max_),
            rollout_steps_mean=float(np.mean([o.n_steps for o in outcomes[1:]])),
            rollout_reached=int(sum(bool(o.reached_target) for o in outcomes[1:])))
        self.history_.append(metrics)
        self.iteration_ += 1
        return metrics

    def run(self, max_iterations: int | None = None, *, checkpoint_dir: str | os.PathLike | None = None,
            checkpoint_every: int = 1,
            on_iteration: Callable[[IterationMetrics], None] | None = None) -> list[IterationMetrics]:
        """Iterate until converged or ``max_iterations`` (default the config's) iterations in total.

        With ``checkpoint_dir``, a checkpoint is written every ``checkpoint_every`` iterations and
        at the end; ``on_iteration(metrics)`` is called after each iteration (and its checkpoint).
        """
        limit = self.config.max_iterations if max_iterations is None else int(max_iterations)
        while not self.converged_ and self.iteration_ < limit:
            metrics = self.iteration()
            if checkpoint_dir is not None and (self.iteration_ % checkpoint_every == 0):
                self.checkpoint(checkpoint_dir)
            if on_iteration is not None:
                on_iteration(metrics)
        if checkpoint_dir is not None:
            self.checkpoint(checkpoint_dir)
        return self.history_

    def finish(self) -> object | None:
        """Retrain the HMM from reactions of the learned policy (Algorithm 2/3, line 15).

        Runs the noise-free policy and ``hmm_rollouts`` (default K) exploration rollouts of it
        (seeds of the "final" stage) and passes the reactions of those that reached the target to
        ``retrain_hmm``. Returns (and stores in ``hmm_``) its result, or None without a callback
        or without reactions.
        """
        if self.retrain_hmm is None:
            return None
        outcomes = self._run(self._requests(_STAGE_FINAL, self.iteration_, self.config.hmm_rollouts or None))
        reactions = [o.reactions for o in outcomes if o.reached_target and o.reactions is not None]
        self.hmm_ = self.retrain_hmm(reactions) if reactions else None
        return self.hmm_

    # ------------------------------------------------------------------ checkpoints
    def _extra_state(self) -> dict:
        return {}

    def _restore_extra(self, state: Mapping) -> None:
        pass

    def checkpoint(self, directory: str | os.PathLike) -> Path:
        """Write the complete learner state to ``directory`` (arrays npz, then state.json).

        Each file is written atomically; state.json is the commit point and names the npz (named by
        and checked against its SHA-256), so an interrupted checkpoint leaves the previous one
        readable; older npz files are removed after the commit.

        Returns
        -------
        path : Path
            The state.json written.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        power_meta, power_arrays = self.power_.state()
        arrays = {f"power_{k}": v for k, v in power_arrays.items()}
        arrays["target"] = self.target_
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        payload = buffer.getvalue()
        digest = hashlib.sha256(payload).hexdigest()
        # Named by content: a new checkpoint never overwrites the npz the current state.json names.
        npz_name = f"arrays-{self.iteration_:06d}-{digest[:16]}.npz"
        _atomic_write_bytes(directory / npz_name, payload)
        state = {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "algorithm": self.algorithm,
            "seed": self.seed, "config": self.config.to_dict(), "iteration": self.iteration_,
            "length": self.length_, "initial_length": self.initial_length,
            "r_max": self.r_max_, "stable_count": self.stable_count_, "converged": self.converged_,
            "history": [m.to_dict() for m in self.history_], "power": power_meta,
            "arrays": npz_name, "arrays_sha256": digest,
            "extra": self._extra_state(),
        }
        path = directory / "state.json"
        _atomic_write_bytes(path, json.dumps(state, indent=1, allow_nan=False).encode())
        for old in directory.glob("arrays-*.npz"):
            if old.name != npz_name:
                old.unlink()
        return path

    def restore(self, directory: str | os.PathLike) -> "SelfLearner":
        """Load a checkpoint written by :meth:`checkpoint` into this learner (same algorithm and
        weight shape). Seed, config and state are taken from the checkpoint; the rollout function,
        map and callback stay those of this object. Returns self."""
        directory = Path(directory)
        path = directory / "state.json"
        if not path.exists():
            raise FileNotFoundError(f"no checkpoint in {directory} (missing state.json)")
        state = json.loads(path.read_text())
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path}: not a self-learning checkpoint (format={state.get('format')!r})")
        if state.get("algorithm") != self.algorithm:
            raise ValueError(f"{path}: checkpoint of {state.get('algorithm')!r}, this learner is {self.algorithm!r}")
        payload = (directory / state["arrays"]).read_bytes()
        if hashlib.sha256(payload).hexdigest() != state["arrays_sha256"]:
            raise ValueError(f"{directory / state['arrays']}: checksum does not match state.json")
        with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        power = PoWER.from_state(state["power"], {k[len("power_"):]: v for k, v in arrays.items()
                                                  if k.startswith("power_")})
        if power.weights_.shape != self.power_.weights_.shape:
            raise ValueError(f"{path}: weights of shape {power.weights_.shape}, this learner has "
                             f"{self.power_.weights_.shape}")
        self.config = LearnerConfig.from_mapping({k: v for k, v in state["config"].items() if k != "power"},
                                                 state["config"]["power"])
        self.seed = _check_seed(state["seed"])
        self.power_ = power
        self.target_ = np.array(arrays["target"], dtype=float)
        self.length_ = int(state["length"])
        self.initial_length = int(state["initial_length"])
        self.iteration_ = int(state["iteration"])
        self.r_max_ = None if state["r_max"] is None else float(state["r_max"])
        self.stable_count_ = int(state["stable_count"])
        self.converged_ = bool(state["converged"])
        self.history_ = [IterationMetrics(**m) for m in state["history"]]
        self._restore_extra(state.get("extra", {}))
        return self


class IPoWER(SelfLearner):
    """iPoWER (Algorithm 2): improve Omega and T of a skill; X^g fixed. See the module docstring."""

    algorithm = "ipower"
    stop_at_target = True

    def _rollout_length(self, rng: np.random.Generator) -> int:
        fraction = self.config.length_exploration
        if fraction <= 0.0:
            return self.length_  # no draw: the exploration stream is Algorithm 2's
        m = max(1, int(round(fraction * self.length_)))
        u = int(rng.integers(-m, m, endpoint=True))
        return int(min(int(self.initial_length), max(self.config.min_length, self.length_ + u)))

    def _horizon(self, planned: int) -> int:
        # One horizon for the whole run, the initial T_0: a rollout that stops at the target early
        # holds its last reward for the rest of the original skill's duration, so that reaching
        # the target sooner is worth more (with H = T_k, a stop a sample before T_k gains nothing).
        return max(int(planned), int(self.initial_length))

    def _collect(self, requests, outcomes, evaluation):
        n = 0
        collected = []
        missed = 0
        for request, outcome in zip(requests[1:], outcomes[1:]):
            missed += not outcome.reached_target
            if not outcome.reached_target and self.config.failure_policy == "discard":
                continue
            # T~ = the step the stop signal fired (or T_k when it fired only at the end).
            self.power_.add_rollout(request.exploration, outcome.activations, outcome.rewards,
                                    horizon=max(self._horizon(request.length), outcome.n_steps),
                                    length=outcome.n_steps)
            collected.append((self._return(outcome, request.length), outcome.n_steps))
            n += 1
        return n, {"collected": collected, "all_missed": missed > 0 and missed == len(outcomes) - 1}

    def _after_update(self, info, chosen):
        if chosen.get("all_missed") and self.config.length_recovery > 0:
            # Every rollout at T_k missed the target: T_k is too short, not just unlucky once
            # (see LearnerConfig.length_recovery).
            self.length_ = min(int(self.initial_length), self.length_ + self.config.length_recovery)
            return
        if self.config.length_update in ("iteration", "guarded"):
            pairs = chosen.get("collected", [])
            if self.config.length_update == "guarded":
                # Only a T~ whose rollout is among those the update used (module docstring).
                best = self.power_.best()
                floor = min(e.return_ for e in best) if best else -math.inf
                pairs = [(r, t) for r, t in pairs if r >= floor]
            returns = np.array([r for r, _ in pairs], dtype=float)
            lengths = np.array([t for _, t in pairs], dtype=float)
        else:
            if info["skipped"]:
                return
            best = self.power_.best()
            returns = np.array([e.return_ for e in best])
            lengths = np.array([e.length for e in best], dtype=float)
        if not len(returns) or returns.sum() <= 0.0:
            return
        proposal = int(math.floor(float(returns @ lengths) / float(returns.sum()) + 0.5))
        # Without length exploration T~ <= T_k, and T only shortens (Algorithm 2); with it the
        # weighted average may lie above T_k, never above T_0.
        ceiling = int(self.initial_length) if self.config.length_exploration > 0.0 else self.length_
        self.length_ = max(self.config.min_length, min(ceiling, proposal))


class GPoWER(SelfLearner):
    """gPoWER (Algorithm 3): new target X^g, Omega and T for a new skill. See the module docstring."""

    algorithm = "gpower"
    stop_at_target = False

    def _rollout_length(self, rng):
        extra = int(rng.integers(1, max(1, self.length_ // 4), endpoint=True))
        return min(self.max_length, self.length_ + extra)

    def _collect(self, requests, outcomes, evaluation):
        if self.r_max_ is None:
            self.r_max_ = float(evaluation.rewards[-1])  # r(T_0)
        threshold = self.r_max_
        chosen: dict = {}
        n = 0
        for request, outcome in zip(requests[1:], outcomes[1:]):
            r = outcome.rewards
            t_star = 1 + int(np.argmax(r[1:]))  # sample 0 is the start, no action led to it
            if r[t_star] < threshold:
                continue  # Algorithm 3 line 10: discard
            self.power_.add_rollout(request.exploration, outcome.activations[: t_star + 1], r[: t_star + 1],
                                    horizon=t_star + 1, length=t_star + 1)
            n += 1
            # Strictly better replaces: among equal rewards the lowest rollout index wins.
            if not chosen or r[t_star] > chosen["reward"]:
                chosen = {"reward": float(r[t_star]), "t": t_star, "state": outcome.states[t_star].copy()}
        return n, chosen

    def _after_update(self, info, chosen):
        if not chosen:
            return
        self.r_max_ = chosen["reward"]
        self.length_ = min(self.max_length, max(self.config.min_length, chosen["t"] + 1))
        self.target_ = chosen["state"]


# ============================================================================ Algorithm 1
@dataclass(frozen=True)
class Decision:
    """Algorithm 1's choice.

    Attributes
    ----------
    process : {"improve", "generalise"}
    skill_id : str
        The skill whose HMM has the highest likelihood (the one improved, or generalised from).
    log_likelihood : float
        Its log-likelihood.
    threshold_log_likelihood : float
        log L_TM.
    """

    process: str
    skill_id: str
    log_likelihood: float
    threshold_log_likelihood: float


def decide(log_likelihoods: Mapping[str, float], threshold_log_likelihood: float, delta: float = 0.0) -> Decision:
    """Algorithm 1 lines 2 and 5: improve if L_TM + delta <= max_i L_i, else generalise.

    Parameters
    ----------
    log_likelihoods : mapping skill_id -> float
        log p(O | lambda_i) of the reaction window for every skill HMM of the skill type.
    threshold_log_likelihood : float
        log p(O | lambda_TM).
    delta : float
        Margin (the classifier's ``delta``); 0 is the paper's test. Ties between skills go to the
        smallest id.
    """
    if not log_likelihoods:
        raise ValueError("log_likelihoods is empty: no skill HMM to compare with the threshold model")
    values = {k: float(v) for k, v in log_likelihoods.items()}
    if any(math.isnan(v) for v in values.values()) or math.isnan(float(threshold_log_likelihood)):
        raise ValueError("log-likelihoods must not be NaN")
    skill_id = min(values, key=lambda s: (-values[s], s))
    familiar = float(threshold_log_likelihood) + delta <= values[skill_id]
    return Decision(process="improve" if familiar else "generalise", skill_id=skill_id,
                    log_likelihood=values[skill_id], threshold_log_likelihood=float(threshold_log_likelihood))


def make_learner(skill, decision: Decision | str, rollout_fn: RolloutFn, *, seed: int,
                 config: LearnerConfig | None = None, map_fn: MapFn | None = None,
                 retrain_hmm: Callable[[list], object] | None = None) -> SelfLearner:
    """An :class:`IPoWER` (``"improve"``) or :class:`GPoWER` (``"generalise"``) started from a
    :class:`~peghole_learner.library.MotorSkill` (its DMP weights, target and length)."""
    process = decision.process if isinstance(decision, Decision) else decision
    cls = {"improve": IPoWER, "generalise": GPoWER}.get(process)
    if cls is None:
        raise ValueError(f"process must be 'improve' or 'generalise', got {process!r}")
    return cls(rollout_fn, skill.dmp.weights_, skill.target, skill.length, seed=seed, config=config,
               map_fn=map_fn, retrain_hmm=retrain_hmm)


def learned_skill(base, learner: SelfLearner, *, skill_id: str | None = None, hmm=None):
    """The MotorSkill after learning: ``base`` with Omega, X^g, T (and the HMM) of ``learner``.

    gPoWER needs a new ``skill_id``; iPoWER keeps the base id by default. Provenance goes to meta.
    """
    from peghole_learner.library import MotorSkill  # lazy: the library pulls in the HMM code

    if isinstance(learner, GPoWER) and (skill_id is None or skill_id == base.skill_id):
        raise ValueError("a generalised skill needs a new skill_id (gPoWER adds a skill to the library)")
    last = learner.history_[-1].to_dict() if learner.history_ else None
    meta = dict(base.meta)
    meta["self_learning"] = {
        "algorithm": learner.algorithm, "parent": base.skill_id, "iterations": learner.iteration_,
        "converged": learner.converged_, "seed": learner.seed, "last_iteration": last,
        "config": learner.config.to_dict(),
    }
    if hmm is None:
        hmm = learner.hmm_
    if hmm is None and not isinstance(learner, GPoWER):
        hmm = base.hmm  # an improved skill keeps its HMM; a new skill must not inherit its parent's
    return MotorSkill(skill_id=skill_id or base.skill_id, skill_type=base.skill_type,
                      dmp=base.dmp.with_weights(learner.weights_), target=learner.target_.copy(),
                      length=learner.length_, hmm=hmm,
                      direction_deg=base.direction_deg, meta=meta)


@dataclass
class SelfLearningResult:
    """Outcome of :func:`algorithm1`: the decision, the learner (with its history) and the skill
    put into the library (improved or new).

    Attributes
    ----------
    skill : MotorSkill or None
        The skill put into the library; None when it was not committed.
    committed : bool
        Whether the library was changed.
    successes : int
        Rollouts of the run that reached the target (:func:`rollouts_that_reached`).
    refusal : str
        Why the skill was not committed ("" when it was).
    """

    decision: Decision
    learner: SelfLearner
    skill: object
    committed: bool = True
    successes: int = 0
    refusal: str = ""


def rollouts_that_reached(learner: SelfLearner) -> int:
    """Rollouts of the learner's run (its history) that reached the target: the exploration
    rollouts of every iteration and the noise-free evaluations from iteration 1 on (iteration
    0's evaluation is the unchanged base skill: it says nothing about what was learned)."""
    return int(sum(int(m.rollout_reached or 0) + int(bool(m.reached_target) and m.iteration >= 1)
                   for m in learner.history_))


def algorithm1(library, log_likelihoods: Mapping[str, float], threshold_log_likelihood: float,
               rollout_fn: RolloutFn, *, seed: int, config: LearnerConfig | None = None,
               new_skill_id: str | None = None, delta: float = 0.0, map_fn: MapFn | None = None,
               retrain_hmm: Callable[[list], object] | None = None,
               checkpoint_dir: str | os.PathLike | None = None,
               decision: "Decision | None" = None,
               on_iteration: Callable[[IterationMetrics], None] | None = None) -> SelfLearningResult:
    """Algorithm 1: improve the familiar skill or generalise from the most likely one.

    Runs the learner to convergence (or ``max_iterations``), retrains the HMM through
    ``retrain_hmm`` if given, and ``put``s the result into ``library`` (a
    :class:`~peghole_learner.library.SkillLibrary`; the caller saves it) if at least
    ``config.min_successes_to_commit`` rollouts of the run reached the target; else the library
    is left alone and the result has ``committed`` False (the caller must not save a version). The threshold model is
    rebuilt from the library by whoever needs it next (it is a function of the HMMs).
    With ``checkpoint_dir`` the run checkpoints every iteration and resumes from a checkpoint
    found there (it must be of the same process, else ValueError). ``decision`` overrides the
    plain TM test of :func:`decide` with the classifier's own (its log-likelihood floor and
    hysteresis); the log-likelihoods are then not used. ``on_iteration`` as in
    :meth:`SelfLearner.run`.
    """
    if decision is None:
        decision = decide(log_likelihoods, threshold_log_likelihood, delta)
    base = library[decision.skill_id]
    learner = make_learner(base, decision, rollout_fn, seed=seed, config=config, map_fn=map_fn,
                           retrain_hmm=retrain_hmm)
    if checkpoint_dir is not None and (Path(checkpoint_dir) / "state.json").exists():
        learner.restore(checkpoint_dir)
    learner.run(checkpoint_dir=checkpoint_dir, on_iteration=on_iteration)
    successes = rollouts_that_reached(learner)
    if successes < learner.config.min_successes_to_commit:
        # Nothing to learn from and nothing to add: the library keeps what it had (a skill that
        # never reached the target would only be chosen again, to fail again).
        what = "iPoWER improvement of" if decision.process == "improve" else "gPoWER skill from"
        refusal = (f"not committed: {what} {base.skill_id}: {successes} of the run's rollouts reached the target "
                   f"in {learner.iteration_} iterations (min_successes_to_commit "
                   f"{learner.config.min_successes_to_commit})")
        return SelfLearningResult(decision=decision, learner=learner, skill=None, committed=False,
                                  successes=successes, refusal=refusal)
    hmm = learner.finish()
    if decision.process == "improve":
        skill = learned_skill(base, learner, hmm=hmm)
        change = f"iPoWER improved {base.skill_id} ({learner.iteration_} iterations, converged={learner.converged_})"
    else:
        if new_skill_id is None:
            existing = set(library.skills)
            n = 1
            while f"{base.skill_id}_g{n}" in existing:
                n += 1
            new_skill_id = f"{base.skill_id}_g{n}"
        skill = learned_skill(base, learner, skill_id=new_skill_id, hmm=hmm)
        change = f"gPoWER new skill {new_skill_id} from {base.skill_id} ({learner.iteration_} iterations)"
    library.put(skill, change)
    return SelfLearningResult(decision=decision, learner=learner, skill=skill, successes=successes)
