"""Algorithm 1's decision from the live classifier: one probe episode, then improve or generalise.

The learner node with ``process: auto`` does what the paper's Algorithm 1 does on a real cell:
the robot tries the task with the library it has ("auto" ExecuteSkill goal: approach, the
classifier names the hole search at first contact, search, insertion), and the classifier node
scores the reaction of the search on ``/peghole/classification``. The decision is taken from the
last classification received while the goal's feedback phase was "search" (its window, W samples
at 50 Hz, covers the end of the search reaction, as the demo's in-process scorer takes the state
after the last search sample):

- the skill: the hole-search skill (with an insertion partner) of highest log-likelihood in that
  message;
- the process: "improve" (iPoWER) when the classifier calls the reaction familiar (its TM test
  with margin and hysteresis), "generalise" (gPoWER from that skill) when unfamiliar.

:func:`decision_from_classification` is the pure part (tested without ROS);
:class:`ReactionProbe` runs the probe episode on an :class:`~peghole_learner.graph_rollout.EpisodeClient`.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping

import numpy as np

__all__ = ["CLASSIFICATION_TOPIC", "ProbeStopped", "decision_from_classification", "ReactionProbe", "probe_start",
           "run_probe", "within_searched_direction"]

CLASSIFICATION_TOPIC = "/peghole/classification"


def decision_from_classification(skill_ids, log_likelihoods, tm_log_likelihood: float, familiar: bool,
                                 candidates, searched_skill: str = "",
                                 directions: Mapping[str, float] | None = None) -> dict:
    """The decision of one classification message.

    Parameters
    ----------
    skill_ids : sequence of str, shape (n,)
    log_likelihoods : sequence of float, shape (n,)
        The message's per-skill log-likelihoods of the window.
    tm_log_likelihood : float
    familiar : bool
        The classifier's decision (TM test with margin and hysteresis).
    candidates : collection of str
        Skills that may be chosen (hole searches with an insertion partner).
    searched_skill : str, optional
        The hole search the episode ran (the "auto" goal's ``chosen_skill``); with
        ``directions`` ({skill_id: direction_deg}) the skill is chosen among those of its
        direction (:func:`within_searched_direction`; ``familiar`` is then False when a skill of
        another direction is more likely). "", a skill without a direction, or a direction no
        scored candidate has: the most likely candidate.

    Returns
    -------
    dict with ``process`` ("improve" or "generalise"), ``skill_id``, ``log_likelihood``,
    ``tm_log_likelihood``, ``familiar``, ``log_likelihoods`` (of the candidates),
    ``most_likely_skill`` (of all candidates) and ``searched_skill``.
    """
    ids = list(skill_ids)
    values = np.asarray(log_likelihoods, dtype=float)
    if values.shape != (len(ids),):
        raise ValueError(f"log_likelihoods has shape {values.shape}, expected ({len(ids)},) for the skill ids")
    allowed = set(candidates)
    scored = {s: float(v) for s, v in zip(ids, values) if s in allowed and math.isfinite(float(v))}
    if not scored:
        raise ValueError(f"the classification scores none of the candidate skills {sorted(candidates)} "
                         f"(it has {ids})")
    if not math.isfinite(float(tm_log_likelihood)):
        raise ValueError(f"the classification's TM log-likelihood is {tm_log_likelihood}")
    most_likely = min(scored, key=lambda s: (-scored[s], s))
    skill_id = most_likely
    if searched_skill and directions is not None and directions.get(searched_skill) is not None:
        try:
            skill_id, familiar = within_searched_direction(scored, {s: directions.get(s) for s in
                                                                    set(scored) | {searched_skill}},
                                                           searched_skill, familiar)
        except ValueError:  # no scored candidate of that direction: the most likely of all
            pass
    return {"process": "improve" if familiar else "generalise", "skill_id": skill_id,
            "log_likelihood": scored[skill_id], "tm_log_likelihood": float(tm_log_likelihood),
            "familiar": bool(familiar), "log_likelihoods": scored, "most_likely_skill": most_likely,
            "searched_skill": searched_skill}


def within_searched_direction(log_likelihoods: Mapping[str, float], directions: Mapping[str, float],
                              searched_skill: str, familiar: bool) -> tuple[str, bool]:
    """Algorithm 1's skill among those of the direction the search ran: (skill id, familiar).

    The most likely skill of ``searched_skill``'s direction (of the skills in both mappings);
    a reaction that a skill of another direction explains better is unfamiliar to it, whatever
    the TM said. Why: the likelihoods of an unfamiliar reaction say little about the direction
    (measured: the star's search toward 30 degrees was explained best by the 120-degree HMM, and
    gPoWER from that skill, searching the wrong way, never found the hole in 25 iterations),
    while the skill the robot ran is known.

    Raises
    ------
    ValueError
        ``searched_skill`` has no direction in ``directions``, or no scored skill shares it.
    """
    if searched_skill not in directions or directions[searched_skill] is None:
        raise ValueError(f"the searched skill {searched_skill!r} has no direction (known: {sorted(directions)})")
    scored = {s: float(v) for s, v in log_likelihoods.items() if s in directions and math.isfinite(float(v))}
    same = [s for s in scored if directions[s] == directions[searched_skill]]
    if not same:
        raise ValueError(f"no scored skill has the direction of {searched_skill!r} ({directions[searched_skill]} deg)")
    best_all = min(scored, key=lambda s: (-scored[s], s))
    best = min(same, key=lambda s: (-scored[s], s))
    return best, bool(familiar) and best == best_all


def probe_start(seed: int, direction_deg: float | None, offset_mm: tuple = (5.0, 10.0)) -> tuple[int, float, float]:
    """(episode seed, azimuth deg, radius mm) of the probe, drawn from a seed derived from the
    run's (so the probe is none of the learning episodes but the same on a resume): toward
    ``direction_deg`` (+-8 deg) when given, else from anywhere around the hole."""
    from peghole_learner.graph_rollout import start_for_seed

    episode_seed = int(np.random.SeedSequence([int(seed), 0xA1C0]).generate_state(1, np.uint32)[0])
    if direction_deg is None:
        rng = np.random.default_rng([episode_seed, 1])
        return episode_seed, float(rng.uniform(0.0, 360.0)), float(rng.uniform(*offset_mm))
    azimuth, radius = start_for_seed(episode_seed, float(direction_deg), tuple(offset_mm))
    return episode_seed, azimuth, radius


class ProbeStopped(RuntimeError):
    """The probe episode ended before its search phase; ``reason`` is the goal's result reason
    (a safety stop such as ``stale_joint_states``, ``no_classification``, ``no_contact``)."""

    def __init__(self, message: str, reason: str):
        super().__init__(message)
        self.reason = reason


def run_probe(run: Callable[[], dict], attempts: int, on_retry: Callable[[int, str], None] | None = None) -> dict:
    """``run()`` until it returns a decision, at most ``attempts`` times.

    Only a :class:`ProbeStopped` (the episode ended before its search: a safety stop such as a
    late joint state says nothing about the reaction) is retried, with ``on_retry(k, reason)``
    before attempt k + 1; the last one propagates. The decision gains ``probe_attempts`` and
    ``probe_stopped`` (the reasons of the stopped attempts).
    """
    if isinstance(attempts, bool) or not isinstance(attempts, int) or attempts < 1:
        raise ValueError(f"probe attempts must be an integer >= 1, got {attempts!r}")
    stopped: list[str] = []
    while True:
        try:
            decision = run()
        except ProbeStopped as exc:
            stopped.append(exc.reason)
            if len(stopped) >= attempts:
                raise
            if on_retry is not None:
                on_retry(len(stopped), exc.reason)
            continue
        decision.update(probe_attempts=len(stopped) + 1, probe_stopped=stopped)
        return decision


class ReactionProbe:
    """One "auto" episode with the classifier's messages collected; :meth:`run` returns the decision.

    Parameters
    ----------
    node : rclpy.node.Node
        The learner's node (its executor spins in another thread).
    client : EpisodeClient
    """

    def __init__(self, node, client, topic: str = CLASSIFICATION_TOPIC):
        from peghole_interfaces.msg import Classification

        self.client = client
        self._lock = threading.Lock()
        self._messages: deque = deque(maxlen=5000)  # (monotonic receive time, message)
        self._phases: list = []  # (monotonic time, phase)
        self.topic = topic
        self.subscription = node.create_subscription(Classification, topic, self._on_classification, 50)

    def _on_classification(self, msg) -> None:
        with self._lock:
            self._messages.append((time.monotonic(), msg))

    def wait_for_classifications(self, timeout_s: float) -> None:
        """Block until a classification arrives: the classifier node loads its library and builds
        its models after the executor is up, and a probe started before it publishes ends with
        "no_classification" (seen on the graph: the classifier's first message 7 s after the
        executor's). Raises RuntimeError after ``timeout_s``."""
        deadline = time.monotonic() + float(timeout_s)
        while time.monotonic() < deadline:
            with self._lock:
                if self._messages:
                    return
            time.sleep(0.05)
        raise RuntimeError(f"no classification on {self.topic} within {timeout_s:.0f} s: is the classifier node "
                           "running with the same library?")

    def _on_feedback(self, msg) -> None:
        phase = msg.feedback.phase
        with self._lock:
            if not self._phases or self._phases[-1][1] != phase:
                self._phases.append((time.monotonic(), phase))

    def run(self, shape: str, seed: int, azimuth_deg: float, radius_mm: float, candidates, timeout_s: float,
            directions: Mapping[str, float] | None = None) -> dict:
        """Reset, run an "auto" goal, decide from the last classification of its search phase
        (among the skills of the searched direction, with ``directions``: see
        :func:`decision_from_classification`)."""
        with self._lock:
            self._messages.clear()
            self._phases.clear()
        self.client.reset(shape, seed, azimuth_deg, radius_mm)
        goal = self.client.ExecuteSkill.Goal()
        goal.skill_id = "auto"
        result = self.client.execute(goal, timeout_s, self._on_feedback)
        ended = time.monotonic()
        with self._lock:
            phases = list(self._phases) + [(ended, "end")]
            messages = list(self._messages)
        windows = [(t0, t1) for (t0, p), (t1, _) in zip(phases, phases[1:]) if p == "search"]
        if not windows:
            raise ProbeStopped(f"the probe episode never reached its search phase (result: {result.reason!r}); "
                               "no reaction to classify", str(result.reason))
        t0, t1 = windows[0]
        during = [m for t, m in messages if t0 <= t <= t1]
        if not during:
            raise RuntimeError("no classification arrived during the probe's search phase: is the classifier node "
                               f"running on {CLASSIFICATION_TOPIC}?")
        msg = during[-1]
        decision = decision_from_classification(list(msg.skill_ids), list(msg.log_likelihoods),
                                                float(msg.tm_log_likelihood), bool(msg.familiar), candidates,
                                                searched_skill=str(getattr(result, "chosen_skill", "")),
                                                directions=directions)
        decision.update(margin=float(msg.margin), window_length=int(msg.window_length),
                        classifications_in_search=len(during), search_s=round(t1 - t0, 3),
                        probe_success=bool(result.success), probe_reason=str(result.reason),
                        probe_steps=int(result.steps))
        return decision
