r"""Self-learning episodes through the node graph: the :data:`RolloutFn` of the learner node.

The same episode as :mod:`peghole_learner.rollouts` runs in process, but on the robot's own
interfaces, in real time, as it would on a real cell:

1. **Reset.** The sim bridge's ``/peghole/reset_episode`` service (on a real cell: a person or a
   fixture; the service is the hook) with the shape, the request's seed and a start 5-10 mm from
   the true hole toward the skill's direction (+-8 deg), drawn from the seed as
   :func:`peghole_learner.skills.random_start` draws them; the vision error comes from the seed.
2. **Execute.** One ExecuteSkill goal ``pair:<tag>`` whose learned stage (``learned_skill_id``)
   runs the request's weights, exploration, target X^g and length T, with the learner's stop
   signals (:class:`peghole_dmp.skill_sequence.LearningOverride`): a hole search stops when its
   set-point is within ``stop_tolerance`` of X^g, and the partner insertion verifies it,
   succeeding once the TCP is ``verify_depth_mm`` below where the search met the plate; a learned
   insertion stops at full depth (at once with ``stop_at_target``, else after its horizon).
   Only this verification runs here: a context with ``verification="corner"`` is refused for a
   hole search (the pair goal does not end at the search).
   An insertion rollout whose fixed hole search fails is reset from a derived start, up to
   ``stage_attempts`` times, as in process.
3. **Reward.** The result carries the learned stage's trace (DMP set-points and phase, the
   Table 1 state per 50 Hz row, the FT reading per row, the surface height); the eq. 8 / eq. 9
   rewards and the outcome are computed by the same functions as in process
   (:func:`~peghole_learner.rollouts.reward_for`, :func:`~peghole_learner.rollouts.skill_outcome`).

:class:`EpisodeClient` is the ROS side (one rclpy node's service and action clients, spun by
another thread); :func:`goal_for_request` and :func:`outcome_from_result` are pure and tested
without ROS.
"""
from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from peghole_learner.rollouts import RolloutContext, empty_outcome, partner_skill, reward_for, skill_outcome
from peghole_learner.self_learning import RolloutOutcome, RolloutRequest

__all__ = ["EpisodeClient", "GraphRollout", "goal_for_request", "outcome_from_result", "start_for_seed",
           "in_executor"]

RESET_SERVICE = "/peghole/reset_episode"
ACTION_NAME = "/peghole/execute_skill"


def in_executor(executor, make_future):
    """A future (an executor task) of ``make_future()``'s result, the call made in the thread
    that spins ``executor``.

    For rclpy calls from another thread: ActionClient.send_goal_async (and the goal handle's
    get_result_async / cancel_goal_async) register their future after sending the request, so a
    response handled by the spinning thread in between is lost and the future never completes
    (ros2/rclpy#1123).
    """
    async def run():
        return await make_future()

    return executor.create_task(run)


def start_for_seed(seed: int, direction_deg: float, offset_mm: tuple = (5.0, 10.0)) -> tuple[float, float]:
    """(azimuth deg, radius mm) of an episode start: the draws of ``random_start`` for ``seed``."""
    rng = np.random.default_rng(int(seed))
    azimuth = float(direction_deg + rng.uniform(-8.0, 8.0))
    radius = float(rng.uniform(*offset_mm))
    return azimuth, radius


def _pair_tag(skill, partner) -> str:
    tag = skill.skill_id.split("_")[-1]
    if partner.skill_id.split("_")[-1] != tag:
        raise ValueError(f"the graph runner executes pair:<tag> goals: {skill.skill_id} needs a partner with tag "
                         f"{tag!r}, the library pairs it with {partner.skill_id}")
    return tag


def goal_for_request(context: RolloutContext, skill, partner, request: RolloutRequest, goal_cls):
    """The ExecuteSkill goal (``goal_cls()``) of one request: ``pair:<tag>`` with the learned stage."""
    tag = _pair_tag(skill, partner)
    goal = goal_cls()
    goal.skill_id = f"pair:{tag}"
    goal.learned_skill_id = skill.skill_id
    goal.weights = np.asarray(request.weights, dtype=float).ravel().tolist()
    goal.exploration = ([] if request.exploration is None
                        else np.asarray(request.exploration, dtype=float).ravel().tolist())
    goal.learned_target = np.asarray(request.target, dtype=float).ravel().tolist()
    goal.learned_length = int(request.length)
    goal.stop_at_target = bool(request.stop_at_target)
    goal.stop_tolerance = float(request.stop_tolerance)
    if skill.skill_type == "hole_search":
        goal.stop_depth_m = float(context.verify_depth_mm) * 1e-3
    return goal


def _trace(result, dmp):
    """The learned stage's trace of a result as (rollout, log) namespaces, or None."""
    n_dims = int(result.learned_dims)
    positions = np.asarray(result.learned_positions, dtype=float)
    rl_dims = int(result.learned_rl_dims)
    rl = np.asarray(result.learned_rl_state, dtype=float)
    if n_dims == 0 or positions.size < 2 * n_dims or rl_dims == 0 or rl.size == 0:
        return None
    positions = positions.reshape(-1, n_dims)
    phase = np.asarray(result.learned_phase, dtype=float)
    if phase.shape != (positions.shape[0],):
        raise ValueError(f"execute_skill result: learned_phase has {phase.size} values for {positions.shape[0]} samples")
    rl = rl.reshape(-1, rl_dims)
    index = np.asarray(result.learned_dmp_index, dtype=int)
    wrench = np.asarray(result.learned_wrench, dtype=float).reshape(-1, 6)
    measured = np.asarray(result.learned_measured, dtype=float)
    if measured.size != rl.shape[0] * n_dims:
        raise ValueError(f"execute_skill result: learned_measured has {measured.size} values for {rl.shape[0]} rows "
                         f"of {n_dims} DMP dimensions")
    measured = measured.reshape(-1, n_dims)
    if not (index.shape[0] == wrench.shape[0] == rl.shape[0]):
        raise ValueError(f"execute_skill result: {rl.shape[0]} state rows, {index.shape[0]} DMP indices and "
                         f"{wrench.shape[0]} wrench rows")
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(rl)) and np.all(np.isfinite(wrench))
            and np.all(np.isfinite(measured))):
        raise ValueError("execute_skill result: non-finite values in the learned stage's trace")
    rollout = SimpleNamespace(n_steps=positions.shape[0], positions=positions,
                              activations=dmp.basis_activations(phase))
    return SimpleNamespace(rollout=rollout, log=SimpleNamespace(dmp_index=index, wrench=wrench, rl_state=rl,
                                                                dmp_measured=measured))


def outcome_from_result(context: RolloutContext, skill, request: RolloutRequest, result, hole_depth_m: float,
                        info: dict) -> RolloutOutcome:
    """Rewards and outcome of one ExecuteSkill result (the in-process definitions)."""
    dmp = skill.dmp.with_weights(np.asarray(request.weights, dtype=float))
    reward = reward_for(context, skill.skill_type)
    floor = math.exp(-reward.max_exponent)
    surface = float(result.surface_height)
    final_z = float(result.final_tcp_z)
    depth = surface - final_z if math.isfinite(surface) and math.isfinite(final_z) else float("nan")
    info.update(success=bool(result.success), reason=str(result.reason), status=str(result.learned_status),
                goal_steps=int(result.steps), depth_mm=round(depth * 1e3, 3) if math.isfinite(depth) else None)
    trace = _trace(result, dmp)
    if trace is None:
        info.update(steps=0, dmp_samples=0)
        return empty_outcome(dmp, request, floor, info)
    rl = trace.log.rl_state
    info.update(steps=int(rl.shape[0]), dmp_samples=int(trace.rollout.n_steps))
    reached = bool(result.success)
    if skill.skill_type == "peg_insertion":
        reward = replace(reward, z_target=surface - hole_depth_m)
        rows = reward(rl[:, :3], rl[:, 3:6], rl[:, 6])
        return skill_outcome(trace, rows, request, reached, 1.0, info, measured_states=True)
    rows = reward(rl[:, :3], rl[:, 3:6], rl[:, 6:9])
    info["verified"] = reached
    return skill_outcome(trace, rows, request, reached, 1.0 if reached else context.verification_penalty, info)


class EpisodeClient:
    """The reset service and the execute-skill action of one rclpy node spun by ``executor`` in
    another thread.

    Calls block the calling thread (the learner's). The requests themselves are sent from the
    executor's thread (as tasks): rclpy's ActionClient registers a goal's future after sending the
    request, so a response that arrives in between, handled by the spinning thread, is lost and
    the future never completes (ros2/rclpy#1123; seen here: a goal "not answered" under load).
    """

    def __init__(self, node, executor, reset_service: str = RESET_SERVICE, action_name: str = ACTION_NAME):
        from rclpy.action import ActionClient

        from peghole_interfaces.action import ExecuteSkill
        from peghole_interfaces.srv import ResetEpisode

        self.node = node
        self.executor = executor
        self.ExecuteSkill, self.ResetEpisode = ExecuteSkill, ResetEpisode
        self.reset_client = node.create_client(ResetEpisode, reset_service)
        self.action = ActionClient(node, ExecuteSkill, action_name)
        self._handle = None

    def _in_executor(self, make_future):
        return in_executor(self.executor, make_future)

    @staticmethod
    def _wait(future, timeout: float, what: str):
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            raise TimeoutError(f"{what}: no answer within {timeout:.0f} s")
        return future.result()

    def wait_ready(self, timeout: float = 30.0) -> None:
        if not self.reset_client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"the reset service {RESET_SERVICE} did not appear within {timeout:.0f} s")
        if not self.action.wait_for_server(timeout_sec=timeout):
            raise TimeoutError(f"the action server {ACTION_NAME} did not appear within {timeout:.0f} s")

    def reset(self, shape: str, seed: int, azimuth_deg: float, radius_mm: float, timeout: float = 20.0):
        request = self.ResetEpisode.Request(shape=shape, seed=int(seed) & 0xFFFFFFFF, use_start_offset=True,
                                            start_azimuth=math.radians(azimuth_deg), start_radius=radius_mm * 1e-3)
        response = self._wait(self._in_executor(lambda: self.reset_client.call_async(request)), timeout,
                              "reset_episode")
        if not response.success:
            raise RuntimeError(f"reset_episode refused: {response.message}")
        return response

    def execute(self, goal, timeout: float, feedback: Callable | None = None):
        handle = self._wait(self._in_executor(lambda: self.action.send_goal_async(goal, feedback_callback=feedback)),
                            20.0, "execute_skill goal")
        if not handle.accepted:
            raise RuntimeError(f"execute_skill goal {goal.skill_id!r} (learned {goal.learned_skill_id!r}) rejected; "
                               "see the skill_executor log")
        self._handle = handle
        try:
            return self._wait(self._in_executor(handle.get_result_async), timeout, "execute_skill result").result
        except BaseException:
            self.cancel()
            raise
        finally:
            self._handle = None

    def cancel(self) -> None:
        """Cancel the goal in progress (the arm stops through ruckig); no-op without one."""
        handle = self._handle
        if handle is not None:
            try:
                self._wait(self._in_executor(handle.cancel_goal_async), 5.0, "cancel")
            except Exception:  # noqa: BLE001 - best effort on the way out; the executor's watchdogs remain
                pass


class GraphRollout:
    """``GraphRollout(client, context)(request) -> RolloutOutcome`` through the node graph.

    Parameters
    ----------
    client : EpisodeClient
    context : RolloutContext
        As in process (library, skill, shape, direction, rewards, verification depth).
    on_episode : callable(dict), optional
        Called with {"phase": ..., ...} at the reset, on every feedback phase change and at the
        end (the learner node publishes these as EpisodeStatus).
    goal_timeout_s : float
    stop_requested : callable() -> bool, optional
        Checked before every reset and after every goal: True raises KeyboardInterrupt (the
        learner's last checkpoint stays; the interrupted iteration is rerun on resume).
    """

    def __init__(self, client: EpisodeClient, context: RolloutContext, on_episode: Callable | None = None,
                 goal_timeout_s: float = 120.0, stop_requested: Callable[[], bool] | None = None):
        from peghole_learner.library import SkillLibrary
        from peghole_sim_bridge.shapes import ShapeCatalogue

        self.client = client
        self.context = context
        self.on_episode = on_episode or (lambda _event: None)
        self.goal_timeout_s = float(goal_timeout_s)
        self.stop_requested = stop_requested or (lambda: False)
        self.library = SkillLibrary.load(context.library)
        self.skill = self.library[context.skill_id]
        self.partner = self.library[context.partner_id] if context.partner_id else partner_skill(self.library, self.skill)
        _pair_tag(self.skill, self.partner)
        self.direction = context.direction_deg if context.direction_deg is not None else self.skill.direction_deg
        if self.direction is None:
            raise ValueError(f"skill {self.skill.skill_id} has no direction; give RolloutContext.direction_deg")
        if context.verification != "insertion" and self.skill.skill_type == "hole_search":
            # The pair goal verifies a search by its insertion; it does not end at the search.
            raise ValueError(f"hole-search verification {context.verification!r} is supported by the in-process "
                             "runner only; the node graph verifies by the partner insertion ('insertion')")
        self.hole_depth_m = float(ShapeCatalogue.from_yaml()[context.shape].depth)
        self.episodes = 0

    def __call__(self, request: RolloutRequest) -> RolloutOutcome:
        if int(request.hold_until) > 0:
            # The action has no "hold at the target" yet: refuse rather than pad silently.
            raise ValueError("self_learning.target_hold 'measured' is supported by the in-process runner only; "
                             "use 'padded' on the node graph")
        attempts = int(self.context.stage_attempts) if self.skill.skill_type == "peg_insertion" else 1
        info = {"seed": int(request.seed), "skill": self.skill.skill_id, "partner": self.partner.skill_id,
                "shape": self.context.shape, "direction_deg": float(self.direction), "runner": "graph"}
        for attempt in range(attempts):
            seed = int(request.seed) if attempt == 0 else int(
                np.random.SeedSequence([int(request.seed), attempt]).generate_state(1, np.uint32)[0])
            azimuth, radius = start_for_seed(seed, self.direction, tuple(self.context.offset_mm))
            info.update(start_seed=seed, azimuth_deg=round(azimuth, 3), offset_mm=round(radius, 3), attempt=attempt)
            if self.stop_requested():
                raise KeyboardInterrupt("stop requested")
            self.on_episode({"phase": "reset", "seed": seed, "episode": self.episodes})
            self.client.reset(self.context.shape, seed, azimuth, radius)
            goal = goal_for_request(self.context, self.skill, self.partner, request, self.client.ExecuteSkill.Goal)
            last_phase = ["reset"]

            def feedback(msg, last_phase=last_phase):
                phase = msg.feedback.phase
                if phase != last_phase[0]:
                    last_phase[0] = phase
                    self.on_episode({"phase": phase, "steps": int(msg.feedback.step), "episode": self.episodes})

            result = self.client.execute(goal, self.goal_timeout_s, feedback)
            if self.stop_requested():
                raise KeyboardInterrupt("stop requested")
            # An insertion rollout judged only from a found hole: retry when the fixed search failed.
            if result.success or int(result.learned_dims) > 0 or attempt == attempts - 1:
                break
        outcome = outcome_from_result(self.context, self.skill, request, result, self.hole_depth_m, info)
        self.on_episode({"phase": "done" if outcome.reached_target else "failed", "episode": self.episodes,
                         "steps": info.get("steps", 0), "reward": info.get("return_rows", 0.0),
                         "success": bool(outcome.reached_target), "reason": info.get("reason", ""),
                         "depth_m": (info.get("depth_mm") or float("nan")) * 1e-3})
        self.episodes += 1
        return outcome
