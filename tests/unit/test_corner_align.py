"""The insertion's corner alignment (ExecutionConfig.corner_align_deg) on the real cell.

A skill learned on the rectangle leans toward the rectangle's corner. On another peg the vertex
that the hole search left in the hole can lie far from that side (on the triangle 48-60
degrees): given the peg's outline, the insertion turns its push and tilt about the vertical
toward that vertex, and leaves everything as it was when the vertex is within the threshold.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from peghole_dmp.dmp import DMP
from peghole_dmp.execution import (
    ExecutionConfig,
    SkillExecutor,
    force_frame,
    measured_dmp_state,
    run_skill_in_process,
)
from peghole_dmp.admittance import rotation_matrix_from_rotvec, rotvec_from_rotation_matrix
from peghole_dmp.kinematics import flange_transform

cell_module = pytest.importorskip("peghole_sim_bridge.cell")
skills = pytest.importorskip("peghole_learner.skills")

RADIUS_M = 0.007
N_STEPS = 60


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def cell():
    return cell_module.Cell(cell_module.CellConfig(start_height_m=0.003))


@pytest.fixture(scope="module")
def config():
    cfg = skills.execution_config()
    assert cfg.corner_align_deg > 0.0 and cfg.search_sweep_distance > 0.0
    return cfg


def _search(cell, shape, azimuth_deg, seed, config):
    """The peg ``RADIUS_M`` from the hole toward ``azimuth_deg`` (hole frame), searched by a 6
    degree tilt that lowers the side facing the hole, with the outline (so it may slide)."""
    cell.reset_offset_from_hole(shape, seed, math.radians(azimuth_deg), RADIUS_M, start_height_m=0.003)
    az = cell.hole_yaw + math.radians(azimuth_deg)
    toward_hole = -np.array([math.cos(az), math.sin(az), 0.0])
    axis = np.cross([0.0, 0.0, 1.0], toward_hole)
    R_start = (flange_transform(cell.joint_positions()) @ cell.tcp_transform)[:3, :3]
    tilt = R_start.T @ (math.radians(6.0) * axis)
    s = np.clip(np.arange(N_STEPS) * 0.02 / 0.8, 0.0, 1.0)
    dmp = DMP(3, 15).fit(np.outer(np.sin(0.5 * np.pi * s) ** 2, tilt))
    search = SkillExecutor("hole_search", dmp, cell.tcp_transform, config=config, peg_outline=cell.spec.peg_outline)
    result = run_skill_in_process(cell, search, config.time_limit("hole_search", N_STEPS))
    assert result.status == "completed", result.reason
    assert search.sweep_found is True
    return search


def _insertion(cell, search, config, outline=True, seconds=1.0):
    """A constant insertion DMP (4 N down, 1 N toward the skill's side, no tilt change) run for
    ``seconds`` from where ``search`` left the peg."""
    vertical, upright = search.upright_pose
    dmp = DMP(6, 10).fit(np.tile([1.0, 0.0, -4.0, 0.0, 0.0, 0.0], (50, 1)))
    executor = SkillExecutor("peg_insertion", dmp, cell.tcp_transform, config=config,
                             initial_command=cell.last_command, rotation_reference=vertical,
                             surface_height=float(upright[2]), peg_outline=cell.spec.peg_outline if outline else None)
    result = run_skill_in_process(cell, executor, seconds)
    return executor, result


def _true_corner_offset_deg(cell) -> float:
    """From the simulator's pose of the peg (not the executor's kinematics): the angle about world
    z from the side the peg's tilt lowers to its lowest bottom vertex."""
    R = cell.tcp_pose().matrix()[:3, :3]
    outline = np.column_stack([cell.spec.peg_outline, np.zeros(len(cell.spec.peg_outline))])
    vertex = R @ outline[int(np.argmin(outline @ R[2]))]
    lowered = -R[:2, 2]
    offset = math.atan2(vertex[1], vertex[0]) - math.atan2(lowered[1], lowered[0])
    return math.degrees((offset + math.pi) % (2.0 * math.pi) - math.pi)


def test_the_turned_state_inverts_the_turned_command_and_the_turn_is_a_pure_swing():
    rng = np.random.default_rng(3)
    reference = rotation_matrix_from_rotvec(np.array([math.pi, 0.0, 0.0])) @ _rot_z(0.3)  # tool z down, yawed
    x = np.array([0.12, -0.05, 0.01])
    turn = _rot_z(math.radians(55.0))
    command = turn @ reference @ rotation_matrix_from_rotvec(x) @ reference.T @ turn.T @ reference
    force = rng.normal(size=3)
    world_force = turn @ force_frame(reference) @ force
    state = measured_dmp_state("peg_insertion", command, np.concatenate([world_force, np.zeros(3)]), np.eye(3),
                               reference, turn=turn)
    np.testing.assert_allclose(state[:3], force, atol=1e-12)
    np.testing.assert_allclose(state[3:], x, atol=1e-12)
    # Without the turn the same call is the unturned state.
    plain = reference @ rotation_matrix_from_rotvec(x)
    np.testing.assert_allclose(measured_dmp_state("peg_insertion", plain, np.zeros(6), np.eye(3), reference)[3:], x,
                               atol=1e-12)
    # The world-frame tilt (command @ reference^T) keeps its angle and turns its horizontal axis by
    # the turn's angle: the peg leans 55 degrees further round, its yaw about its own axis kept.
    swing = rotvec_from_rotation_matrix(plain @ reference.T)
    turned = rotvec_from_rotation_matrix(command @ reference.T)
    assert np.linalg.norm(turned) == pytest.approx(np.linalg.norm(swing), abs=1e-12)
    np.testing.assert_allclose(turned, turn @ swing, atol=1e-12)


def test_on_the_triangle_the_insertion_turns_toward_the_vertex_the_slide_put_in_the_hole(cell, config):
    # From 25 degrees the tilt lowers (nearly) the triangle's edge: the slide puts one vertex of it in.
    search = _search(cell, "triangle", 25.0, 2, config)
    truth = _true_corner_offset_deg(cell)
    assert 40.0 < abs(truth) < 70.0
    executor, result = _insertion(cell, search, config)
    assert executor.corner_turned is True
    assert executor.corner_offset_deg == pytest.approx(truth, abs=1.0)  # its kinematics agree with the cell
    assert result.log.n_samples > 10
    # After the 0.5 s ramp the peg leans toward that vertex: the side its tilt lowers has turned
    # most of the way round to it (the simulator's pose, not the executor's).
    assert abs(_true_corner_offset_deg(cell)) < 0.5 * abs(truth), (truth, _true_corner_offset_deg(cell))


def test_without_the_setting_the_offset_is_measured_but_nothing_turns(cell, config):
    search = _search(cell, "triangle", 25.0, 2, config)
    executor, _ = _insertion(cell, search, replace(config, corner_align_deg=0.0), seconds=0.2)
    assert executor.corner_turned is False and abs(executor.corner_offset_deg) > 40.0


@pytest.mark.parametrize("shape, azimuth_deg", [("rect", 30.0), ("rect", 210.0)])
def test_a_corner_within_the_threshold_changes_nothing(cell, config, shape, azimuth_deg):
    logs = []
    for outline in (True, False):
        search = _search(cell, shape, azimuth_deg, 2, config)  # the same reset and search both times
        executor, result = _insertion(cell, search, config, outline=outline)
        if outline:
            assert executor.corner_offset_deg is not None and abs(executor.corner_offset_deg) < config.corner_align_deg
        assert executor.corner_turned is False
        logs.append(result.log)
    for key in ("q", "dmp_setpoint", "dmp_measured"):
        np.testing.assert_array_equal(getattr(logs[0], key), getattr(logs[1], key))


def test_the_rectangle_skills_insert_a_triangle_from_30_degrees_only_with_the_turn(tiny_rect_library, cell, config):
    # The triangle's 30-degree starts (its edge toward the hole): the rectangle skills' insertion
    # pushes the vertex in the hole along the wall, away from the hole's corner, unless turned.
    from peghole_learner.library import SkillLibrary
    from peghole_learner.skills_cli import pair_for_direction

    search, insertion = pair_for_direction(SkillLibrary.load(tiny_rect_library), 30.0)
    runs = []
    for cfg in (config, replace(config, corner_align_deg=0.0)):
        skills.random_start(cell, "triangle", 30.0, np.random.default_rng([0, 0]), seed=0)
        runs.append(skills.run_skill_pair(cell, search, insertion, config=cfg, peg_outline=cell.spec.peg_outline))
    turned, unturned = runs
    assert turned.search_slid_samples == unturned.search_slid_samples > 0  # the same search, which slid
    assert turned.corner_turned is True and 40.0 < abs(turned.corner_offset_deg) < 70.0
    assert unturned.corner_turned is False and unturned.corner_offset_deg == turned.corner_offset_deg
    assert turned.success, turned.reason
    assert not unturned.success


@pytest.mark.parametrize("value", [-1.0, 181.0, float("nan")])
def test_impossible_corner_align_settings_are_refused_by_name(value):
    with pytest.raises(ValueError, match="corner_align_deg"):
        ExecutionConfig(corner_align_deg=value)
    with pytest.raises(ValueError, match="corner_align_ramp_s"):
        ExecutionConfig(corner_align_ramp_s=-abs(value) if math.isfinite(value) else value)
