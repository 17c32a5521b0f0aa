"""``peghole skills run --runner graph``: the same trials as in process, through the node graph.

The sim bridge and the skill-execution node run as their own processes (parameter files from
config/, a leased ROS_DOMAIN_ID, discovery on loopback only, SCHED_FIFO 10 as on a real-time
robot PC); this process is the client: per trial it resets the episode through the bridge's
reset service (the start 5-10 mm from the hole toward the trial's direction, the vision error
on), sends an ExecuteSkill goal ``pair:<tag>`` of the true direction and waits for its result,
in real time, and records the largest |F| of the FT topic (the FT300's reading, noise
included) from the goal to its result, and of it the landing's: the largest |F| within
:data:`LANDING_WINDOW_S` of the first sample at or above :data:`LANDING_CONTACT_N` (the first
contact, before the settle and the probe press on). Trial i uses the same direction, azimuth and offset
draws as the in-process runner (``peghole_learner.skills_cli.run_trials``); the bridge draws
the vision error from the trial's seed. The first goal waits until the freshly started graph
has settled (:mod:`peghole_learner.stream_settle`).
"""
from __future__ import annotations

import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from peghole_learner.imitation import DIRECTIONS_DEG
from peghole_learner.reaction_probe import CLASSIFICATION_TOPIC
from peghole_learner.recorder import WRENCH_TOPIC
from peghole_learner.stream_settle import SETTLE_TIMEOUT_S, SETTLE_WINDOW_S, StreamSettle

#: |F| (N) of the first contact (the executor's contact_force_n) and the window (s) after it
#: whose largest |F| is the landing force (the impact, before the settle's steady press).
LANDING_CONTACT_N = 3.0
LANDING_WINDOW_S = 0.3


def landing_force(times: np.ndarray, forces: np.ndarray) -> tuple[float | None, float | None]:
    """(largest |F| within LANDING_WINDOW_S of the first |F| >= LANDING_CONTACT_N, its delay in
    s after that first contact), or (None, None) without a contact.

    Parameters
    ----------
    times : ndarray, shape (n,)
        Receive times (s) of the wrench samples, increasing.
    forces : ndarray, shape (n,)
        |F| (N) of the samples.
    """
    times, forces = np.asarray(times, dtype=float), np.asarray(forces, dtype=float)
    if times.shape != forces.shape or times.ndim != 1:
        raise ValueError(f"times and forces must be (n,) arrays of one length, got {times.shape} and {forces.shape}")
    hits = np.flatnonzero(forces >= LANDING_CONTACT_N)
    if hits.size == 0:
        return None, None
    first = hits[0]
    window = np.flatnonzero((times >= times[first]) & (times <= times[first] + LANDING_WINDOW_S))
    peak = window[np.argmax(forces[window])]
    return float(forces[peak]), float(times[peak] - times[first])


def run_trials_on_graph(library: str | Path, shape: str, trials: int, seed: int, quiet: bool = False,
                        realtime_priority: int = 10, goal_timeout_s: float = 90.0, auto: bool = False,
                        slide: bool = False) -> dict:
    """Trial i: reset toward direction i % 4 (+-8 deg, 5-10 mm), then one ExecuteSkill goal: the
    direction's pair, or with ``auto`` the goal "auto" with the classifier node running (it names
    the hole search at first contact; each row records ``chosen_skill`` and whether it is the
    direction's, ``chosen_correct``). With ``slide`` the execution node gets the shape's outline
    (``peg_outline_mm``), so its hole search may slide the tilted peg sideways; each row records
    whether the goal's feedback named the "slide" phase (``search_slid``)."""
    from peghole_learner.library import SkillLibrary
    from peghole_learner.skills_cli import pair_for_direction
    from peghole_dmp.executor_params import format_outline_mm
    from peghole_sim_bridge.ros_processes import CONFIG_DIR, clean_fastdds_shm, lease_domain_id, start_node
    from peghole_sim_bridge.shapes import ShapeCatalogue

    if trials < 1:
        raise ValueError(f"--trials must be at least 1, got {trials}")
    library = Path(library).resolve()
    lib = SkillLibrary.load(library)
    executor_parameters = {"library": str(library), "realtime_priority": realtime_priority}
    if slide:  # the shape's CAD outline, as a real cell would be given its peg's
        executor_parameters["peg_outline_mm"] = format_outline_mm(ShapeCatalogue.from_yaml()[shape].peg_outline)
    lease = lease_domain_id()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(lease.domain_id)
    log_dir = Path(tempfile.mkdtemp(prefix="peghole-skills-graph-"))
    procs = []
    rows = []
    started = time.monotonic()
    try:
        procs.append(start_node("sim_bridge", "sim_bridge", lease.domain_id, log_dir, CONFIG_DIR / "sim_bridge.yaml",
                                parameters={"realtime_priority": realtime_priority},
                                max_lifetime_s=trials * goal_timeout_s + 300))
        procs.append(start_node("skill_executor", "skill_executor", lease.domain_id, log_dir,
                                CONFIG_DIR / "skill_executor.yaml",
                                parameters=executor_parameters,
                                max_lifetime_s=trials * goal_timeout_s + 300))
        if auto:
            procs.append(start_node("classifier", "classifier", lease.domain_id, log_dir,
                                    CONFIG_DIR / "classifier.yaml",
                                    parameters={"library": str(library), "realtime_priority": realtime_priority},
                                    max_lifetime_s=trials * goal_timeout_s + 300))
        rows = _client(lib, shape, trials, seed, quiet, goal_timeout_s, pair_for_direction, auto)
    finally:
        for proc in reversed(procs):
            proc.stop()
        lease.release()
        clean_fastdds_shm()
    ok = [r for r in rows if r["success"]]
    landings = [r["landing_force_n"] for r in rows if r["landing_force_n"] is not None]
    return {
        "shape": shape, "trials": trials, "seed": seed, "runner": "graph", "goal": "auto" if auto else "pair",
        "slide": bool(slide), "successes": len(ok), "slid_searches": sum(r["search_slid"] for r in rows),
        **({"chosen_correct": f"{sum(r['chosen_correct'] for r in rows)}/{len(rows)}"} if auto else {}),
        "per_direction": {f"{int(d)}": f"{sum(r['success'] for r in rows if r['direction_deg'] == d)}/"
                                       f"{sum(r['direction_deg'] == d for r in rows)}" for d in DIRECTIONS_DEG},
        "mean_steps": round(float(np.mean([r["steps"] for r in ok])), 1) if ok else None,
        "max_force_n": max(r["max_force_n"] for r in rows) if rows else None,
        "max_force_definition": "largest |F| of the wrench topic (FT reading, noise included) during a goal",
        "max_landing_force_n": max(landings, default=None),
        "mean_landing_force_n": round(float(np.mean(landings)), 1) if landings else None,
        "landing_force_definition": f"largest |F| within {LANDING_WINDOW_S:g} s of the first |F| >= "
                                    f"{LANDING_CONTACT_N:g} N of a goal (the first contact's impact)",
        "wall_time_s": round(time.monotonic() - started, 1),
        "steps_definition": "execution time steps at 50 Hz reported by the execution node (approach excluded)",
        "max_force_by_phase_n": {k: max(r["max_force_by_phase_n"].get(k, 0.0) for r in rows)
                                 for k in sorted({k for r in rows for k in r["max_force_by_phase_n"]})},
        "max_force_by_phase_definition": "largest |F| while the goal's feedback (10 Hz) named that phase",
        "failures": [r for r in rows if not r["success"]],
        "rows": rows,
        "logs": str(log_dir),
    }


def _client(lib, shape, trials, seed, quiet, goal_timeout_s, pair_for_direction, auto=False) -> list:
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data

    from peghole_learner.graph_rollout import EpisodeClient

    rclpy.init()
    node = rclpy.create_node("peghole_skills_run")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    client = EpisodeClient(node, executor)
    trace: list = []  # (receive time, |F|) of the current goal: appended there, cleared here
    phase = ["approach"]  # the goal's feedback phase (10 Hz), set by the spinner thread
    by_phase: dict = {}  # largest |F| per feedback phase of the current goal
    settle = StreamSettle()

    def on_wrench(msg):
        settle.arrived()
        f = msg.wrench.force
        norm = math.sqrt(f.x * f.x + f.y * f.y + f.z * f.z)
        trace.append((time.monotonic(), norm))
        by_phase[phase[0]] = max(by_phase.get(phase[0], 0.0), norm)

    def on_feedback(msg):
        phase[0] = msg.feedback.phase

    node.create_subscription(WrenchStamped, WRENCH_TOPIC, on_wrench, qos_profile_sensor_data)

    def spin():
        try:
            executor.spin()
        except ExternalShutdownException:
            pass

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    rows = []
    try:
        client.wait_ready(30.0)
        # The first goal waits for the freshly started graph to settle (see stream_settle).
        needs_classifier = (lambda: node.count_publishers(CLASSIFICATION_TOPIC) > 0) if auto else (lambda: True)
        if not settle.wait(SETTLE_WINDOW_S, SETTLE_TIMEOUT_S, needs_classifier) and not quiet:
            print(f"note: the wrench stream did not flow {SETTLE_WINDOW_S:g} s without a gap within "
                  f"{SETTLE_TIMEOUT_S:g} s of start-up ({settle.gaps} gaps, longest "
                  f"{settle.longest_gap_s * 1e3:.0f} ms); starting anyway", file=sys.stderr)
        for i in range(trials):
            direction = DIRECTIONS_DEG[i % 4]
            rng = np.random.default_rng([seed, i])
            azimuth = float(direction + rng.uniform(-8.0, 8.0))
            radius = float(rng.uniform(5.0, 10.0))
            client.reset(shape, seed * 1000 + i, azimuth, radius)
            search, _insertion = pair_for_direction(lib, direction)
            tag = search.skill_id.split("_")[-1]
            goal = "auto" if auto else f"pair:{tag}"
            trace.clear()
            phase[0] = "approach"
            by_phase.clear()
            outcome = client.execute(client.ExecuteSkill.Goal(skill_id=goal), goal_timeout_s, on_feedback)
            samples = np.array(list(trace), dtype=float).reshape(-1, 2)
            landing, landing_at = landing_force(samples[:, 0], samples[:, 1])
            row = {"trial": i, "direction_deg": direction, "azimuth_deg": round(azimuth, 2),
                   "offset_mm": round(radius, 2), "skills": goal, "success": bool(outcome.success),
                   "steps": int(outcome.steps), "reason": outcome.reason,
                   "max_force_n": round(float(samples[:, 1].max()), 1) if len(samples) else 0.0,
                   "landing_force_n": None if landing is None else round(landing, 1),
                   "landing_peak_after_s": None if landing_at is None else round(landing_at, 3),
                   "max_force_by_phase_n": {k: round(v, 1) for k, v in dict(by_phase).items()},
                   "search_slid": "slide" in by_phase}
            chosen = ""
            if auto:
                row.update(chosen_skill=outcome.chosen_skill, chosen_correct=outcome.chosen_skill == search.skill_id)
                chosen = f"classifier chose {outcome.chosen_skill or '(none)'}" + (
                    "" if row["chosen_correct"] else f" (the direction's: {search.skill_id})") + ", "
            rows.append(row)
            if not quiet:
                print(f"trial {i}: {direction:.0f} deg {radius:.1f} mm -> {chosen}{outcome.reason} "
                      f"({outcome.steps} steps)", file=sys.stderr)
    finally:
        rclpy.try_shutdown()
        spinner.join(5.0)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    return rows
