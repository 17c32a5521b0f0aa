"""The self-learning part of ``peghole demo``: Algorithm 1 on the library the demo just learned.

1. **Improve.** A rectangle hole search from a random 5-10 mm start (vision error on); its
   reaction (the 50 Hz wrench of the search) goes through the online scorer with the library's
   HMMs and threshold model, as the classifier node scores it; Algorithm 1 improves the skill it
   names (iPoWER) or, if the TM calls the reaction unfamiliar, generalises from it (gPoWER).
2. **Generalise.** The same on the star peg, which the library has never seen: the rectangle
   skills are tried first (before), Algorithm 1 decides from the star reaction, and the new or
   improved skill is tried from the same starts (after).

Both learn in process on the MuJoCo cell with the rollouts of :mod:`peghole_learner.rollouts`
(one exploration rollout per iteration, Kober's PoWER; T_{k+1} = the stop step), and write each
library change as a new library version (none for a skill that never reached the target), the skill's HMM retrained on the reactions of the
learned policy (a new skill gets its own). Budgets are small (a demo, not the paper's 300
iterations: ``peghole reproduce`` runs those), and the figures printed are the measured ones.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

DEMO_DIRECTION = 30.0


def classify_reaction(library, wrench: np.ndarray, searched_skill: str = "") -> dict:
    """Stream a reaction (n, 6) at 50 Hz through the online scorer of the library's hole-search
    HMMs + TM (the classifier node's settings); the state after the last sample.

    ``searched_skill``: the hole search that made the reaction; Algorithm 1's skill is then the
    most likely one of its direction
    (:func:`~peghole_learner.reaction_probe.within_searched_direction`, the learner node's rule).
    """
    from peghole_learner.classify_eval import EvalConfig, _scorer

    scorer, _directions, _floor = _scorer(library, EvalConfig())
    scorer.reset()
    last = None
    for row in np.asarray(wrench, dtype=float):
        result = scorer.update(row)
        if result.accepted:
            last = result
    if last is None:
        raise ValueError("no wrench sample was accepted by the scorer")
    logliks = {sid: float(v) for sid, v in zip(last.skill_ids, last.skill_logliks)}
    out = {"best_skill": last.best_skill, "decision": last.decision, "margin": float(last.margin),
           "log_likelihoods": logliks, "tm_log_likelihood": float(last.tm_loglik), "samples": int(last.n_window),
           "most_likely_skill": last.best_skill}
    if searched_skill:
        from peghole_learner.reaction_probe import within_searched_direction

        directions = {s.skill_id: s.direction_deg for s in library.of_type("hole_search")}
        best, familiar = within_searched_direction(logliks, directions, searched_skill, out["decision"] == "familiar")
        if best != out["best_skill"]:
            out.update(best_skill=best, decision="familiar" if familiar else "unfamiliar",
                       margin=logliks[best] - out["tm_log_likelihood"])
    return out


def _search_reaction(lib_dir: Path, skill_id: str, shape: str, seed: int) -> tuple[np.ndarray, dict]:
    """The wrench (n, 6) of one noise-free run of a library hole search on ``shape``."""
    import peghole_dmp.execution as execution
    from peghole_learner.rollouts import RolloutContext, run_rollout
    from peghole_learner.self_learning import RolloutRequest
    from peghole_learner.library import SkillLibrary

    skill = SkillLibrary.load(lib_dir)[skill_id]
    logs = []
    original = execution.run_skill_in_process

    def keep(*a, **k):
        result = original(*a, **k)
        logs.append(result)
        return result

    execution.run_skill_in_process = keep  # the rollout's own run, so the reaction is the one it scores
    try:
        outcome = run_rollout(RolloutContext(str(lib_dir), skill_id, shape=shape, direction_deg=DEMO_DIRECTION,
                                             verify_depth_mm=0.0),
                              RolloutRequest(weights=skill.dmp.weights_, exploration=None, length=skill.length,
                                             target=skill.target, seed=seed, stop_at_target=False,
                                             stop_tolerance=1e-3, iteration=0, index=0))
    finally:
        execution.run_skill_in_process = original
    return np.asarray(logs[0].log.wrench), dict(outcome.info, reached_target=bool(outcome.reached_target))


def _trials(lib_dir: Path, skill_id: str, shape: str, params, seeds, stop_at_target: bool, horizon: int) -> dict:
    """Noise-free runs of (weights, target, T) from ``seeds``: full insertion counts as success.

    ``return`` is the learner's own objective (PoWER's return of config/learning.yaml's
    ``q_normalisation``; with "hold" every run is held at its last reward up to ``horizon``, the
    skill's initial T_0, so reaching the target sooner scores higher). ``return_rows_mean`` is
    the plain mean reward per execution row, which a shorter skill lowers by having fewer
    near-target rows: it is kept for comparison, not what iPoWER maximises.
    """
    from peghole_learner.power import reward_to_go
    from peghole_learner.rollouts import RolloutContext, run_rollout
    from peghole_learner.self_learning import LearnerConfig, RolloutRequest

    normalisation = LearnerConfig.from_yaml().power.q_normalisation
    weights, target, length = params
    context = RolloutContext(str(lib_dir), skill_id, shape=shape, direction_deg=DEMO_DIRECTION, verify_depth_mm=0.0)
    infos, returns = [], []
    for s in seeds:
        o = run_rollout(context, RolloutRequest(weights=np.asarray(weights), exploration=None, length=int(length),
                                                target=np.asarray(target), seed=int(s), stop_at_target=stop_at_target,
                                                stop_tolerance=1e-3, iteration=0, index=0))
        infos.append(dict(o.info, reached_target=bool(o.reached_target)))
        returns.append(float(reward_to_go(o.rewards, normalisation, max(int(horizon), len(o.rewards)))[0]))
    ok = [i for i in infos if i["reached_target"]]
    return {"trials": len(infos), "successes": len(ok),
            "return": round(float(np.mean(returns)), 3), "return_definition": f"PoWER return, q_normalisation "
            f"{normalisation!r}, horizon {int(horizon)}",
            "return_rows_mean": round(float(np.mean([i["return_rows"] for i in infos])), 3),
            "steps": round(float(np.mean([i["steps"] for i in infos])), 1),
            "steps_successful": round(float(np.mean([i["steps"] for i in ok])), 1) if ok else None}


def _learn(lib_dir: Path, reaction: dict, shape: str, iterations: int, seed: int, say) -> dict:
    """Algorithm 1 for one reaction: iPoWER or gPoWER, the library saved as a new version if the
    skill was committed."""
    from peghole_learner.learning_run import hmm_retrainer, next_generalised_id
    from peghole_learner.library import SkillLibrary
    from peghole_learner.rollouts import CellRollout, RolloutContext
    from peghole_learner.self_learning import Decision, LearnerConfig, algorithm1

    library = SkillLibrary.load(lib_dir)
    # The classifier's decision (TM margin, log-likelihood floor, hysteresis), as the node makes it.
    process = "improve" if reaction["decision"] == "familiar" else "generalise"
    decision = Decision(process=process, skill_id=reaction["best_skill"],
                        log_likelihood=reaction["log_likelihoods"][reaction["best_skill"]],
                        threshold_log_likelihood=reaction["tm_log_likelihood"])
    config = replace(LearnerConfig.from_yaml(), rollouts_per_iteration=1, max_iterations=int(iterations),
                     evaluate_every=10, length_update="iteration", patience=10, weight_tolerance=1e-3,
                     length_tolerance=0, hmm_rollouts=4)
    context = RolloutContext(str(lib_dir), decision.skill_id, shape=shape, direction_deg=DEMO_DIRECTION)
    say(f"  Algorithm 1: {decision.process} {decision.skill_id} "
        f"({'iPoWER' if decision.process == 'improve' else 'gPoWER'}, up to {iterations} iterations) ...")
    history = []

    def tracking_map(fn, requests):
        outs = [fn(r) for r in requests]
        k = requests[0].iteration
        if k % 10 == 0:
            say(f"    iteration {k:3d}: T {requests[0].length}, rollout return "
                f"{np.mean([o.info.get('return_rows', 0.0) for o in outs]):.3f}")
        history.append(k)
        return outs

    new_id = next_generalised_id(library, decision.skill_id) if decision.process == "generalise" else None
    notes: list = []
    result = algorithm1(library, reaction["log_likelihoods"], reaction["tm_log_likelihood"], CellRollout(context),
                        seed=seed, config=config, map_fn=tracking_map, decision=decision, new_skill_id=new_id,
                        retrain_hmm=hmm_retrainer(new_id or decision.skill_id, seed, notes))
    if result.committed:  # a refused skill leaves the library (and its version) as it was
        library.save()
    learner = result.learner
    if not result.committed:
        say(f"  {result.refusal}")
    return {"process": decision.process, "from_skill": decision.skill_id,
            "skill": result.skill.skill_id if result.committed else "(not committed)",
            "committed": bool(result.committed), "rollouts_reached": int(result.successes),
            "iterations": learner.iteration_, "converged": bool(learner.converged_),
            "initial_length": learner.initial_length, "final_length": learner.length_,
            "library_version": SkillLibrary.load(lib_dir).version,
            "hmm_retrained": learner.hmm_ is not None, "notes": notes,
            "params": (learner.weights_.copy(), learner.target_.copy(), learner.length_),
            "stop_at_target": type(learner).stop_at_target}


def self_learning_part(lib_dir: Path, seed: int, lines: list, say=print, improve_iterations: int = 40,
                       generalise_iterations: int = 25, trials: int = 4) -> dict:
    """Improve a rectangle skill and meet the star peg (module docstring); returns the figures
    and appends a report section to ``lines``."""
    from peghole_learner.library import SkillLibrary

    lib_dir = Path(lib_dir)
    library = SkillLibrary.load(lib_dir)
    tag = "d030"
    skill_id = f"hole_search_{tag}"
    if skill_id not in library.skills:
        raise ValueError(f"{lib_dir}: no {skill_id} to start from")
    base = library[skill_id]
    seeds = [seed * 1000 + 500 + i for i in range(trials)]
    out: dict = {}

    say("\n  Self-learning (Algorithm 1, PoWER) on the rectangle: the robot's hole search toward 30 deg,")
    say("  its reaction scored by the HMMs and the threshold model ...")
    wrench, _info = _search_reaction(lib_dir, skill_id, "rect", seed)
    rect = classify_reaction(library, wrench, skill_id)
    say(f"  reaction: best skill {rect['best_skill']}, {rect['decision']} (margin over the TM {rect['margin']:.1f})")
    before = _trials(lib_dir, skill_id, "rect", (base.dmp.weights_, base.target, base.length), seeds, True,
                     base.length)
    learned = _learn(lib_dir, rect, "rect", improve_iterations, seed, say)
    after = _trials(lib_dir, learned["from_skill"], "rect", learned["params"], seeds, learned["stop_at_target"],
                    base.length)
    say(f"  {learned['skill']}: T {learned['initial_length']} -> {learned['final_length']} steps, return "
        f"{before['return']} -> {after['return']} (the learner's objective: held to T {base.length}; mean per "
        f"row {before['return_rows_mean']} -> {after['return_rows_mean']}), inserted {before['successes']}/{trials} -> "
        f"{after['successes']}/{trials} (library version {learned['library_version']}"
        + ("" if learned["committed"] else "; the learned parameters, NOT committed") + ")")
    out["rect"] = {"classification": {k: v for k, v in rect.items() if k != "log_likelihoods"},
                   "learning": {k: v for k, v in learned.items() if k != "params"}, "before": before, "after": after}

    say("\n  A peg the library has never seen: the star. The rectangle skills first ...")
    library = SkillLibrary.load(lib_dir)
    star_before_length = library[skill_id].length
    star_before = _trials(lib_dir, skill_id, "star", (library[skill_id].dmp.weights_, library[skill_id].target,
                                                     library[skill_id].length), seeds, False,
                          library[skill_id].length)
    say(f"  rectangle skills on the star: {star_before['successes']}/{trials} inserted")
    wrench, _info = _search_reaction(lib_dir, skill_id, "star", seed + 1)
    star = classify_reaction(library, wrench, skill_id)
    say(f"  star reaction: best skill {star['best_skill']}, {star['decision']} (margin {star['margin']:.1f}"
        + (f"; most likely of all: {star['most_likely_skill']}" if star["most_likely_skill"] != star["best_skill"]
           else "") + ")")
    learned_star = _learn(lib_dir, star, "star", generalise_iterations, seed + 1, say)
    star_after = _trials(lib_dir, learned_star["from_skill"], "star", learned_star["params"], seeds,
                         learned_star["stop_at_target"], star_before_length)
    say(f"  {learned_star['skill']} ({learned_star['process']}): inserted {star_before['successes']}/{trials} -> "
        f"{star_after['successes']}/{trials} on the star (library version {learned_star['library_version']}"
        + ("" if learned_star["committed"] else "; the learned parameters, NOT committed") + ")")
    out["star"] = {"classification": {k: v for k, v in star.items() if k != "log_likelihoods"},
                   "learning": {k: v for k, v in learned_star.items() if k != "params"},
                   "before": star_before, "after": star_after}

    lines += ["", "## Self-learning (Algorithm 1)", "",
              f"Budgets: {improve_iterations} / {generalise_iterations} iterations of one exploration rollout "
              f"(the paper runs up to 300: `peghole reproduce`). Trials: {trials} noise-free runs from the same "
              "random 5-10 mm starts before and after, success = full insertion depth. Return: the learner's "
              "objective (PoWER's return, each run held at its last reward to the initial T); in brackets the "
              "mean reward per execution row.", "",
              "| case | reaction classified | process | skill | T | return | inserted |", "|---|---|---|---|---|---|---|"]
    for name, r in out.items():
        c, lr = r["classification"], r["learning"]
        lines.append(f"| {name} | {c['best_skill']}, {c['decision']} | {lr['process']} from {lr['from_skill']} | "
                     f"{lr['skill']} | {lr['initial_length']} -> {lr['final_length']} | "
                     f"{r['before']['return']} -> {r['after']['return']} ({r['before']['return_rows_mean']} -> "
                     f"{r['after']['return_rows_mean']}) | "
                     f"{r['before']['successes']}/{trials} -> {r['after']['successes']}/{trials} |")
    if not math.isfinite(float(out["rect"]["after"]["return"])):
        raise ValueError("non-finite return in the demo's self-learning part")
    return out
