"""The hole search's sideways slide (ExecutionConfig.search_sweep_distance) on the real cell.

A tilt can dip a corner into the hole only if some corner is over the opening; from a start
shifted toward one of the peg's vertices none is. Given the peg's outline the executor sees
that the tilt found nothing and slides the tilted peg across the tilt until a corner drops in.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from peghole_dmp.dmp import DMP
from peghole_dmp.execution import ExecutionConfig, SkillExecutor, run_skill_in_process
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
    assert cfg.search_sweep_distance > 0.0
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
