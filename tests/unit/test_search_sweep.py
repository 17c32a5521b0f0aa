"""What the peg's outline lets the executor do, on the real cell.

The hole search's sideways slide (ExecutionConfig.search_sweep_distance): a tilt can dip a
corner into the hole only if some corner is over the opening; from a start shifted toward one
of the peg's vertices none is. Given the peg's outline the executor sees that the tilt found
nothing and slides the tilted peg across the tilt until a corner drops in.

The insertion's corner alignment (ExecutionConfig.corner_align_deg): a skill learned on the
rectangle leans toward the rectangle's corner. On another peg the vertex the search left in the
hole can lie far from that side (on the triangle 48-60 degrees); given the outline, the
insertion turns its push and tilt about the vertical toward that vertex, and changes nothing
when the vertex is within the threshold.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from peghole_dmp.admittance import rotation_matrix_from_rotvec, rotvec_from_rotation_matrix
from peghole_dmp.dmp import DMP
from peghole_dmp.execution import (
    ExecutionConfig,
    SkillExecutor,
    force_frame,
    measured_dmp_state,
    run_skill_in_process,
)
from peghole_dmp.kinematics import flange_transform

cell_module = pytest.importorskip("peghole_sim_bridge.cell")
skills = pytest.importorskip("peghole_learner.skills")

RADIUS_M = 0.007
N_STEPS = 60


@pytest.fixture(scope="module")
def cell():
    return cell_module.Cell(cell_module.CellConfig(start_height_m=0.003))


@pytest.fixture(scope="module")
def config():
    cfg = skills.execution_config()
    assert cfg.search_sweep_distance > 0.0 and cfg.corner_align_deg > 0.0
    return cfg


def _stage(cell, shape, azimuth_deg, seed, radius_m=RADIUS_M):
    """The peg ``radius_m`` from the hole toward ``azimuth_deg`` (hole frame), and a 6 degree tilt
    DMP that lowers the side facing the hole (state: rotation vector in the start TCP frame)."""
    cell.reset_offset_from_hole(shape, seed, math.radians(azimuth_deg), radius_m, start_height_m=0.003)
    az = cell.hole_yaw + math.radians(azimuth_deg)
    toward_hole = -np.array([math.cos(az), math.sin(az), 0.0])
    axis = np.cross([0.0, 0.0, 1.0], toward_hole)  # turning about it lowers the toward-hole side
    R_start = (flange_transform(cell.joint_positions()) @ cell.tcp_transform)[:3, :3]
    tilt = R_start.T @ (math.radians(6.0) * axis)
    s = np.clip(np.arange(N_STEPS) * 0.02 / 0.8, 0.0, 1.0)
    return DMP(3, 15).fit(np.outer(np.sin(0.5 * np.pi * s) ** 2, tilt)), toward_hole[:2]


def _search(cell, dmp, config, outline=True):
    executor = SkillExecutor("hole_search", dmp, cell.tcp_transform, config=config,
                             peg_outline=cell.spec.peg_outline if outline else None)
    result = run_skill_in_process(cell, executor, config.time_limit("hole_search", N_STEPS))
    return executor, result


@pytest.mark.parametrize("shape, azimuth_deg, seed", [("triangle", 285.0, 1), ("triangle", 300.0, 2),
                                                      ("star", 210.0, 3)])
def test_a_search_whose_tilt_finds_no_hole_slides_the_tilted_peg_sideways_until_a_corner_drops_in(
        cell, config, shape, azimuth_deg, seed):
    dmp, _ = _stage(cell, shape, azimuth_deg, seed)
    tilt_only, result = _search(cell, dmp, replace(config, search_sweep_distance=0.0))
    assert result.status == "completed"
    assert tilt_only.sweep_samples == 0 and tilt_only.sweep_found is False
    assert cell.lowest_corner_depth_m() < cell.config.max_penetration_m  # the whole peg on the plate

    dmp, _ = _stage(cell, shape, azimuth_deg, seed)
    swept, result = _search(cell, dmp, config)
    assert result.status == "completed", result.reason
    assert swept.sweep_found is True and 0 < swept.sweep_samples < config.sweep_s / dmp.dt
    # The executor judged it from its kinematics and the outline; the cell's truth agrees.
    assert cell.lowest_corner_depth_m() >= config.search_found_depth - 5e-5
    assert cell.max_penetration_m <= cell.config.max_penetration_m
    assert result.log.n_samples == N_STEPS + swept.sweep_samples


def test_a_search_whose_tilt_found_the_hole_does_not_slide(cell, config):
    dmp, _ = _stage(cell, "rect", 30.0, 1)
    executor, result = _search(cell, dmp, config)
    assert result.status == "completed"
    assert executor.sweep_found is True and executor.sweep_samples == 0
    assert result.log.n_samples == N_STEPS


def test_without_an_outline_the_search_holds_its_position_as_before(cell, config):
    dmp, _ = _stage(cell, "triangle", 285.0, 1)
    executor, result = _search(cell, dmp, config, outline=False)
    assert executor.sweep_found is None and executor.sweep_samples == 0
    assert result.log.n_samples == N_STEPS
    assert cell.lowest_corner_depth_m() < cell.config.max_penetration_m


def test_where_there_is_no_hole_the_slide_goes_to_one_side_then_across_to_the_other_and_ends(cell, config):
    # The 20 mm wide peg 32 mm from the hole across its long side: no slide of 6 mm finds it (as at
    # the blocked location of the learning's rollouts).
    dmp, toward_hole = _stage(cell, "rect", 90.0, 1, radius_m=0.032)
    executor, result = _search(cell, dmp, config)
    assert result.status == "completed", result.reason
    assert executor.sweep_found is False
    # Ended by the peg's reach, not by the time bound: 3 distances at the slide's speed and the lag.
    path_samples = 3.0 * config.search_sweep_distance / (config.search_sweep_speed * dmp.dt)
    assert path_samples <= executor.sweep_samples < config.sweep_s / dmp.dt
    path = result.log.tcp_position[N_STEPS - 1:, :2] - result.log.tcp_position[N_STEPS - 1, :2]
    across = np.array([-toward_hole[1], toward_hole[0]])
    sideways, along = path @ across, path @ toward_hole
    d = config.search_sweep_distance
    # The peg itself went the whole distance to one side and then to the other (the plate's
    # friction holds it behind its set-point), and never toward the hole.
    # (measured from the set-point where the slide began, which the TCP trails by a fraction of a mm)
    assert sideways.max() >= d - 5e-4 and -sideways.min() >= d - 5e-4
    assert max(sideways.max(), -sideways.min()) < d + 1e-3
    assert np.abs(along).max() < 1e-3
    assert cell.max_penetration_m <= cell.config.max_penetration_m


@pytest.mark.parametrize("outline", [np.zeros((2, 2)), np.zeros((4, 3)), np.full((4, 2), np.nan)])
def test_a_bad_outline_is_refused_naming_its_shape(outline):
    dmp = DMP(3, 5).fit(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="peg_outline"):
        SkillExecutor("hole_search", dmp, np.eye(4), peg_outline=outline)


@pytest.mark.parametrize("field, value", [("search_sweep_distance", -0.001), ("search_sweep_speed", 0.0),
                                          ("search_found_depth", 0.0), ("search_sweep_speed", float("nan"))])
def test_impossible_sweep_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        ExecutionConfig(**{field: value})


def test_the_time_limit_leaves_room_for_the_slide():
    plain = ExecutionConfig(approach_timeout=5.0)
    swept = replace(plain, search_sweep_distance=0.006, search_sweep_speed=0.004)
    # 3 distances of path and 2 of lag behind the set-point, at 4 mm/s
    assert swept.time_limit("hole_search", 100) - plain.time_limit("hole_search", 100) == pytest.approx(7.5)
    assert swept.time_limit("peg_insertion", 100) == plain.time_limit("peg_insertion", 100)


# ----------------------------------------------------------------------------- corner alignment
def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _found(cell, shape, azimuth_deg, seed, config):
    """A search with the outline from ``_stage``'s start that ends with a corner in the hole."""
    dmp, _ = _stage(cell, shape, azimuth_deg, seed)
    search, result = _search(cell, dmp, config)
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
    search = _found(cell, "triangle", 25.0, 2, config)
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
    search = _found(cell, "triangle", 25.0, 2, config)
    executor, _ = _insertion(cell, search, replace(config, corner_align_deg=0.0), seconds=0.2)
    assert executor.corner_turned is False and abs(executor.corner_offset_deg) > 40.0


@pytest.mark.parametrize("shape, azimuth_deg", [("rect", 30.0), ("rect", 210.0)])
def test_a_corner_within_the_threshold_changes_nothing(cell, config, shape, azimuth_deg):
    logs = []
    for outline in (True, False):
        search = _found(cell, shape, azimuth_deg, 2, config)  # the same reset and search both times
        executor, result = _insertion(cell, search, config, outline=outline)
        if outline:
            assert executor.corner_offset_deg is not None and abs(executor.corner_offset_deg) < config.corner_align_deg
        assert executor.corner_turned is False
        logs.append(result.log)
    for key in ("q", "dmp_setpoint", "dmp_measured"):
        np.testing.assert_array_equal(getattr(logs[0], key), getattr(logs[1], key))


def test_the_rectangle_skills_insert_a_triangle_from_30_degrees_only_with_the_turn(tiny_rect_library, cell,
                                                                                   config):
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
