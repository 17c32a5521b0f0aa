"""Run the teaching stand-in in process against a :class:`~peghole_sim_bridge.cell.Cell`."""
from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from peghole_sim_bridge.cell import Cell, PhysicsError
from peghole_sim_bridge.teacher import CONTROL_DT, Observation, ScriptedTeacher, TeachingPlan


@dataclass
class EpisodeResult:
    shape: str
    seed: int
    success: bool
    reason: str
    sim_time_s: float
    wall_time_s: float
    max_penetration_mm: float
    max_force_n: float
    final_depth_mm: float
    physics_wall_s: float = 0.0
    phases: dict = field(default_factory=dict)
    trace: dict | None = None

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


SUCCESS_CRITERION = (
    "the scripted teacher finishes, no physics error occurred (no MuJoCo warning, peg/plate "
    "penetration <= 0.1 mm at every 1 ms step), and after 0.1 s of settling the peg tip is "
    "within 1 mm of the hole axis and within 1 mm of the hole bottom (depth >= depth - 1 mm)"
)


def run_teaching_episode(cell: Cell, shape: str, seed: int, record: bool = False,
                         direction_deg: float | None = None, offset_mm: tuple[float, float] | None = None,
                         sensor_delay_ticks: int = 0) -> EpisodeResult:
    """One demonstration episode on ``cell``.

    Parameters
    ----------
    direction_deg : float, optional
        Place the peg at this azimuth (hole frame, degrees) from the true hole centre, with
        ``offset_mm`` (min, max) magnitude, instead of starting above the vision estimate.
        This is how demonstrations "from the four directions" are staged.
    record : bool
        Keep a 500 Hz trace (time, phase, q, wrench, tcp position) for recording.
    sensor_delay_ticks : int
        The hand sees the joint positions and the wrench this many control ticks (2 ms) late,
        as it does over topics (the graph's teacher client): a robustness check in process. A
        hand that feels late pushes with the graph's firmer tilt (``late_sensor``).
    """
    if not (isinstance(sensor_delay_ticks, int) and sensor_delay_ticks >= 0):
        raise ValueError(f"sensor_delay_ticks must be a non-negative int, got {sensor_delay_ticks!r}")
    rng = np.random.default_rng([seed, 0x7EAC])
    if direction_deg is None:
        cell.reset(shape=shape, seed=seed)
    else:
        lo, hi = offset_mm or (5.0, 10.0)
        azimuth = np.radians(direction_deg + rng.uniform(-8, 8))
        cell.reset_offset_from_hole(shape, seed, azimuth, rng.uniform(lo, hi) * 1e-3)
    plan = TeachingPlan.sample(rng, hole_xy=cell.hole_pose.pos[:2], yaw=cell.hole_yaw_estimate)
    if direction_deg is not None:
        plan = replace(plan, keep_offset=True)  # demonstrate the slide from the staged offset
    teacher = ScriptedTeacher(cell.spec, plan, cell.tcp_transform, plate_top_z=cell.hole_pose.pos[2], rng=rng,
                              late_sensor=sensor_delay_ticks > 0)
    steps_per_tick = int(round(CONTROL_DT / cell.dt))
    trace = {"t": [], "phase": [], "q": [], "wrench": [], "tcp": []} if record else None
    max_force = 0.0
    reason = ""
    physics_wall = 0.0
    clock = time.perf_counter
    t_wall = clock()
    seen = collections.deque(maxlen=sensor_delay_ticks + 1)
    try:
        while not teacher.done:
            w = cell.wrench()
            q = cell.joint_positions()
            seen.append((q, w))
            f = cell.true_wrench_cached()
            max_force = max(max_force, math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]))
            if record:
                trace["t"].append(cell.time)
                trace["phase"].append(teacher.phase)
                trace["q"].append(q)
                trace["wrench"].append(w)
                trace["tcp"].append(cell.tcp_position())
            q_seen, w_seen = seen[0]
            q_cmd, qd_cmd = teacher.tick(Observation(cell.time, q_seen, w_seen))
            cell.command_joint_positions(q_cmd, qd_cmd)
            t_phys = clock()
            cell.step(steps_per_tick)
            physics_wall += clock() - t_phys
        # Let the arm settle for a moment so the final state is physical, not transient.
        cell.step(100)
        reason = teacher.reason
    except PhysicsError as exc:
        reason = f"physics: {exc}"
    wall = time.perf_counter() - t_wall
    success = reason == "" and teacher.phase == "done" and cell.peg_in_hole()
    if not success and not reason:
        reason = f"peg not at full depth ({cell.insertion_depth_m() * 1e3:.2f} mm of {cell.spec.depth * 1e3:.1f})"
    phases = {}
    for t, ph in zip(teacher.log.t, teacher.log.phase):
        phases.setdefault(ph, [t, t])[1] = t
    return EpisodeResult(
        shape=shape, seed=seed, success=success, reason=reason, sim_time_s=cell.time, wall_time_s=wall,
        max_penetration_mm=cell.max_penetration_m * 1e3, max_force_n=max_force,
        final_depth_mm=cell.insertion_depth_m() * 1e3, phases={k: round(v[1] - v[0], 3) for k, v in phases.items()},
        physics_wall_s=physics_wall,
        trace={k: np.asarray(v) for k, v in trace.items()} if record else None,
    )
