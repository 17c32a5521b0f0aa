"""``peghole learn``: improve a skill (iPoWER) or generalise from it (gPoWER), in process or on
the node graph, and write the result into the library as a new version (if a rollout of the run
reached the target; else the library is left as it was and the summary says why).

``--runner inprocess`` runs the episodes on the MuJoCo cell in this process or over
``--workers`` local processes (faster than real time; results independent of the worker
count). ``--runner graph`` starts the sim bridge, the skill-execution node and the learner node
as their own processes (parameter files from config/, a leased ROS_DOMAIN_ID, discovery on
loopback) and waits for the learner to finish, in real time, as on a real cell. Both write RUN/
(checkpoint/, run.json) and resume from RUN/checkpoint when it exists.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["add_parser", "learn"]


def _spec(args, skill_id: str | None = None, process: str | None = None):
    from peghole_learner.learning_run import LearningSpec

    return LearningSpec(library=str(Path(args.library).resolve()), skill_id=skill_id or args.skill,
                        process=process or args.process,
                        shape=args.shape, seed=args.seed, out=str(Path(args.out).resolve()),
                        iterations=args.iterations, rollouts_per_iteration=args.rollouts,
                        evaluate_every=args.evaluate_every, length_update=args.length_update or "",
                        direction_deg=args.direction, retrain_hmm=not args.no_hmm,
                        verification=args.verification)


def _summary(record: dict) -> dict:
    history = record.get("history") or []
    evaluated = [h for h in history if h.get("expected_return") is not None]
    return {
        "ok": record.get("status") == "done", "runner": record.get("runner"), "process": record.get("decision"),
        "from_skill": record.get("from_skill"), "skill": record.get("skill"), "seed": record.get("seed"),
        "committed": record.get("committed"), "refusal": record.get("refusal", ""),
        "iterations": record.get("iterations"), "converged": record.get("converged"),
        "initial_length": record.get("initial_length"), "final_length": record.get("final_length"),
        "first_rollout_return": history[0]["rollout_return_mean"] if history else None,
        "last_rollout_return": history[-1]["rollout_return_mean"] if history else None,
        "first_expected_return": evaluated[0]["expected_return"] if evaluated else None,
        "last_expected_return": evaluated[-1]["expected_return"] if evaluated else None,
        # The commit gate's count (explorations, and evaluations from iteration 1 on).
        "rollouts_reached": record.get("rollouts_reached"),
        "hmm_retrained": record.get("hmm_retrained"), "hmm_states": record.get("hmm_states"),
        "library_version": record.get("library_version"), "wall_time_s": record.get("wall_time_s"),
        "notes": record.get("notes", []),
        "classification": ({k: c.get(k) for k in ("familiar", "skill_id", "log_likelihood", "tm_log_likelihood",
                                                  "margin", "probe_success", "probe_reason")}
                           if (c := record.get("classification")) else None),
    }


def learn(args) -> dict:
    if args.runner == "graph" and args.verification != "insertion":
        # The learner node's pair goal verifies a search by its insertion: refuse, do not ignore.
        raise ValueError(f"--verification {args.verification} needs --runner inprocess; the node graph verifies a "
                         "hole search by the partner insertion")
    if args.process == "auto":
        if args.runner != "graph":
            raise ValueError("--process auto takes Algorithm 1's decision from the classifier node: use --runner graph")
        if args.skill:
            raise ValueError("--process auto chooses the skill from the classification: leave out --skill")
        # A placeholder skill for the spec's checks; the learner node replaces it with its decision.
        from peghole_learner.library import SkillLibrary

        placeholder = SkillLibrary.load(args.library).of_type("hole_search")
        if not placeholder:
            raise ValueError(f"{args.library}: no hole-search skill to probe with")
        spec = _spec(args, placeholder[0].skill_id, "improve")
    elif not args.skill:
        raise ValueError("--skill is required (or --process auto with --runner graph)")
    else:
        spec = _spec(args)
    say = (lambda _m: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    if args.runner == "graph":
        record = _learn_on_graph(spec, say, args.goal_timeout, auto=args.process == "auto")
    else:
        record = _learn_in_process(spec, say, args.workers)
    summary = _summary(record)
    summary["run_dir"] = spec.out
    if not args.json:
        print(f"{summary['process']} {summary['from_skill']} -> {summary['skill'] or '(not committed)'} "
              f"({summary['runner']}): "
              f"{summary['iterations']} iterations, converged {summary['converged']}, T {summary['initial_length']} -> "
              f"{summary['final_length']}, rollout return {summary['first_rollout_return']} -> "
              f"{summary['last_rollout_return']}, library version {summary['library_version']} ({spec.out})"
              + (f"\n{summary['refusal']}" if summary["refusal"] else ""))
    return summary


def _learn_in_process(spec, say, workers: int) -> dict:
    from peghole_learner.learning_run import learn_skill
    from peghole_learner.rollouts import CellRollout, RolloutPool

    def on_iteration(m):
        say(f"iteration {m.iteration:3d}: T {m.length}, rollout return {m.rollout_return_mean:.3f}, "
            f"reached {m.rollout_reached}/{m.n_collected if m.n_collected is not None else '?'}")

    with RolloutPool(workers) as pool:
        return learn_skill(spec, CellRollout(spec.context()), map_fn=pool.map, on_iteration=on_iteration,
                           runner="inprocess")


def _learn_on_graph(spec, say, goal_timeout_s: float, realtime_priority: int = 10, auto: bool = False) -> dict:
    from peghole_sim_bridge.ros_processes import CONFIG_DIR, clean_fastdds_shm, lease_domain_id, start_node

    config = spec.config()
    budget = (config.max_iterations * (config.rollouts_per_iteration + 1 + 1) + int(auto)) * goal_timeout_s + 600
    lease = lease_domain_id()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(lease.domain_id)
    log_dir = Path(tempfile.mkdtemp(prefix="peghole-learn-graph-"))
    procs = []
    try:
        procs.append(start_node("sim_bridge", "sim_bridge", lease.domain_id, log_dir, CONFIG_DIR / "sim_bridge.yaml",
                                parameters={"realtime_priority": realtime_priority}, max_lifetime_s=budget))
        procs.append(start_node("skill_executor", "skill_executor", lease.domain_id, log_dir,
                                CONFIG_DIR / "skill_executor.yaml",
                                parameters={"library": spec.library, "realtime_priority": realtime_priority},
                                max_lifetime_s=budget))
        if auto:  # Algorithm 1's decision: the classifier node scores the probe's reaction
            procs.append(start_node("classifier", "classifier", lease.domain_id, log_dir,
                                    CONFIG_DIR / "classifier.yaml", parameters={"library": spec.library},
                                    max_lifetime_s=budget))
        params = {"library": spec.library, "process": "auto" if auto else spec.process, "shape": spec.shape,
                  "seed": int(spec.seed), "out_dir": spec.out, "iterations": int(spec.iterations),
                  "rollouts_per_iteration": int(spec.rollouts_per_iteration),
                  "evaluate_every": int(spec.evaluate_every), "retrain_hmm": bool(spec.retrain_hmm),
                  "goal_timeout_s": float(goal_timeout_s)}
        if not auto:  # auto: the learner chooses (the YAML's "" stays: -p x:= does not parse)
            params["skill_id"] = spec.skill_id
        if spec.length_update:
            params["length_update"] = spec.length_update
        if spec.direction_deg is not None:
            params["direction_deg"] = float(spec.direction_deg)
        learner = start_node("learner", "learner", lease.domain_id, log_dir, CONFIG_DIR / "learner.yaml",
                             parameters=params, max_lifetime_s=budget)
        procs.append(learner)
        say(f"node graph up (domain {lease.domain_id}, logs {log_dir}); learning in real time ...")
        seen = 0

        def echo_progress(seen: int) -> int:
            """Say the learner's progress lines after the first ``seen``; how many there are now."""
            lines = [ln for ln in learner.log_text().splitlines()
                     if "iteration " in ln or "done:" in ln or "Algorithm 1" in ln]
            for line in lines[seen:]:
                say("  " + line.split("]: ", 1)[-1])
            return len(lines)

        while learner.alive():
            for other in procs[:-1]:
                if not other.alive():
                    raise RuntimeError(f"{other.name} died; its log:\n{other.log_text()[-3000:]}")
            seen = echo_progress(seen)
            time.sleep(1.0)
        code = learner.popen.wait()
        echo_progress(seen)  # what it logged after the last look (its last iteration, "done")
        run_json = Path(spec.out) / "run.json"
        if code != 0 or not run_json.exists():
            raise RuntimeError(f"the learner node exited with {code}; its log:\n{learner.log_text()[-4000:]}")
        record = json.loads(run_json.read_text())
        record["logs"] = str(log_dir)
        return record
    finally:
        for proc in reversed(procs):
            proc.stop()
        lease.release()
        clean_fastdds_shm()


def add_parser(sub) -> None:
    p = sub.add_parser(
        "learn", help="improve a skill (iPoWER) or generalise from it (gPoWER); write it into the library",
        description="Self-learning (paper Section 2.2) of one library skill: iPoWER (--process improve: "
        "fewer execution time steps, same skill id) or gPoWER (--process generalise: a new skill <id>_g<n> for "
        "--shape). Episodes run in process on the MuJoCo cell (--runner inprocess, faster than real time) or "
        "through the node graph (--runner graph: sim bridge + skill executor + learner node, real time). "
        "Writes RUN/run.json and RUN/checkpoint/ (resumes from it), and a new library version if a rollout reached the target.")
    p.add_argument("--library", required=True, help="skill library (written: a new version if the skill is committed)")
    p.add_argument("--skill", default=None, help="skill id, e.g. hole_search_d030 or peg_insertion_d030")
    p.add_argument("--process", choices=["improve", "generalise", "auto"], default="improve",
                   help="auto (--runner graph): Algorithm 1 decides from the classifier node's view of a probe "
                   "episode's search reaction: improve the familiar skill or generalise from the most likely one")
    p.add_argument("--shape", default="rect")
    p.add_argument("--direction", type=float, default=None, help="start direction (deg); default the skill's")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--iterations", type=int, default=0, help="maximum iterations (0: config/learning.yaml's)")
    p.add_argument("--rollouts", type=int, default=0, help="exploration rollouts per iteration (0: the config's)")
    p.add_argument("--evaluate-every", type=int, default=0, help="noise-free evaluation period (0: the config's)")
    p.add_argument("--length-update", choices=["iteration", "pool", "guarded"], default=None,
                   help="iPoWER's T update (config/learning.yaml's length_update by default)")
    p.add_argument("--no-hmm", action="store_true", help="do not retrain the skill's HMM at the end")
    p.add_argument("--verification", choices=["insertion", "corner", "staged"], default="insertion",
                   help="how a hole-search rollout is verified: the partner insertion 5 mm into the hole, or "
                        "(inprocess only, ~4x cheaper per rollout) the peg's lowest corner inside the hole at the "
                        "search's end (the commit rule, min_successes_to_commit, then counts corner verdicts), or "
                        "(inprocess only) staged: a search that left the whole peg on the plate fails without "
                        "the insertion, any other is verified by it")
    p.add_argument("--runner", choices=["inprocess", "graph"], default="inprocess")
    p.add_argument("--workers", type=int, default=1, help="inprocess: worker processes for the rollouts")
    p.add_argument("--goal-timeout", type=float, default=120.0, help="graph: longest wait for one episode (s)")
    p.add_argument("--out", required=True, help="run directory (checkpoint/, run.json)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=learn)
