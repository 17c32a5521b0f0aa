r"""``peghole reproduce table2|fig8|fig9|table3|fig10_11|all|landscape`` and ``peghole bench rollouts``.

The paper's Section 3.3 results, rerun in process on the MuJoCo cell with the self-learning
library (:mod:`peghole_learner.self_learning`) and the episodes of :mod:`peghole_learner.rollouts`.
Every experiment writes a run directory (default ``runs/<experiment>-<timestamp>/``) with
``iterations.csv`` (one row per learning run and iteration), ``summary.csv``, PNG plots in the
style of the paper's figures, ``report.md`` (our numbers beside the paper's, the definitions,
mean and spread over seeds, the seed and configuration) and ``result.json``.

Seeds. Run i of N (``--seeds N``) uses learner seed ``seed + i`` and starts toward the paper's
direction ``(30, 120, 210, 300)[i % 4]``; the learner derives every episode's seed from it, so
all cases of one seed see the same sequence of starts (common random numbers), and the results
do not depend on ``--workers``. Runs shared between experiments (the iPoWER runs of Table 2 are
Figure 8's "ipower", Figure 9's "hmm_dmp" and Table 3's "improve rect"; the triangle's and the
star's generalisations of Figures 10/11 are Table 3's "from initial rect" of the same direction and
seed) are run once per invocation
of ``reproduce all``, which puts every experiment's runs and trials into the pool at once (the
workers' busy fraction is in its result). Ctrl-C stops the pool at once; the finished runs are
in the run directory's cache, and the same command resumes from them.

Budget. The paper runs up to 300 iterations. An iteration here is Kober's PoWER iteration: one
exploration rollout (``--rollouts 1``; the importance sampling pool of the 10 best rollouts of all
iterations does the averaging) and, at k = 0 only (``--evaluate-every 0``, the default; N: every N
iterations), one noise-free rollout of the current policy: gPoWER takes r(T_0) from it, and no
table, figure or goal uses the others (the rows are evaluated from ``--eval-starts`` starts, the
curves are the exploration rollouts'), which cost 7 % of ``reproduce all``'s rollouts; T_{k+1} =
that iteration's T~ (Algorithm 2 line 16), taken only when that rollout is among the best ones
PoWER's update used (``--length-update guarded``, the default: as printed, ``iteration``, every
search that still verifies stops one sample early and T ratchets down past the point where the
return falls; on Table 2's five hole-search runs J went 0.550 -> 0.418 as printed and 0.550 -> 0.559
guarded, steps 62.4 -> 19.8 and -> 37.8). The initial policy, the policies at the paper's rows 50,
150 and 300 (when the run got there) and the final policy are evaluated from ``--eval-starts 4``
starts fixed by the seed. Verification of a learning rollout's hole search (``--verification``, see
DEFINITIONS): ``staged`` (the default) fails a search that left the whole peg on the plate and
verifies any other by the partner insertion 5 mm into the hole; ``insertion`` runs the insertion
after every search; ``corner`` takes the search's own end instead (the peg's lowest corner inside
the hole; ~3x faster search runs, and the stop ratchet then runs on). Evaluations always verify
by the insertion. ``reproduce table2 --seeds 5 --iterations 300`` runs the paper's budget (50
min on 2 cores, measured); returns follow config/learning.yaml's ``q_normalisation`` (``hold``:
the learner's return over the initial length T_0, see DEFINITIONS); ``reproduce all`` defaults to ``--iterations 60`` so that all five experiments
fit in about an hour, and then reports Table 2's rows 150 and 300 at the last iteration run; every
report states which (``carried`` = the run had converged, so the value is the converged one;
``last run`` = it had not, so the value is the last iteration run).
"""
from __future__ import annotations

import argparse
import copy
import csv
import hashlib
import json
import math
import os
import sys
import threading
import time
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from peghole_learner.power import reward_to_go
from peghole_learner.rollouts import (VERIFICATIONS, CellRollout, PoolStopped, RolloutContext, RolloutPool,
                                      tilt_reach_mm)
from peghole_learner.self_learning import LENGTH_UPDATES, GPoWER, IPoWER, LearnerConfig, RolloutRequest

DIRECTIONS = (30.0, 120.0, 210.0, 300.0)
SKILL_TYPES = ("hole_search", "peg_insertion")
EXPERIMENTS = ("table2", "fig8", "fig9", "table3", "fig10_11")
#: Diagnostics beside the paper's results, not run by ``all``.
EXTRA_EXPERIMENTS = ("landscape",)
TABLE2_ROWS = (1, 50, 150, 300)
FIG10_SHAPES = ("pentagon", "hexagon", "triangle", "star")

#: The paper's numbers (Table 2, Table 3).
PAPER_TABLE2 = {
    "hole_search": {1: (0.7412, 64), 50: (0.9253, 17), 150: (0.9479, 13), 300: (0.9611, 9)},
    "peg_insertion": {1: (0.6233, 75), 50: (0.8803, 20), 150: (0.9053, 14), 300: (0.9249, 10)},
}
PAPER_TABLE3 = {
    "improve rect": 35, "improve triangle": 37, "improve star": 41,
    "generalise triangle from initial rect": 95, "generalise triangle from improved rect": 46,
    "generalise star from initial rect": 146, "generalise star from improved rect": 59,
}

DEFINITIONS = """\
- **Iteration** k (k = 0 is the initial skill, the paper's row "1"): K exploration rollouts of
  Theta_k (and at k = 0, or every `--evaluate-every N` iterations, one noise-free rollout of it), one PoWER update
  over the 10 best rollouts of all iterations, then T (iPoWER: the stop step T~ of this
  iteration's rollouts that reached the target, never longer; with `--length-update guarded`, the
  default, only if such a rollout is among the 10 best the update used) or T and X^g (gPoWER: the
  best rollout's argmax step) are updated. The per-iteration curves are the exploration rollouts'.
- **Expected return** of a policy (table rows, "final" values): its noise-free rollouts from
  `eval_starts` starts fixed by the seed (the same starts for the initial and the final
  policy and for every case of that seed), mean over the starts of the mean eq. 8 / eq. 9
  reward per 50 Hz execution step after the start (with `--q-normalisation hold`: the learner's
  own return, the rewards per DMP sample padded with the last one to the skill's initial
  length T_0, so a policy that reaches the target sooner holds the target's reward longer;
  the report's header says which). A hole search that fails verification
  keeps its rewards times 0.001 (the paper: zero). **Execution time steps**: the same
  rollouts' 50 Hz steps of the learned skill (for the insertion including the push to the
  bottom after T).
- **Converged**: for `patience` consecutive iterations ||Omega_{k+1} - Omega_k||_F /
  ||Omega_k||_F <= `weight_tolerance`, |T_{k+1} - T_k| <= `length_tolerance` samples and
  ||X^g_{k+1} - X^g_k||_inf <= `target_tolerance`; a converged run stops, and later rows carry
  its final values forward. An iteration that collected no rollout (iPoWER: all missed the
  target; gPoWER: none beat r_max) does not count toward that stop, so a run goes on while no
  rollout comes in and still makes a late improvement. *Iterations to converge*
  (`settled_iterations`) = the iterations up to the last one that changed Theta, plus
  `patience` more that show it, over the whole run: here an iteration that collected nothing
  is judged by the same test (its update reuses the same pool, so Theta barely moves: the
  paper's Theta_{k+1} = Theta_k), once the run has collected a rollout at all (one that never
  did has not left its start). A gPoWER run collects ever more rarely as r_max rises, so by the
  stopping test alone it would hardly ever converge. A run that changed within its last
  `patience` iterations is censored at the budget (shown as ">N" and counted as N in means, a
  lower bound).
- **Success** of a rollout: the peg at full depth (hole depth - 0.5 mm) with no safety stop;
  for a hole search, that it found the hole. The policies' evaluations (table rows, "final"
  values) verify it with the library's insertion run after the search, 5 mm into the hole;
  the learning rollouts (exploration and the per-iteration curves) the same way, except that
  a search that left the peg's lowest corner on the plate (no deeper than the plate's 0.1 mm
  penetration limit) fails without running the insertion (the default, `--verification
  staged`: the insertion after such a search, its whole horizon, was the dearest part of the
  failed rollouts; of 62 such learning rollouts on the triangle and star, 1 was inserted
  anyway), or after every search (`--verification insertion`), or, with `--verification
  corner`, by the search's own end: the
  peg's lowest corner 0.3 mm or more below the plate's surface, i.e. inside the hole, ~4x
  cheaper per rollout (on 96 searches of the rectangle skills on the five shapes, with and
  without exploration, the two verdicts agreed on 90: in 5 the corner was in the hole and the
  rectangle insertion then failed, in 1 the insertion found the hole after a search that had
  not). With the corner, searches of 7-12 samples still count as found, so iPoWER's stop
  ratchet (T_{k+1} = the stop step, one sample before T) runs on to T ~ 10 instead of ~25,
  and the eq. 8 return falls with it."""


# ============================================================================ settings
@dataclass
class Settings:
    library: str
    seeds: int = 5
    seed: int = 0
    iterations: int = 60
    rollouts: int = 1
    evaluate_every: int = 0
    length_update: str = "guarded"
    workers: int = 2
    out: str | None = None
    learning_yaml: str | None = None
    stop_tolerance: float | None = None
    weight_tolerance: float = 0.001
    length_tolerance: int = 0
    target_tolerance: float = 0.002
    patience: int = 10
    q_normalisation: str | None = None
    length_exploration: float | None = None
    verification: str = "staged"
    trials: int = 20
    eval_starts: int = 4
    shape_libraries: dict = field(default_factory=dict)
    quiet: bool = False

    def __post_init__(self):
        for name in ("seeds", "iterations", "rollouts", "workers", "trials", "patience", "eval_starts"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"--{name} must be at least 1, got {getattr(self, name)}")
        if int(self.evaluate_every) < 0:
            raise ValueError(f"--evaluate-every must be 0 (at iteration 0 only) or a period of at least 1, "
                             f"got {self.evaluate_every}")
        if self.verification not in VERIFICATIONS:
            raise ValueError(f"--verification must be one of {VERIFICATIONS}, got {self.verification!r}")

    def learner_config(self) -> LearnerConfig:
        base = LearnerConfig.from_yaml(self.learning_yaml)
        power = base.power if self.q_normalisation is None else replace(base.power, q_normalisation=self.q_normalisation)
        return replace(base, rollouts_per_iteration=int(self.rollouts), max_iterations=int(self.iterations),
                       weight_tolerance=float(self.weight_tolerance), length_tolerance=int(self.length_tolerance),
                       target_tolerance=float(self.target_tolerance), patience=int(self.patience),
                       evaluate_every=self.evaluation_period(), length_update=str(self.length_update),
                       length_exploration=float(self.length_exploration if self.length_exploration is not None
                                                else base.length_exploration),
                       stop_tolerance=float(self.stop_tolerance if self.stop_tolerance is not None
                                            else base.stop_tolerance), power=power)

    def evaluation_period(self) -> int:
        """LearnerConfig.evaluate_every: 0 (at k = 0 only) is a period no iteration of the budget reaches."""
        return int(self.evaluate_every) if int(self.evaluate_every) > 0 else int(self.iterations)

    def seed_of(self, i: int) -> int:
        return int(self.seed) + i

    def to_dict(self) -> dict:
        return asdict(self)


def _tag(direction: float) -> str:
    return f"d{int(direction):03d}"


def _direction(i: int) -> float:
    return DIRECTIONS[i % 4]


# ============================================================================ learning runs
class RunFailedElsewhere(RuntimeError):
    """A run that another thread was running (the same learning key) failed there."""


class FixedLengthPoWER(IPoWER):
    """The original PoWER for Figure 8: the same update and pool, but every rollout runs the
    full length T_0 (no stop signal) and T is never changed."""

    algorithm = "power"
    stop_at_target = False

    def _after_update(self, info, chosen):
        pass


ALGORITHMS = {"ipower": IPoWER, "power": FixedLengthPoWER, "gpower": GPoWER}


@dataclass(frozen=True)
class RunSpec:
    """One learning run. ``init``: "skill" (the library skill's Omega, X^g, T), "random"
    (random Omega with the RMS of the skill's, its X^g and T: Figure 9's HMM-only case), or
    the key of another run whose final parameters start this one ("from improved")."""

    case: str
    algorithm: str
    library: str
    skill_id: str
    shape: str
    direction_deg: float
    seed: int
    partner_id: str | None = None
    init: str = "skill"
    #: The rollouts' and evaluations' searches slide when their tilt found no hole
    #: (RolloutContext.sweep_search): Figures 10/11's insertion runs, staged as its trials are.
    sweep_search: bool = False

    @property
    def key(self) -> str:
        return f"{self.case}|{self.learning_key}"

    @property
    def learning_key(self) -> str:
        """Everything that decides the learning (all but the case's name): two cases with the same
        learning key (Figure 10/11's "generalise triangle" toward a direction and Table 3's
        "generalise triangle from initial rect" toward it) are one run."""
        return (f"{self.algorithm}|{Path(self.library).name}|{self.skill_id}|{self.shape}|"
                f"{self.direction_deg:g}|{self.seed}|{self.partner_id}|{self.init}"
                + ("|sweep" if self.sweep_search else ""))

    @property
    def skill_type(self) -> str:
        return "hole_search" if self.skill_id.startswith("hole_search") else "peg_insertion"

    @property
    def evaluates_rows(self) -> bool:
        """Whether the policies at the paper's table rows are evaluated: only Table 2 reads them,
        and its runs are iPoWER from a library skill (decided by the learning, not the case's
        name, so that any case sharing such a run finds them). Every other run would spend
        ``eval_starts`` insertion-verified rollouts per row on values no report shows."""
        return self.algorithm == "ipower" and self.init == "skill"


def _learning_key_of(key: str) -> str:
    """The learning key of a run key (:attr:`RunSpec.key` = case | learning key)."""
    return key.split("|", 1)[1]


def _reported_return(outcome, hold_horizon: int | None) -> float:
    """The return the reports give for one rollout: the mean reward per 50 Hz execution row, or
    with ``hold_horizon`` (q_normalisation "hold") the learner's return padded to T_0 with the
    last reward (:func:`peghole_learner.power.reward_to_go`)."""
    if hold_horizon is None:
        return float(outcome.info.get("return_rows", 0.0))
    r = np.asarray(outcome.rewards, dtype=float)
    return float(reward_to_go(r, "hold", max(int(hold_horizon), r.shape[0]))[0])


class _EvalRecorder:
    """map_fn wrapper that keeps the info of every noise-free evaluation (index 0) and a summary
    of each iteration's exploration rollouts (the per-iteration curves)."""

    def __init__(self, map_fn, hold_horizon: int | None = None):
        self.map_fn = map_fn
        self.hold_horizon = hold_horizon
        self.evals: dict[int, dict] = {}
        self.explore: dict[int, dict] = {}

    def __call__(self, fn, requests):
        outcomes = self.map_fn(fn, requests)
        rollouts = []
        for request, outcome in zip(requests, outcomes):
            if request.index == 0:
                self.evals[request.iteration] = dict(outcome.info, reached_target=bool(outcome.reached_target),
                                                     return_report=_reported_return(outcome, self.hold_horizon))
            else:
                rollouts.append((request.iteration, outcome))
        if rollouts:
            k = rollouts[0][0]
            self.explore[k] = {
                "rollout_return_report": float(np.mean([_reported_return(o, self.hold_horizon) for _, o in rollouts])),
                "rollout_return_rows": float(np.mean([o.info.get("return_rows", 0.0) for _, o in rollouts])),
                "rollout_execution_steps": float(np.mean([o.info.get("steps", 0) for _, o in rollouts])),
                "rollout_success": float(np.mean([bool(o.reached_target) for _, o in rollouts]))}
        return outcomes


class Runner:
    """Runs learning runs and trials over one shared process pool, caching results by key.

    Several runs go at once (threads, each mapping its iteration's rollouts into the pool),
    so both workers stay busy while one run waits for its slowest rollout. Threads of several
    experiments may ask for the same run at once: it is run once (the others wait for it), and
    a run whose learning key another case already ran or is running takes that run's result
    under its own case name (:attr:`RunSpec.learning_key`).
    """

    def __init__(self, settings: Settings, pool: RolloutPool, progress=None, cache_dir: str | Path | None = None):
        self.settings = settings
        self.pool = pool
        self.config = settings.learner_config()
        self.cache: dict[str, dict] = {}
        self._libraries: dict = {}
        # Noise-free evaluations by what they run: a run's initial policy is often another run's
        # (iPoWER and PoWER from one skill and seed), and a gPoWER run that collected nothing ends
        # where it began. Deterministic rollouts, so the same key gives the same figures.
        self._evaluations: dict[tuple, dict | threading.Event] = {}
        self._lock = threading.Lock()
        # learning key -> Event set when that run has finished (or failed) in some thread
        self._in_flight: dict[str, threading.Event] = {}
        self._failed: set[str] = set()  # learning keys whose run raised
        self._specs: dict[str, RunSpec] = {}  # every spec asked for, by key (a dependency is run from it)
        self.progress = progress or (lambda msg: None)
        # Every finished run is written here (atomically) and read back on the next start with
        # the same settings: an interrupted reproduction resumes where it stopped.
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        # The skills' execution settings are part of it: a run executed differently (the contact
        # probe, a new insertion regime) is not the same result.
        from peghole_learner.skills import execution_config_dict

        learner = self.config.to_dict()
        if not learner.get("length_exploration"):
            del learner["length_exploration"]  # off, as before the setting existed: earlier caches stay valid
        execution = execution_config_dict()
        # The search's sideways slide and the insertion's corner alignment act only where a
        # rollout gives the executors the peg's outline (RolloutContext.sweep_search): in the runs
        # of a spec with sweep_search (Figures 10/11's insertions), not in any other. So their
        # settings are left out of the fingerprint (the other runs' caches stay valid when they
        # change) and make a second one, which a cached sweep run must match as well.
        sweep = {name: execution.pop(name, None)
                 for name in ("search_sweep_distance", "search_sweep_speed", "search_found_depth",
                              "corner_align_deg", "corner_align_ramp_s")}
        self.fingerprint = hashlib.sha256(json.dumps(
            {"learner": learner, "iterations": settings.iterations, "eval_starts": settings.eval_starts,
             "learning_yaml": settings.learning_yaml, "execution": execution, "format": 7,
             # only when it differs from the original verification: caches of insertion-verified runs stay valid
             **({"verification": settings.verification} if settings.verification != "insertion" else {})},
            sort_keys=True, default=str).encode()).hexdigest()[:16]
        self.sweep_fingerprint = hashlib.sha256(json.dumps(
            {"fingerprint": self.fingerprint, "sweep": sweep}, sort_keys=True, default=str).encode()).hexdigest()[:16]
        if self.cache_dir is not None and self.cache_dir.is_dir():
            for path in sorted(self.cache_dir.glob("*.json")):
                try:
                    doc = json.loads(path.read_text())
                except (OSError, json.JSONDecodeError):
                    continue
                if doc.get("fingerprint") == self.fingerprint and "key" in doc and (
                        not doc.get("sweep_search") or doc.get("sweep_fingerprint") == self.sweep_fingerprint):
                    self.cache[doc["key"]] = doc
            if self.cache:
                self.progress(f"resuming: {len(self.cache)} finished runs read from {self.cache_dir}")

    def _store(self, result: dict) -> None:
        if self.cache_dir is None:
            return
        from peghole_learner.self_learning import _atomic_write_bytes

        self.cache_dir.mkdir(parents=True, exist_ok=True)
        name = hashlib.sha256(result["key"].encode()).hexdigest()[:20] + ".json"
        _atomic_write_bytes(self.cache_dir / name, json.dumps(result, default=str).encode())

    def library(self, path: str):
        from peghole_learner.library import SkillLibrary

        with self._lock:
            if path not in self._libraries:
                self._libraries[path] = SkillLibrary.load(path)
            return self._libraries[path]

    def _initial(self, spec: RunSpec):
        skill = self.library(spec.library)[spec.skill_id]
        if spec.init == "skill":
            return skill.dmp.weights_.copy(), skill.target.copy(), int(skill.length)
        if spec.init == "random":
            rng = np.random.default_rng([spec.seed, 0xF19])
            w = skill.dmp.weights_
            rms = np.sqrt(np.mean(w**2, axis=1, keepdims=True))
            return rng.standard_normal(w.shape) * rms, skill.target.copy(), int(skill.length)
        base = self._wait_for(_learning_key_of(spec.init))  # another thread may be running it
        if base is None and spec.init in self._specs:
            base = self.run(self._specs[spec.init])  # asked for, not started yet: run it here
        if base is None:
            state = "failed" if _learning_key_of(spec.init) in self._failed else "has not been run"
            raise ValueError(f"run {spec.key} starts from {spec.init}, which {state}")
        return np.array(base["final_weights"]), np.array(base["final_target"]), int(base["final_length"])

    def _finished(self, learning_key: str) -> dict | None:
        """A cached run with this learning key (any case), or None. Call with the lock held."""
        for result in self.cache.values():
            if result.get("learning_key", _learning_key_of(result["key"])) == learning_key:
                return result
        return None

    def _wait_for(self, learning_key: str) -> dict | None:
        """The result of the run with this learning key, waiting while another thread runs it;
        None when nobody has run it (or it failed) and nobody is running it."""
        while True:
            with self._lock:
                done = self._finished(learning_key)
                event = self._in_flight.get(learning_key)
            if done is not None or event is None:
                return done
            event.wait()

    def run(self, spec: RunSpec) -> dict:
        """The result of ``spec``: from the cache, from the same learning under another case
        name, from the thread already running it, or run here."""
        while True:
            with self._lock:
                self._specs.setdefault(spec.key, spec)
                if spec.key in self.cache:
                    return self.cache[spec.key]
                if spec.learning_key in self._failed:
                    raise RunFailedElsewhere(f"run {spec.key}: the same learning failed in another thread")
                done = self._finished(spec.learning_key)
                if done is not None:
                    result = dict(done, key=spec.key, case=spec.case, learning_key=spec.learning_key,
                                  same_run_as=done.get("same_run_as", done["case"]))
                    self.cache[spec.key] = result
                    self._store(result)
                    break
                running = self._in_flight.get(spec.learning_key)
                if running is None:
                    event = self._in_flight[spec.learning_key] = threading.Event()
                    break
            running.wait()  # another thread runs it: wait, then look again
        if done is not None:
            self.progress(f"{spec.case:40s} {spec.skill_id:20s} {spec.shape:8s} seed {spec.seed}: the run of "
                          f"'{done['case']}'")
            return result
        try:
            result = self._execute(spec)
        except BaseException:
            with self._lock:
                self._failed.add(spec.learning_key)
            raise
        finally:
            with self._lock:
                del self._in_flight[spec.learning_key]
            event.set()
        return result

    def _execute(self, spec: RunSpec) -> dict:
        started = time.perf_counter()
        weights, target, length = self._initial(spec)
        # Evaluations always verify a search by the insertion; the learning rollouts as set.
        context = RolloutContext(spec.library, spec.skill_id, shape=spec.shape, direction_deg=spec.direction_deg,
                                 partner_id=spec.partner_id, learning_yaml=self.settings.learning_yaml,
                                 sweep_search=spec.sweep_search)
        learning_context = replace(context, verification=self.settings.verification)
        hold = length if self.config.power.q_normalisation == "hold" else None
        recorder = _EvalRecorder(self.pool.map, hold_horizon=hold)
        learner = ALGORITHMS[spec.algorithm](CellRollout(learning_context), weights, target, length, seed=spec.seed,
                                             config=self.config, map_fn=recorder)
        # Policies at the paper's table rows (Theta_{row-1}), evaluated from eval_starts starts.
        snapshots = {}
        while not learner.converged_ and learner.iteration_ < self.settings.iterations:
            if spec.evaluates_rows and learner.iteration_ + 1 in TABLE2_ROWS[1:]:
                snapshots[learner.iteration_ + 1] = (learner.weights_.copy(), learner.target_.copy(), learner.length_)
            count = learner.stable_count_
            metrics = learner.iteration()
            if metrics.n_collected == 0:
                # The run goes on while no rollout comes in (it stops only on a streak of
                # iterations that collected and changed nothing), so that a late improvement
                # is still made; the reported convergence counts these (settled_iterations).
                learner.stable_count_, learner.converged_ = count, False
        history = []
        for m in learner.history_:
            row = m.to_dict()
            ev = recorder.evals.get(m.iteration, {})
            row["execution_steps"] = ev.get("steps")
            row["success"] = ev.get("success")
            row["return_rows"] = ev.get("return_rows")
            row["return_report"] = ev.get("return_report")
            row.update(recorder.explore.get(m.iteration, {}))
            history.append(row)
        stop = type(learner).stop_at_target
        initial_eval = self.evaluate(spec, context, weights, target, length, stop, hold)
        final_eval = self.evaluate(spec, context, learner.weights_, learner.target_, learner.length_, stop, hold)
        row_evals = {str(row): self.evaluate(spec, context, w, x, T, stop, hold) for row, (w, x, T) in snapshots.items()}
        result = {
            "key": spec.key, "learning_key": spec.learning_key, "case": spec.case, "algorithm": spec.algorithm,
            "skill_id": spec.skill_id,
            "skill_type": spec.skill_type, "shape": spec.shape, "direction_deg": spec.direction_deg,
            "seed": spec.seed, "init": spec.init, "partner_id": spec.partner_id, "sweep_search": spec.sweep_search,
            "iterations_run": learner.iteration_, "converged": bool(learner.converged_),
            "iterations_to_converge": settled_iterations([m.stable for m in learner.history_],
                                                         self.settings.patience),
            "initial_length": int(length), "final_length": int(learner.length_),
            "final_target": learner.target_.tolist(), "final_weights": learner.weights_.tolist(),
            "initial_eval": initial_eval, "final_eval": final_eval, "row_evals": row_evals,
            "history": history, "wall_s": round(time.perf_counter() - started, 1),
            "fingerprint": self.fingerprint,
            **({"sweep_fingerprint": self.sweep_fingerprint} if spec.sweep_search else {}),
        }
        with self._lock:
            self.cache[spec.key] = result
            self._store(result)
        self.progress(f"{spec.case:40s} {spec.skill_id:20s} {spec.shape:8s} seed {spec.seed}: "
                      f"{result['iterations_run']} it{' (converged)' if result['converged'] else ''}, J "
                      f"{initial_eval['return']:.3f} -> {final_eval['return']:.3f}, steps {initial_eval['steps']:.0f} -> "
                      f"{final_eval['steps']:.0f}, successes {initial_eval['successes']} -> {final_eval['successes']}, "
                      f"T {length} -> {learner.length_}, {result['wall_s']} s")
        return result

    def eval_seeds(self, spec: RunSpec) -> list[int]:
        """The start seeds of ``spec``'s evaluations (``eval_starts``, fixed by its learner seed)."""
        return [int(np.random.SeedSequence([spec.seed, 0xE7A1, j]).generate_state(1, np.uint32)[0])
                for j in range(self.settings.eval_starts)]

    def evaluate(self, spec: RunSpec, context: RolloutContext, weights, target, length: int,
                 stop_at_target: bool, hold_horizon: int | None = None) -> dict:
        """The noise-free policy from ``eval_starts`` starts fixed by the run's seed (the same
        starts for the initial and the final policy and for every case of that seed). "return" is
        the reported return (:func:`_reported_return`), "return_rows_mean" always the mean per row.
        An evaluation of the same policy in the same context from the same starts is run once."""
        seeds = self.eval_seeds(spec)
        weights, target = np.ascontiguousarray(weights, dtype=float), np.ascontiguousarray(target, dtype=float)
        key = (context, weights.shape, weights.tobytes(), target.tobytes(), int(length), bool(stop_at_target),
               hold_horizon, tuple(seeds))
        while True:
            with self._lock:
                known = self._evaluations.get(key)
                if known is None:
                    event = self._evaluations[key] = threading.Event()
                    break
            if isinstance(known, dict):
                return copy.deepcopy(known)
            known.wait()  # another thread runs it: wait, then look again (gone if it failed)
        try:
            result = self._evaluate(context, weights, target, length, stop_at_target, hold_horizon, seeds)
        except BaseException:
            with self._lock:
                del self._evaluations[key]
            event.set()
            raise
        with self._lock:
            self._evaluations[key] = result
        event.set()
        return copy.deepcopy(result)

    def _evaluate(self, context, weights, target, length, stop_at_target, hold_horizon, seeds) -> dict:
        requests = [RolloutRequest(weights=weights, exploration=None, length=int(length),
                                   target=target, seed=s, stop_at_target=stop_at_target,
                                   stop_tolerance=self.config.stop_tolerance, iteration=-1, index=j)
                    for j, s in enumerate(seeds)]
        outcomes = self.pool.map(CellRollout(context), requests)
        infos = [o.info for o in outcomes]
        ok_steps = [i.get("steps", 0) for i, o in zip(infos, outcomes) if o.reached_target]
        return {"return": float(np.mean([_reported_return(o, hold_horizon) for o in outcomes])),
                "return_rows_mean": float(np.mean([i["return_rows"] for i in infos])),
                "steps_success": float(np.mean(ok_steps)) if ok_steps else None,
                "per_start": [{"seed": i.get("seed"), "success": bool(o.reached_target), "steps": i.get("steps"),
                               "return": i.get("return_rows"), "status": i.get("status"),
                               "reason": str(i.get("reason", ""))[:120]} for i, o in zip(infos, outcomes)],
                "return_std": float(np.std([i["return_rows"] for i in infos])),
                "return_learner": float(np.mean([i["return_samples"] for i in infos])),
                "steps": float(np.mean([i.get("steps", 0) for i in infos])),
                "dmp_samples": float(np.mean([o.n_steps for o in outcomes])),
                "successes": f"{sum(bool(o.reached_target) for o in outcomes)}/{len(outcomes)}",
                "success_rate": float(np.mean([bool(o.reached_target) for o in outcomes])),
                "length": int(length), "starts": seeds}

    def run_many(self, specs: list[RunSpec]) -> list[dict]:
        """Run specs concurrently (dependencies, ``init`` naming another spec, run first)."""
        with self._lock:
            for spec in specs:
                self._specs.setdefault(spec.key, spec)
        pending = [s for s in dict.fromkeys(specs) if s.key not in self.cache]
        keys = {s.key for s in pending}
        first = [s for s in pending if s.init not in keys]
        later = [s for s in pending if s.init in keys]
        for group in (first, later):
            if group:
                # In-process map (1 worker): one Cell in this process, so one run at a time.
                threads = 1 if self.pool.workers <= 1 else max(1, min(len(group), 3 * self.pool.workers))
                with ThreadPoolExecutor(threads) as ex:
                    _wait_or_stop(self.pool, [ex.submit(self.run, spec) for spec in group])
        return [self.cache[s.key] for s in specs]

    def trials(self, library: str, skill_id: str, shape: str, direction: float, seeds: list[int],
               parameters: tuple | None = None, partner_id: str | None = None,
               partner_parameters: tuple | None = None, sweep_search: bool = False) -> list[dict]:
        """Noise-free pair executions (hole search ``skill_id`` or given parameters, then the
        library's insertion or given ``partner_parameters``, (weights, target, length)) from the
        starts of ``seeds``: success per trial. ``sweep_search``: a search whose tilt found no hole
        slides the peg sideways (:attr:`RolloutContext.sweep_search`)."""
        skill = self.library(library)[skill_id]
        w, x, T = parameters if parameters is not None else (skill.dmp.weights_, skill.target, skill.length)
        fn = CellRollout(RolloutContext(library, skill_id, shape=shape, direction_deg=direction,
                                        partner_id=partner_id, learning_yaml=self.settings.learning_yaml,
                                        sweep_search=sweep_search))
        # partner_parameters are converted and checked against the partner's DMP in the rollout.
        partner = None if partner_parameters is None else tuple(partner_parameters)
        requests = [RolloutRequest(weights=np.asarray(w), exploration=None, length=int(T), target=np.asarray(x),
                                   seed=int(s), stop_at_target=False, stop_tolerance=1e-3, iteration=0, index=0,
                                   partner=partner)
                    for s in seeds]
        return [dict(o.info, reached_target=bool(o.reached_target)) for o in self.pool.map(fn, requests)]


def _wait_or_stop(pool: RolloutPool, futures: list) -> list:
    """The futures' results in order. On any failure the pool is stopped first, so the other
    threads' maps end (:class:`~peghole_learner.rollouts.PoolStopped`) and their executor can
    shut down, and the failure raised is the first that is not such a consequence; on Ctrl-C
    (here, in the main thread) the same. The finished runs are in the cache for the next start."""
    try:
        done, _ = wait(futures, return_when=FIRST_EXCEPTION)
    except BaseException:
        _stop_all(pool, futures)
        raise
    if not any(f.exception() is not None for f in done):
        return [f.result() for f in futures]
    _stop_all(pool, futures)
    wait(futures)
    errors = [f.exception() for f in futures if not f.cancelled() and f.exception() is not None]
    raise next((e for e in errors if not isinstance(e, (PoolStopped, RunFailedElsewhere))), errors[0])


def _stop_all(pool: RolloutPool, futures: list) -> None:
    for f in futures:
        f.cancel()
    pool.stop()


# ============================================================================ summaries
_HISTORY_NAME = {"return": "return_report", "steps": "execution_steps", "success_rate": "success"}


def _value_at(result: dict, paper_iteration: int, name: str):
    """Value (``return``, ``steps`` or ``success_rate``) at the paper's 1-based iteration, and
    where it comes from: row 1 is the initial policy evaluated from ``eval_starts`` starts; a
    row inside the run is that iteration's single noise-free evaluation; a row past the run is
    the final policy evaluated from the same starts ("carried" if the run converged, else
    "last run")."""
    k = paper_iteration - 1
    if k == 0:
        return result["initial_eval"].get(name), "initial"
    row_eval = result.get("row_evals", {}).get(str(paper_iteration))
    if row_eval is not None:
        return row_eval.get(name), "row"
    if k < result["iterations_run"]:
        h = result["history"][k]
        if name == "steps_success":
            return (h["execution_steps"] if h["success"] else None), "run"
        value = h[_HISTORY_NAME[name]]
        return (float(bool(value)) if name == "success_rate" else value), "run"
    return result["final_eval"].get(name), ("carried" if result["converged"] else "last run")


def settled_iterations(stable: list[bool], patience: int) -> int | None:
    """Iterations to converge, judged over the whole run: the iterations up to and including
    the last one whose update changed Theta beyond the tolerances, plus the ``patience``
    unchanged ones that show it (the iteration at which a learner with that patience would
    have stopped; after it Theta did not change again). ``stable`` is each iteration's
    :attr:`~peghole_learner.self_learning.IterationMetrics.stable`: an iteration that
    collected nothing counts, its update reusing the same pool, once the run has collected a
    rollout (the paper's Theta_{k+1} = Theta_k). None (censored) when the run changed
    within its last ``patience`` iterations, or never collected a rollout."""
    if patience < 1:
        raise ValueError(f"patience must be at least 1, got {patience}")
    unstable = [k for k, flag in enumerate(stable) if not flag]
    settled = (unstable[-1] + 1 if unstable else 0) + int(patience)
    return settled if settled <= len(stable) else None


def _stats(values) -> dict:
    v = np.array([x for x in values if x is not None], dtype=float)
    if not len(v):
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "n": int(len(v))}


def _final(result: dict) -> dict:
    ev = result["final_eval"]
    return {"return": ev["return"], "steps": ev["steps"], "success": ev["success_rate"]}


def _initial(result: dict) -> dict:
    ev = result["initial_eval"]
    return {"return": ev["return"], "steps": ev["steps"], "success": ev["success_rate"]}


def _convergence(results: list[dict], budget: int) -> dict:
    its = [r["iterations_to_converge"] for r in results]
    censored = sum(v is None for v in its)
    values = [budget if v is None else v for v in its]
    s = _stats(values)
    return {"mean": s["mean"], "std": s["std"], "per_seed": its, "censored": censored,
            "text": (f"{s['mean']:.1f} +- {s['std']:.1f}" + (f" ({censored}/{len(its)} censored at >{budget})"
                                                            if censored else ""))}


def _fmt(x, digits=3):
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def _write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as handle:
        w = csv.DictWriter(handle, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in r.items()})


def _iteration_rows(results: list[dict]) -> list[dict]:
    rows = []
    for r in results:
        for h in r["history"]:
            rows.append({"case": r["case"], "algorithm": r["algorithm"], "skill_id": r["skill_id"],
                         "skill_type": r["skill_type"], "shape": r["shape"], "direction_deg": r["direction_deg"],
                         "seed": r["seed"], "init": r["init"], "iteration": h["iteration"],
                         "expected_return": h["expected_return"], "return_rows": h.get("return_rows"),
                         "execution_steps": h["execution_steps"],
                         "dmp_samples": h["steps"], "length_T": h["length"], "success": h["success"],
                         "reached_target": h["reached_target"], "rollout_return_mean": h["rollout_return_mean"],
                         "rollout_return_max": h["rollout_return_max"], "n_collected": h["n_collected"],
                         "rollout_return_rows": h.get("rollout_return_rows"),
                         "rollout_return_report": h.get("rollout_return_report"),
                         "rollout_execution_steps": h.get("rollout_execution_steps"),
                         "rollout_success": h.get("rollout_success"),
                         "weight_change": h["weight_change"], "length_change": h["length_change"],
                         "target_change": h["target_change"], "stable": h["stable"], "sigma_mean": h["sigma_mean"]})
    return rows


def _curves(results: list[dict], name: str, budget: int) -> np.ndarray:
    """(n_runs, budget) values per iteration, carried/held after the last iteration run."""
    out = np.full((len(results), budget), np.nan)
    for i, r in enumerate(results):
        vals = [h[name] if h[name] is not None else np.nan for h in r["history"]]
        out[i, :len(vals)] = vals
        out[i, len(vals):] = vals[-1] if vals else np.nan
    return out


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _band(ax, data: np.ndarray, color: str, label: str):
    x = np.arange(1, data.shape[1] + 1)
    mean = np.nanmean(data, axis=0)
    std = np.nanstd(data, axis=0)
    ax.plot(x, mean, color=color, lw=1.5, marker="o", ms=3, label=label)
    ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2)


def _evals(ax, results: list[dict], name: str, color: str, budget: int):
    """The initial (x = 1) and final (x = budget + 1) policies evaluated from several starts."""
    for x, key in ((1, "initial_eval"), (budget + 1, "final_eval")):
        v = np.array([r[key][name] for r in results], dtype=float)
        if len(v):
            ax.errorbar([x + (0.08 if key == "final_eval" else -0.08)], [v.mean()], yerr=[v.std()], color=color,
                        marker="s", ms=6, mfc="white", capsize=3, lw=1)


# ============================================================================ experiments
class Experiment:
    """Base: a run directory, a report, a result dict."""

    name = ""

    def __init__(self, runner: Runner, out: Path):
        self.runner = runner
        self.settings = runner.settings
        self.out = out
        out.mkdir(parents=True, exist_ok=True)

    def seeds(self):
        return [(i, self.settings.seed_of(i), _direction(i)) for i in range(self.settings.seeds)]

    def ipower_spec(self, skill_type: str, i: int, library: str | None = None, shape: str = "rect") -> RunSpec:
        library = library or self.settings.library
        return RunSpec("ipower", "ipower", library, _skill_for(self.runner, library, skill_type, _direction(i)),
                       shape, _direction(i), self.settings.seed_of(i))

    def header(self, title: str) -> list[str]:
        s = self.settings
        return [f"# {title}", "",
                f"Command: `peghole reproduce {self.name} --seeds {s.seeds} --seed {s.seed} --iterations "
                f"{s.iterations} --rollouts {s.rollouts} --workers {s.workers} --verification {s.verification} "
                f"--length-update {s.length_update} --library {s.library}`", "",
                f"Seeds {s.seed} .. {s.seed + s.seeds - 1} (run i starts toward "
                f"{', '.join(f'{d:.0f}' for d in DIRECTIONS)} deg [i % 4]). Library `{s.library}`.", "",
                "**Budget (scaled down from the paper's up to 300 iterations):** "
                f"at most {s.iterations} iterations of {s.rollouts} exploration rollout(s) each (+1 noise-free "
                f"evaluation {f'every {s.evaluate_every}' if s.evaluate_every else 'at iteration 0'}), the initial "
                "policy, the policies at rows 50/150/300 reached "
                f"and the final policy evaluated from {s.eval_starts} starts; the PoWER pool keeps the 10 best "
                f"rollouts of all iterations as in the paper; T update: {s.length_update}"
                f"{f', T explored +- {self.runner.config.length_exploration:g} T_k' if self.runner.config.length_exploration else ''}. "
                "Convergence test scaled with it (below). HMMs are not re-estimated after learning "
                "(Algorithm 2/3 line 15 is available through `SelfLearner.finish`, not needed for these numbers; "
                "skills are chosen by the staged direction, not by the classifier).", "",
                "## Definitions", "", DEFINITIONS, "",
                f"Convergence settings: weight_tolerance {s.weight_tolerance}, length_tolerance "
                f"{s.length_tolerance}, target_tolerance {s.target_tolerance}, patience {s.patience}; "
                f"stop tolerance (hole search, commanded tilt) {self.runner.config.stop_tolerance} rad; "
                f"q_normalisation {self.runner.config.power.q_normalisation} (target_hold "
                f"{self.runner.config.target_hold}); sigma0 {self.runner.config.sigma0} "
                f"x RMS of the weights.", ""]

    def finish(self, result: dict, report: list[str], rows: list[dict], summary: list[dict],
               runs: list[dict] | None = None) -> dict:
        _write_csv(self.out / "iterations.csv", rows)
        if runs:
            slim = [{k: v for k, v in r.items() if k not in ("final_weights", "fingerprint")} for r in runs]
            (self.out / "runs.json").write_text(json.dumps(slim, indent=1, default=str))
        _write_csv(self.out / "summary.csv", summary)
        result = {"experiment": self.name, "run_dir": str(self.out), **result}
        report += ["", "## Configuration", "", "```json",
                   json.dumps({"settings": self.settings.to_dict(), "learner": self.runner.config.to_dict()},
                              indent=1, default=str), "```", ""]
        (self.out / "report.md").write_text("\n".join(report))
        (self.out / "result.json").write_text(json.dumps(result, indent=1, default=str))
        return result


def _skill_for(runner: Runner, library: str, skill_type: str, direction: float) -> str:
    """The library's skill of a type nearest a direction."""
    lib = runner.library(library)
    sid = f"{skill_type}_{_tag(direction)}"
    if sid in lib.skills:
        return sid
    pool = [s for s in lib.of_type(skill_type) if s.direction_deg is not None]
    if not pool:
        raise ValueError(f"{library}: no {skill_type} skill with a direction")
    return min(pool, key=lambda s: abs((s.direction_deg - direction + 180.0) % 360.0 - 180.0)).skill_id


class Table2(Experiment):
    name = "table2"

    def specs(self):
        return [self.ipower_spec(t, i) for t in SKILL_TYPES for i, _, _ in self.seeds()]

    def run(self) -> dict:
        results = self.runner.run_many(self.specs())
        budget = self.settings.iterations
        out: dict = {}
        summary = []
        report = self.header("Table 2: expected return and execution time steps with iPoWER")
        report += ["## Result", "", "| skill | paper iteration | paper return | paper steps | our return (mean +- sd) "
                   "| our steps (mean +- sd) | our steps, successful rollouts | success rate | value taken at |",
                   "|---|---|---|---|---|---|---|---|---|"]
        for t in SKILL_TYPES:
            rs = [r for r in results if r["skill_type"] == t]
            out[t] = {}
            for p in TABLE2_ROWS:
                ret = [_value_at(r, p, "return") for r in rs]
                steps = [_value_at(r, p, "steps") for r in rs]
                ok_steps = _stats([_value_at(r, p, "steps_success")[0] for r in rs])
                succ = [_value_at(r, p, "success_rate")[0] for r in rs]
                sr, ss = _stats([v for v, _ in ret]), _stats([v for v, _ in steps])
                sources = sorted({src for _, src in ret})
                if sources == ["initial"]:
                    taken = f"initial policy, {self.settings.eval_starts} starts per seed"
                elif sources == ["row"]:
                    taken = f"policy of iteration {p - 1}, {self.settings.eval_starts} starts per seed"
                elif sources == ["run"]:
                    taken = f"iteration {p - 1}, 1 start per seed"
                else:
                    taken = (f"final policy ({'/'.join(sources)}; after {sorted({r['iterations_run'] for r in rs})} "
                             f"iterations), {self.settings.eval_starts} starts per seed")
                out[t][str(p)] = {"return_mean": sr["mean"], "return_std": sr["std"], "steps_mean": ss["mean"],
                                  "steps_std": ss["std"], "steps_success_mean": ok_steps["mean"],
                                  "steps_success_std": ok_steps["std"], "success_rate": _stats(succ)["mean"],
                                  "taken_at": taken, "paper_return": PAPER_TABLE2[t][p][0],
                                  "paper_steps": PAPER_TABLE2[t][p][1]}
                summary.append({"skill_type": t, "paper_iteration": p, **out[t][str(p)]})
                report.append(f"| {t} | {p} | {PAPER_TABLE2[t][p][0]} | {PAPER_TABLE2[t][p][1]} | "
                              f"{_fmt(sr['mean'])} +- {_fmt(sr['std'])} | {_fmt(ss['mean'], 1)} +- {_fmt(ss['std'], 1)} | "
                              f"{_fmt(ok_steps['mean'], 1)} +- {_fmt(ok_steps['std'], 1)} | "
                              f"{_fmt(out[t][str(p)]['success_rate'], 2)} | {taken} |")
            first, last = out[t]["1"], out[t]["300"]
            gain = None if first["return_mean"] is None or last["return_mean"] is None else \
                last["return_mean"] - first["return_mean"]
            ratio = None if not first["steps_mean"] or last["steps_mean"] is None else \
                last["steps_mean"] / first["steps_mean"]
            out[t]["goal"] = {"return_gain": gain, "steps_ratio": ratio,
                              "met": bool(gain is not None and ratio is not None and gain >= 0.15 and ratio <= 1 / 3)}
            out[t]["iterations_to_converge"] = _convergence(rs, budget)["text"]
            out[t]["final_length_T"] = _stats([r["final_length"] for r in rs])["mean"]
            out[t]["initial_length_T"] = _stats([r["initial_length"] for r in rs])["mean"]
        report += ["", "Goals (issue 6): return +0.15 from iteration 1 to 300 and steps at 300 <= 1/3 of steps at 1:"]
        for t in SKILL_TYPES:
            g = out[t]["goal"]
            report.append(f"- {t}: return gain {_fmt(g['return_gain'])}, steps ratio {_fmt(g['steps_ratio'], 2)}, "
                          f"T {_fmt(out[t]['initial_length_T'], 0)} -> {_fmt(out[t]['final_length_T'], 0)}, "
                          f"met: {g['met']}; iterations to converge {out[t]['iterations_to_converge']}")
        self.plot(results)
        report += ["", "![Table 2 curves](table2.png)", "",
                   "Per-seed values of every iteration: `iterations.csv`."]
        return self.finish(out, report, _iteration_rows(results), summary, results)

    def plot(self, results):
        plt = _plt()
        budget = self.settings.iterations
        fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
        for j, t in enumerate(SKILL_TYPES):
            rs = [r for r in results if r["skill_type"] == t]
            _band(axes[0, j], _curves(rs, "rollout_return_report", budget), "tab:red", "iPoWER (exploration rollouts)")
            _band(axes[1, j], _curves(rs, "rollout_execution_steps", budget), "tab:red", "iPoWER")
            _evals(axes[0, j], rs, "return", "tab:red", budget)
            _evals(axes[1, j], rs, "steps", "tab:red", budget)
            p = PAPER_TABLE2[t]
            axes[0, j].set_title(f"{t.replace('_', ' ')} (paper: {p[1][0]} -> {p[300][0]}, {p[1][1]} -> {p[300][1]} steps)",
                                 fontsize=9)
            axes[0, j].set_ylabel("expected return")
            axes[1, j].set_ylabel("execution time steps")
            axes[1, j].set_xlabel("iteration")
            axes[0, j].grid(alpha=0.3)
            axes[1, j].grid(alpha=0.3)
        fig.suptitle(f"iPoWER, mean +- sd over {self.settings.seeds} seeds; squares: initial and final policy from "
                     f"{self.settings.eval_starts} starts each", fontsize=9)
        fig.tight_layout()
        fig.savefig(self.out / "table2.png", dpi=110)
        plt.close(fig)


class Fig8(Experiment):
    name = "fig8"

    def specs(self):
        out = []
        for t in SKILL_TYPES:
            for i, _, _ in self.seeds():
                s = self.ipower_spec(t, i)
                out += [s, replace(s, case="power", algorithm="power")]
        return out

    def run(self) -> dict:
        results = self.runner.run_many(self.specs())
        out, summary = {}, []
        report = self.header("Figure 8: iPoWER against the original PoWER (fixed T)")
        report += ["The original PoWER here: the same update and pool, every rollout runs the full T_0 "
                   "(no stop signal), T never changes.", "", "## Result", "",
                   "| skill | algorithm | final return (mean +- sd) | final steps (mean +- sd) | final steps, successful "
                   "rollouts | initial return | initial steps | final success rate |", "|---|---|---|---|---|---|---|---|"]
        for t in SKILL_TYPES:
            out[t] = {}
            for case in ("ipower", "power"):
                rs = [r for r in results if r["skill_type"] == t and r["case"] == case]
                fr = _stats([_final(r)["return"] for r in rs])
                fs = _stats([_final(r)["steps"] for r in rs])
                fss = _stats([r["final_eval"].get("steps_success") for r in rs])
                ir = _stats([_initial(r)["return"] for r in rs])
                is_ = _stats([_initial(r)["steps"] for r in rs])
                ok = _stats([_final(r)["success"] for r in rs])["mean"]
                out[t][case] = {"final_return": fr["mean"], "final_return_std": fr["std"], "final_steps": fs["mean"],
                                "final_steps_std": fs["std"], "final_steps_successful": fss["mean"], "initial_return": ir["mean"], "initial_steps": is_["mean"],
                                "final_success_rate": ok}
                summary.append({"skill_type": t, "algorithm": case, **out[t][case]})
                report.append(f"| {t} | {case} | {_fmt(fr['mean'])} +- {_fmt(fr['std'])} | {_fmt(fs['mean'], 1)} +- "
                              f"{_fmt(fs['std'], 1)} | {_fmt(fss['mean'], 1)} | {_fmt(ir['mean'])} | {_fmt(is_['mean'], 1)} | {_fmt(ok, 2)} |")
            a, b = out[t]["ipower"], out[t]["power"]
            # Steps of successful rollouts when both have some (failures run to the horizon).
            key = "final_steps_successful" if None not in (a["final_steps_successful"], b["final_steps_successful"]) \
                else "final_steps"
            out[t]["ipower_fewer_steps_at_equal_or_better_return"] = bool(
                None not in (a[key], b[key], a["final_return"], b["final_return"])
                and a[key] < b[key] and a["final_return"] >= b["final_return"] - 1e-9)
        # Top-level keys the issue asks for: ipower / power with final_return and final_steps (both skills pooled).
        for case in ("ipower", "power"):
            rs = [r for r in results if r["case"] == case]
            out[case] = {"final_return": _stats([_final(r)["return"] for r in rs])["mean"],
                         "final_steps": _stats([_final(r)["steps"] for r in rs])["mean"],
                         "final_steps_successful": _stats([r["final_eval"].get("steps_success") for r in rs])["mean"]}
        report += ["", f"Both skills pooled: ipower {out['ipower']}, power {out['power']}.",
                   "Paper (Figure 8): iPoWER needs fewer execution time steps at similar returns.", "",
                   "![Figure 8](fig8.png)"]
        self.plot(results)
        return self.finish(out, report, _iteration_rows(results), summary, results)

    def plot(self, results):
        plt = _plt()
        budget = self.settings.iterations
        fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
        for j, t in enumerate(SKILL_TYPES):
            for case, color, label in (("ipower", "tab:red", "iPoWER"), ("power", "tab:blue", "PoWER")):
                rs = [r for r in results if r["skill_type"] == t and r["case"] == case]
                _band(axes[0, j], _curves(rs, "rollout_return_report", budget), color, label)
                _band(axes[1, j], _curves(rs, "rollout_execution_steps", budget), color, label)
                _evals(axes[0, j], rs, "return", color, budget)
                _evals(axes[1, j], rs, "steps", color, budget)
            axes[0, j].set_title(f"({'ab'[j]}) {t.replace('_', ' ')}", fontsize=10)
            axes[0, j].set_ylabel("return")
            axes[1, j].set_ylabel("execution time steps")
            axes[1, j].set_xlabel("iteration")
            axes[0, j].legend(fontsize=8)
            for ax in axes[:, j]:
                ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(self.out / "fig8.png", dpi=110)
        plt.close(fig)


class Fig9(Experiment):
    name = "fig9"
    CASES = (("hmm_only", "tab:olive", "HMM only (random DMP weights, iPoWER)"),
             ("dmp_only", "tab:blue", "DMP only (DMP of another direction, gPoWER)"),
             ("hmm_dmp", "tab:red", "HMM + DMP (iPoWER)"))

    def specs(self):
        out = []
        lib = self.settings.library
        for t in SKILL_TYPES:
            other = "peg_insertion" if t == "hole_search" else "hole_search"
            for i, seed, d in self.seeds():
                s = self.ipower_spec(t, i)
                wrong = _skill_for(self.runner, lib, t, _direction(i + 1))
                out += [s, replace(s, case="hmm_only", init="random"),
                        RunSpec("dmp_only", "gpower", lib, wrong, "rect", d, seed,
                                partner_id=_skill_for(self.runner, lib, other, d))]
        return out

    def run(self) -> dict:
        results = self.runner.run_many(self.specs())
        budget = self.settings.iterations
        out, summary = {}, []
        report = self.header("Figure 9: initial skills from HMM only, DMP only, HMM + DMP")
        report += ["Cases: **hmm_only** = the skill's target X^g and T, DMP weights drawn at random (normal, the RMS "
                   "of the learned weights per dimension), improved with iPoWER; **dmp_only** = without an HMM the "
                   "skill of the wrong direction (the next of the four, +90 deg) is used and generalised with gPoWER "
                   "from the true direction's starts; **hmm_dmp** = the skill of the true direction improved with "
                   "iPoWER (the Table 2 runs).", "", "## Result", "",
                   "| skill | case | final return (mean +- sd) | iterations to converge | initial return |",
                   "|---|---|---|---|---|"]

        def case_of(r):
            return "hmm_dmp" if r["case"] == "ipower" else r["case"]

        for t in SKILL_TYPES:
            out[t] = {}
            for case, _, _ in self.CASES:
                rs = [r for r in results if r["skill_type"] == t and case_of(r) == case]
                fr = _stats([_final(r)["return"] for r in rs])
                conv = _convergence(rs, budget)
                out[t][case] = {"final_return": fr["mean"], "final_return_std": fr["std"],
                                "iterations_to_converge": conv["mean"], "iterations_to_converge_text": conv["text"],
                                "initial_return": _stats([_initial(r)["return"] for r in rs])["mean"]}
                summary.append({"skill_type": t, "case": case, **out[t][case]})
                report.append(f"| {t} | {case} | {_fmt(fr['mean'])} +- {_fmt(fr['std'])} | {conv['text']} | "
                              f"{_fmt(out[t][case]['initial_return'])} |")
        for case, _, _ in self.CASES:
            rs = [r for r in results if case_of(r) == case]
            conv = _convergence(rs, budget)
            out[case] = {"final_return": _stats([_final(r)["return"] for r in rs])["mean"],
                         "iterations_to_converge": conv["mean"], "censored": conv["censored"]}
        report += ["", "Both skills pooled: " + ", ".join(f"{c}: {out[c]}" for c, _, _ in self.CASES),
                   "", "Paper (Figure 9): HMM + DMP reaches the highest return in the fewest iterations; DMP only "
                   "converges faster than HMM only.", "", "![Figure 9](fig9.png)"]
        self.plot(results, case_of)
        return self.finish(out, report, _iteration_rows(results), summary, results)

    def plot(self, results, case_of):
        plt = _plt()
        budget = self.settings.iterations
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
        for j, t in enumerate(SKILL_TYPES):
            for case, color, label in self.CASES:
                rs = [r for r in results if r["skill_type"] == t and case_of(r) == case]
                _band(axes[j], _curves(rs, "rollout_return_report", budget), color, label)
                _evals(axes[j], rs, "return", color, budget)
            axes[j].set_title(t.replace("_", " "), fontsize=10)
            axes[j].set_xlabel("iteration")
            axes[j].set_ylabel("expected return")
            axes[j].grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(self.out / "fig9.png", dpi=110)
        plt.close(fig)


def build_shape_library(shape: str, out_dir: Path, seed: int, per_direction: int = 4, self_reproductions: int = 1,
                        progress=None) -> str:
    """Initial skills for ``shape`` from demonstrations taught in process (for Table 3's
    improvement rows); reused if ``out_dir`` already holds a library."""
    from peghole_learner.skills import learn_initial_skills
    from peghole_learner.skills_cli import teach_demonstrations

    if (out_dir / "library.json").exists():
        return str(out_dir)
    if progress:
        progress(f"teaching {4 * per_direction} demonstrations on {shape} and learning its initial skills ...")
    demos = teach_demonstrations(shape, per_direction, seed, quiet=True)
    report = learn_initial_skills(demos, out_dir, seed=seed, self_reproductions=self_reproductions)
    (out_dir / "learn_report.json").write_text(json.dumps(report, indent=1, default=str))
    return str(out_dir)


class Table3(Experiment):
    name = "table3"

    def shape_library(self, shape: str) -> str:
        given = self.settings.shape_libraries.get(shape)
        if given:
            return given
        return build_shape_library(shape, self.out / "libraries" / shape, self.settings.seed,
                                   progress=self.runner.progress)

    def shape_libraries(self) -> dict:
        return {s: self.shape_library(s) for s in ("triangle", "star")}

    def specs(self):
        lib = self.settings.library
        specs = []
        libs = self.shape_libraries()
        for i, seed, d in self.seeds():
            rect = self.ipower_spec("hole_search", i)
            specs.append(rect)
            for shape in ("triangle", "star"):
                specs.append(replace(self.ipower_spec("hole_search", i, library=libs[shape], shape=shape),
                                     case=f"improve {shape}"))
                g = RunSpec(f"generalise {shape} from initial rect", "gpower", lib, rect.skill_id, shape, d, seed)
                specs += [g, replace(g, case=f"generalise {shape} from improved rect", init=rect.key)]
        return specs

    def run(self) -> dict:
        specs = self.specs()
        results = self.runner.run_many(specs)
        budget = self.settings.iterations

        def case_of(r):
            return "improve rect" if r["case"] == "ipower" else r["case"]

        report = self.header("Table 3: iterations to converge, improvement and generalisation")
        report += ["All rows learn the **hole search** (the skill that fails on new shapes; the paper: the insertion "
                   "skills work on every shape without RL). Improvement rows: iPoWER of the shape's own initial "
                   "skill (triangle and star skills learned here from demonstrations taught in process, 4 per "
                   "direction, 1 self-reproduction per cluster). Generalisation rows: gPoWER from the rectangle skill "
                   "of the same direction, initial or improved (the improved one is the final policy of the "
                   "'improve rect' run of the same seed), on the new shape; the verifying insertion is the "
                   "rectangle library's.", "", "## Result", "",
                   "| case | paper iterations | our iterations to converge (mean +- sd) | final return | initial return |",
                   "|---|---|---|---|---|"]
        rows, summary = [], []
        for case, paper in PAPER_TABLE3.items():
            rs = [r for r in results if case_of(r) == case]
            conv = _convergence(rs, budget)
            row = {"case": case, "iterations": conv["mean"], "iterations_std": conv["std"],
                   "censored": conv["censored"], "per_seed": conv["per_seed"], "paper_iterations": paper,
                   "final_return": _stats([_final(r)["return"] for r in rs])["mean"],
                   "initial_return": _stats([_initial(r)["return"] for r in rs])["mean"]}
            rows.append(row)
            summary.append(row)
            report.append(f"| {case} | {paper} | {conv['text']} | {_fmt(row['final_return'])} | "
                          f"{_fmt(row['initial_return'])} |")
        by = {r["case"]: r for r in rows}
        checks = {}
        for shape in ("triangle", "star"):
            a, b = by[f"generalise {shape} from improved rect"], by[f"generalise {shape} from initial rect"]
            checks[shape] = bool(a["iterations"] is not None and b["iterations"] is not None
                                 and a["iterations"] < b["iterations"])
        report += ["", f"Generalisation from improved skills converges in fewer iterations than from initial ones: "
                   f"{checks}", "", "![Table 3](table3.png)"]
        self.plot(rows)
        return self.finish({"rows": rows, "improved_faster": checks}, report, _iteration_rows(results), summary, results)

    def plot(self, rows):
        plt = _plt()
        fig, ax = plt.subplots(figsize=(10, 4))
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [r["paper_iterations"] for r in rows], 0.4, color="tab:gray", label="paper")
        ax.bar(x + 0.2, [r["iterations"] or 0 for r in rows], 0.4, yerr=[r["iterations_std"] or 0 for r in rows],
               color="tab:red", label=f"ours (budget {self.settings.iterations})")
        ax.set_xticks(x)
        ax.set_xticklabels([r["case"].replace(" from ", "\nfrom ") for r in rows], fontsize=7)
        ax.set_ylabel("iterations to converge")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        fig.savefig(self.out / "table3.png", dpi=110)
        plt.close(fig)


def failed_skill(trial: dict, plate_penetration_mm: float) -> str | None:
    """Which skill of a failed search + insertion trial failed, by where the search left the peg:
    ``"hole_search"`` when its lowest corner is no deeper than the plate lets a corner sink
    (``plate_penetration_mm``, the cell's allowed penetration: the whole peg on the plate, the
    hole not found), else ``"peg_insertion"`` (a corner in the hole, and the insertion did not
    take the peg in). None for a success."""
    if trial["reached_target"]:
        return None
    return "hole_search" if float(trial["corner_depth_mm"]) <= plate_penetration_mm else "peg_insertion"


def final_parameters(result: dict) -> tuple:
    """A learning run's final policy as :meth:`Runner.trials` takes it: (weights, target, length)."""
    return np.array(result["final_weights"]), np.array(result["final_target"]), int(result["final_length"])


def adopted(result: dict) -> bool:
    """Whether a generalisation run's new skill is used: its noise-free evaluation from the run's
    own starts (``eval_starts``, fixed by the learner seed, not the figure's trials) succeeds
    more often than the skill it was generalised from; on a tie the robot keeps the skill it
    has. gPoWER keeps the rollouts whose best reward beats the best so far, and an insertion's
    return can rise while it succeeds less (measured: hexagon d030, 4/4 -> 2/4 successes at J
    0.489 -> 0.493; eq. 9 weighs the push-back forces, which a peg resting on the plate does
    not feel), so a run can end worse than it began: the robot checks a new skill before it
    trusts it. A higher return on an equal evaluation is no such check (measured, 12-24: of the
    five skills `reproduce all --seeds 5` adopted that way the star's d300 insertion, 3/4 -> 3/4
    at J 0.465 -> 0.487, inserted 2 of the figure's 5 trials where its parent inserted 4; the
    other four did as well as their parents)."""
    before, after = result["initial_eval"], result["final_eval"]
    return float(after["success_rate"]) > float(before["success_rate"])


class Fig10_11(Experiment):
    name = "fig10_11"

    def check_searches_sliding(self, learned: dict, specs: dict) -> dict:
        """Drop from ``learned`` ((shape, direction, skill type) -> adopted run) every new search
        that does not also succeed more often than its parent executed as the figure's trials are
        (sliding, the insertion turned to the corner), from the run's own ``eval_starts`` starts
        (not the trials). Why: a search's run is Table 3's, learned and evaluated with the paper's
        tilt search (measured, 12-25: the triangle's d030 search, adopted on its own evaluation,
        inserted 3 of the figure's 5 trials where its parent inserted 4). Returns per checked key
        (parent successes, new successes, starts)."""
        checks = {}
        for key in [k for k in learned if k[2] == "hole_search"]:
            spec, run = specs[key], learned[key]
            seeds = self.runner.eval_seeds(spec)
            new = final_parameters(run)
            outcomes = [self.runner.trials(spec.library, spec.skill_id, spec.shape, spec.direction_deg, seeds,
                                           parameters, sweep_search=True) for parameters in (None, new)]
            parent, child = (sum(t["reached_target"] for t in o) for o in outcomes)
            checks[key] = (parent, child, len(seeds))
            if child <= parent:
                del learned[key]
        return checks

    def generalisation_spec(self, shape: str, j: int) -> RunSpec:
        """gPoWER of the initial rect hole search toward DIRECTIONS[j], learner seed seed + j: Table
        3's run i = j (direction i % 4, seed + i), so under `reproduce all` the triangle's and the
        star's are the runs Table 3 made."""
        d = DIRECTIONS[j]
        sid = _skill_for(self.runner, self.settings.library, "hole_search", d)
        return RunSpec(f"generalise {shape}", "gpower", self.settings.library, sid, shape, d, self.settings.seed_of(j))

    def insertion_generalisation_spec(self, shape: str, j: int) -> RunSpec:
        """gPoWER of the initial rect insertion toward DIRECTIONS[j] on ``shape`` (learner seed
        seed + j), each rollout staged by the rect library's hole search of that direction,
        sliding as in the figure's trials (a search whose tilt found no hole: RunSpec.sweep_search)."""
        d = DIRECTIONS[j]
        sid = _skill_for(self.runner, self.settings.library, "peg_insertion", d)
        return RunSpec(f"generalise {shape} insertion", "gpower", self.settings.library, sid, shape, d,
                       self.settings.seed_of(j), sweep_search=True)

    def run(self) -> dict:
        s = self.settings
        lib = s.library
        n = s.trials
        trial_seeds = [s.seed * 100000 + 7000 + i for i in range(n)]
        before, after, reach, tilt_only = {}, {}, {}, {}
        report = self.header("Figures 10 and 11: rectangle skills on other shapes, before and after gPoWER")
        # Before: the rectangle library's skills of the staged direction. With each trial, how far
        # its start has the peg over the hole (the most a search that only tilts can find; a cell
        # of its own: the pool's in-process cell may be running another experiment's rollout).
        from peghole_learner.skills import execution_config
        from peghole_sim_bridge.cell import Cell

        reach_cell = Cell()
        try:
            plate_mm = reach_cell.config.max_penetration_m * 1e3
            for shape in FIG10_SHAPES:
                before[shape], reach[shape], tilt_only[shape] = {}, {}, {}
                for j, d in enumerate(DIRECTIONS):
                    idx = [i for i in range(n) if i % 4 == j]
                    seeds = [trial_seeds[i] for i in idx]
                    sid = _skill_for(self.runner, lib, "hole_search", d)
                    # The robot's executions slide a search whose tilt found nothing (ExecutionConfig.
                    # search_sweep_distance); the paper's tilt search alone is reported beside them.
                    before[shape][d] = dict(zip(idx, self.runner.trials(lib, sid, shape, d, seeds, sweep_search=True)))
                    tilt_only[shape][d] = dict(zip(idx, self.runner.trials(lib, sid, shape, d, seeds)))
                    context = RolloutContext(lib, sid, shape=shape, direction_deg=d, learning_yaml=s.learning_yaml)
                    reach[shape][d] = dict(zip(idx, tilt_reach_mm(context, d, seeds, reach_cell)))
        finally:  # also on Ctrl-C or a failed trial: the cell's renderer and model go with it
            reach_cell.close()
        # Generalise the skill that failed: the search of every (shape, direction) with a trial
        # whose search did not find the hole, the insertion of every one with a trial whose
        # insertion missed a hole the search had found (Algorithm 1 generalises the skill whose
        # reaction is unfamiliar; the staged direction stands in for the classifier here).
        specs = {}
        for shape in FIG10_SHAPES:
            for j, d in enumerate(DIRECTIONS):
                failed = {failed_skill(r, plate_mm) for r in before[shape][d].values()}
                if "hole_search" in failed:
                    specs[(shape, d, "hole_search")] = self.generalisation_spec(shape, j)
                if "peg_insertion" in failed:
                    specs[(shape, d, "peg_insertion")] = self.insertion_generalisation_spec(shape, j)
        results = self.runner.run_many(list(specs.values()))
        runs = {k: self.runner.cache[spec.key] for k, spec in specs.items()}
        learned = {k: r for k, r in runs.items() if adopted(r)}
        in_use = self.check_searches_sliding(learned, specs)

        def params(r):
            return None if r is None else final_parameters(r)

        # After: the adopted new skills (the search's, the insertion's or both),
        # else the rectangle skills (the same outcome as before).
        summary, per_shape = [], {}
        for shape in FIG10_SHAPES:
            after[shape] = {}
            for d in DIRECTIONS:
                search, insertion = learned.get((shape, d, "hole_search")), learned.get((shape, d, "peg_insertion"))
                if search is None and insertion is None:
                    after[shape][d] = before[shape][d]
                    continue
                idx = sorted(before[shape][d])
                sid = _skill_for(self.runner, lib, "hole_search", d)
                res = self.runner.trials(lib, sid, shape, d, [trial_seeds[i] for i in idx], params(search),
                                         partner_parameters=params(insertion), sweep_search=True)
                after[shape][d] = dict(zip(idx, res))
            b = sum(r["reached_target"] for v in before[shape].values() for r in v.values())
            a = sum(r["reached_target"] for v in after[shape].values() for r in v.values())
            tilt = {dd: sum(m > 0.0 for m in reach[shape][dd].values()) for dd in DIRECTIONS}

            def count(table, dd):
                return f"{sum(r['reached_target'] for r in table[shape][dd].values())}/{len(table[shape][dd])}"

            b_tilt = sum(r["reached_target"] for v in tilt_only[shape].values() for r in v.values())
            slid = sum(bool(r.get("sweep_samples")) for v in before[shape].values() for r in v.values())
            per_shape[shape] = {"trials": n, "before_successes": int(b), "after_successes": int(a),
                                "before_tilt_only_successes": int(b_tilt), "before_slid_searches": int(slid),
                                "tilt_reachable_trials": int(sum(tilt.values())),
                                "per_direction_tilt_reachable": {f"{dd:.0f}": f"{tilt[dd]}/{len(reach[shape][dd])}"
                                                                 for dd in DIRECTIONS},
                                "before_failures": {k: sum(failed_skill(r, plate_mm) == k for v in
                                                           before[shape].values() for r in v.values())
                                                    for k in SKILL_TYPES},
                                "generalised_searches": [d for d in DIRECTIONS if (shape, d, "hole_search") in runs],
                                "generalised_insertions": [d for d in DIRECTIONS if (shape, d, "peg_insertion") in runs],
                                "adopted_searches": [d for d in DIRECTIONS if (shape, d, "hole_search") in learned],
                                "search_checks_sliding": {f"{k[1]:.0f}": f"{p}/{n} -> {c}/{n}"
                                                          for k, (p, c, n) in in_use.items() if k[0] == shape},
                                "adopted_insertions": [d for d in DIRECTIONS if (shape, d, "peg_insertion") in learned],
                                "per_direction_before": {f"{d:.0f}": count(before, d) for d in DIRECTIONS},
                                "per_direction_after": {f"{d:.0f}": count(after, d) for d in DIRECTIONS}}
            summary.append({"shape": shape, **per_shape[shape]})
        report += [f"{n} trials per shape (trial i toward {', '.join(f'{d:.0f}' for d in DIRECTIONS)} deg [i % 4], "
                   "5-10 mm from the hole with the vision error), the rectangle library's hole search of the staged "
                   "direction followed by its insertion. A failed trial is put down to the search when it left the "
                   f"whole peg on the plate (its lowest corner <= {plate_mm:g} mm deep, the plate's allowed "
                   "penetration), else to the insertion (a corner was in the hole). The skill that failed is "
                   "generalised with gPoWER from the initial rectangle skill, per (shape, direction) with such a "
                   f"failure (learner seed {s.seed} + j toward direction j; the searches' runs are Table 3's "
                   "'generalise ... from initial rect'; an insertion's rollouts are staged by the rectangle "
                   "search, sliding as in the trials). A new skill is adopted when its noise-free evaluation from the run's own "
                   f"{s.eval_starts} starts (not these trials) succeeds more often than its parent's (on a tie the "
                   "rectangle skill stays); a new search, whose run learned and was evaluated with the paper's tilt "
                   "search, must also do better from those starts executed as here (sliding, its insertion turned "
                   "to the corner): 'search checks' shows parent -> new; 'after' reruns "
                   "the same trials with the adopted skills of those directions. "
                   "'Tilt-reachable': trials whose start has a corner of the peg's bottom (a vertex of its convex "
                   "hull) over the hole opening; from any other start no tilt puts a corner into the hole, so the "
                   "hole search (rotation only, position held: the paper's Table 1) cannot find it, learned or "
                   "not. The robot's executions here therefore slide the still tilted peg sideways when its "
                   "search ended with no corner in the hole (the executor judges it from its kinematics and the "
                   "peg's outline: `ExecutionConfig.search_sweep_distance`, up to 6 mm to each side) until a "
                   "corner drops in; 'slid' counts those searches. Given the outline, their insertion also turns "
                   "the skill's sideways push and tilt about the vertical toward the vertex that is in the hole "
                   f"when it lies {execution_config().corner_align_deg:g} degrees or more from the side the skill's "
                   "tilt lowers "
                   "(`ExecutionConfig.corner_align_deg`; a skill learned on the rectangle leans toward the "
                   "rectangle's corner). 'Tilt only' is the same trials with the paper's search alone and no "
                   "outline. Apart from the insertion runs generalised here, which are staged by the sliding "
                   "search, the learning's rollouts never get the outline.", "", "## Result", "",
                   "| shape | trials | tilt-reachable | before, tilt only | before successes (slid) | "
                   "failed searches / insertions before | "
                   "after successes | generalised searches (adopted) | search checks, sliding | "
                   "generalised insertions (adopted) | "
                   "tilt-reachable per direction | before per direction | after per direction |",
                   "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for shape, v in per_shape.items():
            def dirs(key):
                ran = ", ".join(f"{d:.0f}" for d in v[f"generalised_{key}"]) or "-"
                return f"{ran} ({', '.join(f'{d:.0f}' for d in v[f'adopted_{key}']) or '-'})"

            report.append(f"| {shape} | {v['trials']} | {v['tilt_reachable_trials']} | "
                          f"{v['before_tilt_only_successes']} | {v['before_successes']} ({v['before_slid_searches']}) | "
                          f"{v['before_failures']['hole_search']} / {v['before_failures']['peg_insertion']} | "
                          f"{v['after_successes']} | {dirs('searches')} | "
                          f"{', '.join(f'{d}: {c}' for d, c in v['search_checks_sliding'].items()) or '-'} | "
                          f"{dirs('insertions')} | "
                          f"{v['per_direction_tilt_reachable']} | "
                          f"{v['per_direction_before']} | {v['per_direction_after']} |")
        goal = all(v["after_successes"] >= math.ceil(0.95 * n) for v in per_shape.values())
        n_adopted = sum(len(v["adopted_searches"]) + len(v["adopted_insertions"]) for v in per_shape.values())
        n_runs = sum(len(v["generalised_searches"]) + len(v["generalised_insertions"]) for v in per_shape.values())
        report += ["", f"Goal (every shape >= 19 of 20 after gPoWER): {goal}. New skills adopted: {n_adopted} of "
                   f"{n_runs} generalised" + ("" if n_adopted else
                                             " (so 'after' is 'before': what the rectangle skills do here they do "
                                             "through the executor's use of the peg's outline, the slide and the "
                                             "turn to the corner, not through gPoWER; 'before, tilt only' is the "
                                             "paper's execution)") + ".", "",
                   "Paper: Figure 10, the rectangle skills work on pentagon and hexagon (and some triangle/star "
                   "cases); Figure 11a, failures on triangle and star when finding the hole's direction; Figure 11b, "
                   "solved after gPoWER.", "", "![Figures 10 and 11](fig10_11.png)"]
        trial_rows = [{"phase": phase, "shape": shape, "direction_deg": d, "trial": i,
                       "tilt_reach_mm": reach[shape][d][i],
                       "failed_skill": failed_skill(r, plate_mm) or "", **{k: v for k, v in r.items()}}
                      for phase, table in (("before", before), ("after", after), ("before_tilt_only", tilt_only))
                      for shape in table
                      for d in table[shape] for i, r in table[shape][d].items()]
        _write_csv(self.out / "trials.csv", trial_rows)
        self.plot(per_shape)
        return self.finish({"shapes": per_shape, "goal_met": goal}, report, _iteration_rows(results), summary, results)

    def plot(self, per_shape):
        plt = _plt()
        fig, ax = plt.subplots(figsize=(7, 3.8))
        shapes = list(per_shape)
        x = np.arange(len(shapes))
        ax.bar(x - 0.27, [per_shape[s]["before_tilt_only_successes"] for s in shapes], 0.27, color="silver",
               label="rectangle skills, tilt search only (the paper's execution)")
        ax.bar(x, [per_shape[s]["before_successes"] for s in shapes], 0.27, color="tab:gray",
               label="rectangle skills, with the outline: slide and turn (before)")
        ax.bar(x + 0.27, [per_shape[s]["after_successes"] for s in shapes], 0.27, color="tab:green",
               label="after gPoWER")
        ax.axhline(self.settings.trials, color="k", lw=0.8, ls="--")
        ax.set_xticks(x)
        ax.set_xticklabels(shapes)
        ax.set_ylabel(f"successes of {self.settings.trials}")
        ax.set_ylim(0, 1.6 * self.settings.trials)  # room above the bars for the legend
        ax.legend(fontsize=8, loc="upper center", ncol=1)
        fig.tight_layout()
        fig.savefig(self.out / "fig10_11.png", dpi=110)
        plt.close(fig)


class Landscape(Experiment):
    """Not a result of the paper: the return of every initial skill when only its length T changes
    (:mod:`peghole_learner.length_landscape`), to read Table 2 with. Not part of ``all``."""

    name = "landscape"

    def run(self) -> dict:
        from peghole_learner import length_landscape as ll

        s, config = self.settings, self.runner.config
        lib = s.library
        seeds = [s.seed * 100000 + 9000 + i for i in range(s.eval_starts)]
        hold = config.target_hold == "measured" and config.power.q_normalisation == "hold"
        rows = []
        for skill_type in SKILL_TYPES:
            for d in DIRECTIONS:
                sid = _skill_for(self.runner, lib, skill_type, d)
                skill = self.runner.library(lib)[sid]
                requests = ll.length_requests(skill, seeds, min_length=config.min_length,
                                              stop_tolerance=config.stop_tolerance, hold_until=hold)
                context = RolloutContext(lib, sid, shape="rect", direction_deg=d, learning_yaml=s.learning_yaml,
                                         verification=s.verification)
                self.runner.progress(f"landscape {sid}: {len(requests)} rollouts")
                outcomes = self.runner.pool.map(CellRollout(context), [r for _, _, r in requests])
                rows += ll.landscape_rows(skill, requests, outcomes, config.power.q_normalisation)
        summary = ll.summarise(rows)
        ll.plot(rows, self.out / "landscape.png", _plt())
        _write_csv(self.out / "landscape.csv", rows)
        report = ["# Return against length: the initial skills with only T changed", "",
                  f"Command: `peghole reproduce landscape --seed {s.seed} --eval-starts {s.eval_starts} --workers "
                  f"{s.workers} --verification {s.verification} --library {lib}`", "",
                  "Not a figure of the paper. Each skill's initial DMP (weights unchanged) time-scaled to T = f T_0, "
                  f"f in {', '.join(f'{f:.2f}' for f in ll.FRACTIONS)}, noise-free, from {s.eval_starts} random "
                  "starts toward its direction, with iPoWER's stop signal, scored as the learner scores a rollout "
                  f"(reward to go over the horizon T_0, q_normalisation {config.power.q_normalisation}, target_hold "
                  f"{config.target_hold}). iPoWER can raise the return by shortening T only where it is higher "
                  "below T_0; Table 2's rise of the return must otherwise come from the path.", "",
                  "## Summary (mean over the four directions)", "",
                  "| skill type | return at T_0 | return by T / T_0 | steps by T / T_0 | best T / T_0 | "
                  "gain from length alone |", "|---|---|---|---|---|---|"]
        for t, v in summary.items():
            report.append(f"| {t} | {v['return_at_T0']} | {v['return_by_fraction']} | {v['steps_by_fraction']} | "
                          f"{v['best_fraction']} | {v['best_gain']:+.4f} |")
        report += ["", "## Per skill and length", "",
                   "| skill | T | T / T_0 | return (mean +- sd) | last reward | steps | reached | max tilt lag (rad) |",
                   "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lag = "-" if r["max_setpoint_lag_rad"] is None else r["max_setpoint_lag_rad"]
            report.append(f"| {r['skill_id']} | {r['T']} | {r['T_over_T0']} | {r['return_mean']} +- {r['return_sd']} | "
                          f"{r['last_reward_mean']} | {r['steps_mean']} | {r['reached']}/{r['starts']} | {lag} |")
        report += ["", "![return against T / T_0](landscape.png)", "", "## Configuration", "", "```json",
                   json.dumps({"settings": s.to_dict(), "learner": config.to_dict(), "start_seeds": seeds},
                              indent=1, default=str), "```", ""]
        (self.out / "report.md").write_text("\n".join(report))
        result = {"experiment": self.name, "run_dir": str(self.out), "skill_types": summary, "rows": rows}
        (self.out / "result.json").write_text(json.dumps(result, indent=1, default=str))
        return result


EXPERIMENT_CLASSES = {"table2": Table2, "fig8": Fig8, "fig9": Fig9, "table3": Table3, "fig10_11": Fig10_11,
                      "landscape": Landscape}


# ============================================================================ entry points
def _progress(quiet: bool):
    started = time.perf_counter()

    def say(msg: str) -> None:
        if not quiet:
            print(f"[{time.perf_counter() - started:7.1f} s] {msg}", file=sys.stderr, flush=True)

    return say


def _default_library(out: Path, seed: int, progress) -> str:
    """No --library: teach and learn a rectangle library into the run directory."""
    from peghole_learner.skills import learn_initial_skills
    from peghole_learner.skills_cli import teach_demonstrations

    lib = out / "library"
    if not (lib / "library.json").exists():
        progress("no --library: teaching 16 rectangle demonstrations and learning the initial skills ...")
        demos = teach_demonstrations("rect", 4, seed, quiet=True)
        learn_initial_skills(demos, lib, seed=seed, self_reproductions=2)
    return str(lib)


def _run_all_at_once(runner: Runner, exps: dict) -> dict:
    """The learning runs of table2, fig8, fig9 and table3 and the whole of fig10_11 (trials, its
    gPoWER runs, trials), all in the pool at once, so the workers never wait for the slowest run
    of one phase; table3's runs join as soon as its shape libraries are built (here, in the main
    thread, where Ctrl-C reaches the build). Returns fig10_11's result. Results do not depend on
    the order (every rollout is seeded by its request). With one worker everything runs in turn
    (the rollouts then run in this process, on its one Cell)."""
    pool = runner.pool
    shared = exps["table2"].specs() + exps["fig8"].specs() + exps["fig9"].specs()

    def fig10_11():
        started = time.perf_counter()
        result = exps["fig10_11"].run()
        result["wall_time_s"] = round(time.perf_counter() - started, 1)
        return result

    if pool.workers <= 1:
        runner.run_many(shared)
        runner.run_many(exps["table3"].specs())
        return fig10_11()
    with ThreadPoolExecutor(3) as ex:
        jobs = []
        try:
            jobs = [ex.submit(fig10_11), ex.submit(runner.run_many, shared)]
            table3 = exps["table3"].specs()  # builds the shape libraries first
            jobs.append(ex.submit(runner.run_many, table3))
        except BaseException:
            _stop_all(pool, jobs)
            raise
        return _wait_or_stop(pool, jobs)[0]


def reproduce(experiment: str, settings: Settings) -> dict:
    """Run one experiment (or ``all``) and return its JSON result."""
    if experiment not in EXPERIMENTS + EXTRA_EXPERIMENTS + ("all",):
        raise ValueError(f"unknown experiment {experiment!r}; choose from "
                         f"{', '.join(EXPERIMENTS + EXTRA_EXPERIMENTS + ('all',))}")
    started = time.perf_counter()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(settings.out) if settings.out else Path("runs") / f"{experiment}-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    progress = _progress(settings.quiet)
    if not settings.library:
        settings.library = _default_library(out, settings.seed, progress)
    if not (Path(settings.library) / "library.json").exists():
        raise FileNotFoundError(f"no skill library at {settings.library}")
    names = EXPERIMENTS if experiment == "all" else (experiment,)
    results = {}
    with RolloutPool(settings.workers) as pool:
        runner = Runner(settings, pool, progress, cache_dir=out / "cache")
        exps = {name: EXPERIMENT_CLASSES[name](runner, out / name if experiment == "all" else out) for name in names}
        overlapped = {}
        if experiment == "all":
            t0 = time.perf_counter()
            progress("--- shared learning runs of table2, fig8, fig9, table3, with fig10_11 alongside")
            overlapped["fig10_11"] = _run_all_at_once(runner, exps)
            progress(f"learning runs and fig10_11 done in {time.perf_counter() - t0:.0f} s")
        for name in names:
            if name in overlapped:
                results[name] = overlapped[name]
                continue
            t0 = time.perf_counter()
            progress(f"--- {name}")
            results[name] = exps[name].run()
            results[name]["wall_time_s"] = round(time.perf_counter() - t0, 1)
        busy = {"rollouts": pool.items_done, "worker_busy_s": round(pool.busy_s, 1),
                "utilisation": round(pool.utilisation(), 3)}
    wall = round(time.perf_counter() - started, 1)
    if experiment == "all":
        lines = ["# Reproduction of the paper's Section 3.3 (all experiments)", "",
                 f"Wall time {wall} s on {settings.workers} workers; seeds {settings.seeds}; {busy['rollouts']} "
                 f"rollouts, the workers busy {100 * busy['utilisation']:.0f} % of the time.", ""]
        for name in names:
            when = "from the start, alongside the learning runs" if name in overlapped else "after the learning runs"
            lines.append(f"- [{name}]({name}/report.md): {results[name]['wall_time_s']} s {when}")
        (out / "report.md").write_text("\n".join(lines) + "\n")
        result = {"experiment": "all", "run_dir": str(out), **results, "wall_time_s": wall, "pool": busy}
        (out / "result.json").write_text(json.dumps(result, indent=1, default=str))
        return result
    result = results[experiment]
    result["wall_time_s"] = wall
    result["pool"] = busy
    return result


def bench_rollouts(n_rollouts: int = 8, workers_list=(1, 2), library: str | None = None, seed: int = 0,
                   progress=None) -> dict:
    """Rollouts per second in process with 1 and 2 workers (noise-free pairs: hole search +
    insertion, the four directions in turn, half learning the search and half the insertion)
    and whether every worker count gives identical outcomes."""
    from peghole_learner.library import SkillLibrary

    lib = SkillLibrary.load(library)
    jobs = []
    for i in range(n_rollouts):
        d = DIRECTIONS[i % 4]
        skill_type = SKILL_TYPES[(i // 4) % 2]
        sid = f"{skill_type}_{_tag(d)}"
        if sid not in lib.skills:
            sid = min(lib.of_type(skill_type), key=lambda s: abs((s.direction_deg or 0) - d)).skill_id
        sk = lib[sid]
        jobs.append((CellRollout(RolloutContext(str(library), sid)),
                     RolloutRequest(weights=sk.dmp.weights_, exploration=None, length=sk.length, target=sk.target,
                                    seed=seed * 1000 + i, stop_at_target=True, stop_tolerance=1e-3,
                                    iteration=0, index=0)))
    out = {"rollouts": n_rollouts, "library": str(library), "cpu_count": os.cpu_count(),
           "rollout": "hole search + insertion from a random 5-10 mm start (one of them the learned skill)"}
    reference = None
    for w in workers_list:
        t0 = time.perf_counter()
        with RolloutPool(w) as pool:
            # Warm up every worker (process start, imports, Cell, library) outside the timing.
            warm = [(f, replace(r, seed=r.seed + 10**6)) for f, r in jobs[: max(1, w)]]
            pool.map(_bench_call, warm)
            startup = time.perf_counter() - t0
            t1 = time.perf_counter()
            outcomes = pool.map(_bench_call, jobs)
            elapsed = time.perf_counter() - t1
        summary = [(o.n_steps, bool(o.reached_target), float(np.sum(o.rewards))) for o in outcomes]
        identical = None if reference is None else summary == reference
        reference = reference or summary
        out[f"workers_{w}"] = {"rollouts_per_s": round(n_rollouts / elapsed, 3), "wall_s": round(elapsed, 2),
                               "startup_s": round(startup, 2),
                               "steps_per_s": round(sum(o.info.get("steps", 0) + o.info.get("search_steps", 0)
                                                        + o.info.get("insertion_steps", 0) for o in outcomes) / elapsed, 1),
                               "identical_to_1_worker": identical}
        if progress:
            progress(f"{w} worker(s): {out[f'workers_{w}']}")
    keys = [f"workers_{w}" for w in workers_list]
    if len(keys) > 1:
        out["speedup"] = round(out[keys[-1]]["rollouts_per_s"] / out[keys[0]]["rollouts_per_s"], 2)
    out["deterministic"] = all(out[k]["identical_to_1_worker"] in (None, True) for k in keys)
    return out


def _bench_call(job):
    fn, request = job
    return fn(request)


# ============================================================================ CLI
def _settings_from_args(args) -> Settings:
    shape_libraries = {}
    for item in args.shape_library or []:
        if "=" not in item:
            raise ValueError(f"--shape-library wants SHAPE=PATH, got {item!r}")
        k, v = item.split("=", 1)
        shape_libraries[k] = v
    return Settings(library=args.library, seeds=args.seeds, seed=args.seed, iterations=args.iterations,
                    rollouts=args.rollouts, workers=args.workers, out=args.out, learning_yaml=args.learning_config,
                    stop_tolerance=args.stop_tolerance, weight_tolerance=args.weight_tolerance,
                    length_tolerance=args.length_tolerance, target_tolerance=args.target_tolerance,
                    patience=args.patience, q_normalisation=args.q_normalisation, trials=args.trials,
                    eval_starts=args.eval_starts, evaluate_every=args.evaluate_every, length_update=args.length_update,
                    shape_libraries=shape_libraries, verification=args.verification,
                    length_exploration=args.length_exploration, quiet=args.quiet)


def _summary_text(result: dict) -> str:
    name = result.get("experiment")
    lines = [f"{name}: {result.get('run_dir')} ({result.get('wall_time_s')} s)"]
    if name == "all":
        for k in EXPERIMENTS:
            if k in result:
                lines.append(_summary_text(result[k]))
        return "\n".join(lines)
    if name == "table2":
        for t in SKILL_TYPES:
            lines.append("  " + t + ": " + "; ".join(
                f"it {p}: J {_fmt(result[t][str(p)]['return_mean'])} steps {_fmt(result[t][str(p)]['steps_mean'], 1)}"
                for p in TABLE2_ROWS))
    elif name in ("fig8", "fig9"):
        for t in SKILL_TYPES:
            lines.append(f"  {t}: {json.dumps(result[t], default=str)}")
    elif name == "table3":
        for r in result["rows"]:
            lines.append(f"  {r['case']:42s} {_fmt(r['iterations'], 1)} (paper {r['paper_iterations']})")
    elif name == "landscape":
        for t, v in result["skill_types"].items():
            lines.append(f"  {t}: return at T0 {v['return_at_T0']}, by T/T0 {v['return_by_fraction']}, steps "
                         f"{v['steps_by_fraction']}, best gain from length alone {v['best_gain']:+.4f} at "
                         f"{v['best_fraction']}")
    elif name == "fig10_11":
        for s, v in result["shapes"].items():
            lines.append(f"  {s:9s} before {v['before_successes']}/{v['trials']} (tilt only "
                         f"{v['before_tilt_only_successes']}) after {v['after_successes']}/{v['trials']}")
    return "\n".join(lines)


def cmd_reproduce(args) -> dict:
    result = reproduce(args.experiment, _settings_from_args(args))
    if not args.json:
        print(_summary_text(result))
    return result


def cmd_bench_rollouts(args) -> dict:
    progress = _progress(args.quiet)
    library = args.library
    if not library:
        out = Path(args.out or Path("runs") / f"bench-rollouts-{time.strftime('%Y%m%d-%H%M%S')}")
        library = _default_library(out, 0, progress)
    workers = tuple(int(w) for w in str(args.workers).split(","))
    result = bench_rollouts(args.rollouts, workers, library, args.seed, progress)
    if not args.json:
        for w in workers:
            print(f"{w} worker(s): {result[f'workers_{w}']['rollouts_per_s']} rollouts/s")
    return result


def _add_bench(sub) -> None:
    bench = sub.choices.get("bench")
    if bench is None:
        bench = sub.add_parser("bench", help="benchmarks that print figures (JSON)")
        bench.add_subparsers(dest="action", metavar="WHAT", required=True)
    action = next(a for a in bench._actions if isinstance(a, argparse._SubParsersAction))
    bp = action.add_parser("rollouts", help="self-learning rollouts per second in process with 1 and 2 workers",
                           description="Noise-free rollouts (hole search + insertion on the MuJoCo cell) through "
                           "the process pool of peghole_learner.rollouts, timed after the workers are warm; also "
                           "checks that every worker count gives identical outcomes.")
    bp.add_argument("--library", default=None, help="skill library (default: teach and learn one, ~2 min)")
    bp.add_argument("--rollouts", type=int, default=8)
    bp.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    bp.add_argument("--seed", type=int, default=0)
    bp.add_argument("--out", default=None, help="where to build the library when --library is not given")
    bp.add_argument("--quiet", action="store_true")
    bp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    bp.set_defaults(func=cmd_bench_rollouts)


def add_parser(sub) -> None:
    """Register ``peghole reproduce`` and ``peghole bench rollouts`` (call after ``bench`` exists)."""
    rp = sub.add_parser(
        "reproduce", help="the paper's Section 3.3 results (Table 2, Figures 8-11, Table 3) on the simulated cell",
        description="Runs iPoWER/gPoWER in process on the MuJoCo cell (rollouts in parallel worker processes, "
        "deterministic for a seed whatever the worker count) and writes a run directory with CSV, PNG plots and "
        "a markdown report beside the paper's numbers. The budget is scaled down from the paper's 300 iterations "
        "(see --iterations, --rollouts); the report states it.")
    rp.add_argument("experiment", choices=EXPERIMENTS + EXTRA_EXPERIMENTS + ("all",),
                    help="a result of the paper, all of them, or `landscape` (not in all): the initial skills' return "
                    "against their length T alone, what iPoWER's shortening can gain")
    rp.add_argument("--library", default=None, help="rectangle skill library (default: teach and learn one)")
    rp.add_argument("--seeds", type=int, default=5, help="learning runs per case (seed, seed+1, ...)")
    rp.add_argument("--seed", type=int, default=0, help="first seed")
    rp.add_argument("--iterations", type=int, default=60, help="iterations per learning run (the paper: up to 300)")
    rp.add_argument("--rollouts", type=int, default=1, help="exploration rollouts per iteration (Kober's PoWER: 1)")
    rp.add_argument("--evaluate-every", type=int, default=0, metavar="N",
                    help="a noise-free rollout of the current policy every N iterations (iterations.csv's "
                    "execution_steps, return_report; curves and table rows do not use them); default 0: at iteration "
                    "0 only, where gPoWER takes r(T_0) from it")
    rp.add_argument("--length-update", choices=list(LENGTH_UPDATES), default="guarded",
                    help="iPoWER's T_{k+1}: guarded (default) = this iteration's stop step (Algorithm 2) only if that "
                    "rollout is among the best the update used; iteration = Algorithm 2 as printed; pool = the "
                    "pool's return-weighted mean")
    rp.add_argument("--workers", type=int, default=2, help="worker processes for the rollouts")
    rp.add_argument("--out", default=None, help="run directory (default runs/<experiment>-<timestamp>); the same "
                    "--out again resumes an interrupted run (finished learning runs are kept in OUT/cache)")
    rp.add_argument("--trials", type=int, default=20, help="fig10_11: trials per shape")
    rp.add_argument("--eval-starts", type=int, default=4,
                    help="starts from which the initial and the final policy of every run are evaluated")
    rp.add_argument("--shape-library", action="append", metavar="SHAPE=PATH",
                    help="table3: initial skills of triangle/star (default: taught and learned in the run directory)")
    rp.add_argument("--learning-config", default=None, help="learning YAML (default config/learning.yaml)")
    rp.add_argument("--stop-tolerance", type=float, default=None,
                    help="hole-search stop margin on the commanded tilt, rad (default the config's 0.001)")
    rp.add_argument("--weight-tolerance", type=float, default=0.001, help="convergence: relative weight change")
    rp.add_argument("--length-tolerance", type=int, default=0, help="convergence: |T change| in samples")
    rp.add_argument("--target-tolerance", type=float, default=0.002, help="convergence: target change (state units)")
    rp.add_argument("--patience", type=int, default=10, help="convergence: consecutive stable iterations")
    rp.add_argument("--length-exploration", type=float, default=None,
                    help="iPoWER: explore T_k +- this fraction of it, the T update following the return both ways "
                    "(<= T_0); default the config's 0: Algorithm 2 as printed")
    rp.add_argument("--q-normalisation", choices=["mean", "hold"], default=None,
                    help="PoWER's return scale (default the config's)")
    rp.add_argument("--verification", choices=list(VERIFICATIONS), default="staged",
                    help="how the learning rollouts verify a hole search: staged (default): a search that left the "
                         "whole peg on the plate fails, any other is verified by the partner insertion 5 mm into the "
                         "hole; insertion: the insertion after every search; corner: the search's own end (the "
                         "peg's corner inside the hole, ~4x cheaper per rollout; iPoWER's stop ratchet then runs "
                         "on, see the report's definitions); evaluations always use the insertion")
    rp.add_argument("--quiet", action="store_true")
    rp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    rp.set_defaults(func=cmd_reproduce)
    _add_bench(sub)
