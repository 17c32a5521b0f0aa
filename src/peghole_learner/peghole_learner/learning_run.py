"""One self-learning run on a library skill, whatever runs its episodes (``peghole learn``).

:func:`learn_skill` is Algorithm 1's learning step for a chosen skill and process: iPoWER
(``improve``: the skill gets better, same id) or gPoWER (``generalise``: a new skill
``<id>_g<n>`` for the new shape). Episodes come from a :data:`RolloutFn`: in process
(:class:`~peghole_learner.rollouts.CellRollout`, optionally over a
:class:`~peghole_learner.rollouts.RolloutPool`) or on the node graph
(:class:`~peghole_learner.graph_rollout.GraphRollout`, inside the learner node). Both write the
same run directory::

    RUN/checkpoint/          the learner's state after every iteration (resume after a crash or
                             Ctrl-C: the same result as an uninterrupted run of the same seed)
    RUN/run.json             seed, configuration, decision, per-iteration metrics, the result
                             (written atomically when the run ends; "status": "done")

and put the learned skill, with an HMM retrained on the reactions of the learned policy
(:func:`hmm_retrainer`; Algorithm 2/3 line 15), into the library as a new version (only if a
rollout of the run reached the target: ``min_successes_to_commit``; else run.json says why). The
library's threshold model is a function of its HMMs: the classifier node rebuilds it when it
reloads the changed library.
"""
from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

__all__ = ["LearningSpec", "learn_skill", "hmm_retrainer", "write_json"]

PROCESSES = ("improve", "generalise")


@dataclass(frozen=True)
class LearningSpec:
    """What a learning run learns (everything but the episode runner).

    Attributes
    ----------
    library : str
        Skill-library directory (read, then a new version written at the end if the skill is
        committed).
    skill_id : str
        The skill improved, or generalised from.
    process : {"improve", "generalise"}
    shape : str
        The cell's peg and hole.
    seed : int
    out : str
        Run directory (checkpoint/, run.json).
    iterations, rollouts_per_iteration, evaluate_every : int
        Override the config's max_iterations, K and evaluation period (0 keeps the config's).
    length_update : str
        "" keeps the config's.
    direction_deg : float or None
        Start direction; default the skill's.
    learning_yaml : str or None
        config/learning.yaml by default.
    retrain_hmm : bool
        Retrain the skill's HMM from the learned policy's reactions.
    verify_depth_mm : float
        Hole-search verification depth (:class:`~peghole_learner.rollouts.RolloutContext`).
    verification : {"insertion", "corner", "staged"}
        How a hole-search rollout is verified (:attr:`~peghole_learner.rollouts.RolloutContext.verification`).
    """

    library: str
    skill_id: str
    process: str
    shape: str
    seed: int
    out: str
    iterations: int = 0
    rollouts_per_iteration: int = 0
    evaluate_every: int = 0
    length_update: str = ""
    direction_deg: float | None = None
    learning_yaml: str | None = None
    retrain_hmm: bool = True
    verify_depth_mm: float = 5.0
    verification: str = "insertion"

    def __post_init__(self):
        if self.process not in PROCESSES:
            raise ValueError(f"process must be one of {PROCESSES}, got {self.process!r}")
        for name in ("iterations", "rollouts_per_iteration", "evaluate_every"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0 (0 keeps the config's), got {getattr(self, name)!r}")
        from peghole_learner.rollouts import VERIFICATIONS

        if self.verification not in VERIFICATIONS:
            raise ValueError(f"verification must be one of {VERIFICATIONS}, got {self.verification!r}")
        if self.direction_deg is not None and not math.isfinite(float(self.direction_deg)):
            raise ValueError(f"direction_deg must be finite or None, got {self.direction_deg!r}")
        if not Path(self.library, "library.json").exists():
            raise FileNotFoundError(f"no skill library at {self.library} (missing library.json)")

    def config(self):
        """The LearnerConfig of the run: the YAML's with this spec's overrides."""
        from peghole_learner.self_learning import LearnerConfig

        config = LearnerConfig.from_yaml(self.learning_yaml)
        overrides = {k: int(getattr(self, a)) for k, a in (("max_iterations", "iterations"),
                                                            ("rollouts_per_iteration", "rollouts_per_iteration"),
                                                            ("evaluate_every", "evaluate_every"))
                     if int(getattr(self, a)) > 0}
        if self.length_update:
            overrides["length_update"] = self.length_update
        return replace(config, **overrides)

    def context(self):
        """The episode context (:class:`~peghole_learner.rollouts.RolloutContext`)."""
        from peghole_learner.rollouts import RolloutContext

        return RolloutContext(str(Path(self.library).resolve()), self.skill_id, shape=self.shape,
                              direction_deg=self.direction_deg, learning_yaml=self.learning_yaml,
                              verify_depth_mm=self.verify_depth_mm, verification=self.verification)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def hmm_retrainer(skill_id: str, seed: int, notes: list | None = None) -> Callable[[list], object]:
    """A ``retrain_hmm`` callback: BIC-selected GMM-HMM (the initial skills' training settings)
    on the reactions (list of (n_i, 6) at 50 Hz); None, with a note, when they cannot carry a
    model (too few samples for the smallest candidate)."""
    from peghole_classifier.hmm_model import TrainingConfig, fit_skill_hmm

    def retrain(reactions: list):
        sequences = [np.asarray(r, dtype=float) for r in reactions if r is not None and len(r) >= 4]
        if not sequences:
            if notes is not None:
                notes.append("HMM not retrained: no reaction of 4 samples or more")
            return None
        try:
            return fit_skill_hmm(sequences, skill_id, TrainingConfig(seed=int(seed)))
        except ValueError as exc:  # too little data for every candidate: keep the parent's model
            if notes is not None:
                notes.append(f"HMM not retrained: {exc}")
            return None

    return retrain


def write_json(path: Path, doc: dict) -> None:
    from peghole_classifier.library_io import atomic_write_bytes

    atomic_write_bytes(path, json.dumps(doc, indent=2, default=_default).encode())


def _default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def next_generalised_id(library, skill_id: str) -> str:
    """``<skill_id>_g<n>`` with the smallest n not in the library."""
    n = 1
    while f"{skill_id}_g{n}" in library.skills:
        n += 1
    return f"{skill_id}_g{n}"


def learn_skill(spec: LearningSpec, rollout_fn, *, map_fn=None, on_iteration: Callable | None = None,
                runner: str = "inprocess", classification: dict | None = None) -> dict:
    """Run iPoWER or gPoWER for ``spec`` with ``rollout_fn``; returns the run record (also in
    RUN/run.json). ``on_iteration(metrics)`` is called after every iteration (and checkpoint).
    ``classification``: the reaction's classification that chose ``spec``'s skill and process
    (Algorithm 1; :func:`peghole_learner.reaction_probe.decision_from_classification`), recorded
    with the run; None when the caller chose them."""
    from peghole_learner.library import SkillLibrary
    from peghole_learner.self_learning import Decision, algorithm1

    if classification is not None and (classification.get("skill_id"), classification.get("process")) != (
            spec.skill_id, spec.process):
        raise ValueError(f"the classification chose {classification.get('process')} {classification.get('skill_id')}, "
                         f"the spec says {spec.process} {spec.skill_id}")
    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    library = SkillLibrary.load(spec.library)
    if spec.skill_id not in library.skills:
        raise ValueError(f"{spec.library}: no skill {spec.skill_id!r} (has {', '.join(sorted(library.skills))})")
    config = spec.config()
    started = time.monotonic()
    previous = out / "run.json"
    new_id = None
    if spec.process == "generalise":
        # The id is fixed at the start (and kept across a resume), so the HMM is trained under it.
        old = json.loads(previous.read_text()) if previous.exists() else {}
        new_id = old.get("new_skill_id") or next_generalised_id(library, spec.skill_id)
    record = {"status": "running", "runner": runner, "spec": spec.to_dict(), "config": config.to_dict(),
              "seed": int(spec.seed), "library_version_before": library.version, "new_skill_id": new_id,
              "classification": classification}
    write_json(previous, record)
    notes: list = []
    decision = Decision(process=spec.process, skill_id=spec.skill_id,
                        log_likelihood=float((classification or {}).get("log_likelihood", float("nan"))),
                        threshold_log_likelihood=float((classification or {}).get("tm_log_likelihood", float("nan"))))
    retrain = hmm_retrainer(new_id or spec.skill_id, spec.seed, notes) if spec.retrain_hmm else None
    result = algorithm1(library, {}, float("nan"), rollout_fn, seed=int(spec.seed), config=config,
                        new_skill_id=new_id, map_fn=map_fn, retrain_hmm=retrain,
                        checkpoint_dir=out / "checkpoint", decision=decision, on_iteration=on_iteration)
    if result.committed:  # a refused skill leaves the library (and its version) as it was
        library.save()
    learner, skill = result.learner, result.skill
    if not result.committed:
        notes.append(result.refusal)
        # A rerun of the same command resumes this finished run and refuses again.
        notes.append(f"{out / 'checkpoint'} keeps this run: delete it (or use another --out) to learn again")
    record.update({
        "status": "done", "decision": decision.process, "from_skill": spec.skill_id,
        "skill": skill.skill_id if skill is not None else None,
        "committed": bool(result.committed), "rollouts_reached": int(result.successes), "refusal": result.refusal,
        "iterations": learner.iteration_, "converged": bool(learner.converged_),
        "initial_length": int(learner.initial_length), "final_length": int(learner.length_),
        "target": np.asarray(learner.target_).tolist(),
        "hmm_retrained": learner.hmm_ is not None,
        "hmm_states": None if skill is None or skill.hmm is None else int(skill.hmm.startprob_.shape[0]),
        "library_version": SkillLibrary.load(spec.library).version,
        "history": [m.to_dict() for m in learner.history_],
        "notes": notes, "wall_time_s": round(time.monotonic() - started, 1),
    })
    write_json(previous, record)
    return record
