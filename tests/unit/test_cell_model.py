"""Model tests of the simulated cell, parametrised over every shape (MuJoCo Menagerie style:
build, step with noise, fail on any warning) plus kinematics, sensor and geometry checks."""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from peghole_dmp.kinematics import JOINT_TORQUE_MAX, LINK_MASSES, forward_kinematics
from peghole_sim_bridge.cell import Cell, CellConfig, CommandRejected, PhysicsError
from peghole_sim_bridge.freedrive import contact_wrench_at_tcp
from peghole_sim_bridge.model import ContactSettings, build_mjcf
from peghole_sim_bridge.shapes import ShapeCatalogue, ShapeSpec, hole_pieces, peg_pieces, signed_distance

CATALOGUE = ShapeCatalogue.from_yaml()
SHAPES = CATALOGUE.names()


@pytest.fixture(scope="module")
def cell():
    c = Cell(CellConfig.from_yaml())
    yield c
    c.close()


def test_the_five_paper_shapes_are_configured():
    assert set(SHAPES) >= {"rect", "triangle", "pentagon", "hexagon", "star"}


@pytest.mark.parametrize("shape", SHAPES)
def test_model_steps_with_noisy_controls_without_warnings(shape):
    """Menagerie-style: compile, perturb the controls randomly, and fail on any warning."""
    m = mujoco.MjModel.from_xml_string(build_mjcf(CATALOGUE[shape]))
    d = mujoco.MjData(m)
    d.qpos[:6] = [0.0, -1.3, 1.6, -1.87, -1.57, 0.0]
    rng = np.random.default_rng(0)
    for _ in range(500):
        d.ctrl[:] = d.qpos[:6] + rng.normal(0, 0.01, 6)
        mujoco.mj_step(m, d)
    assert np.all(d.warning.number == 0), [mujoco.mjtWarning(i).name for i in np.flatnonzero(d.warning.number)]
    assert np.all(np.isfinite(d.qpos))


@pytest.mark.parametrize("seed", range(5))
def test_model_forward_kinematics_equals_dh(cell, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, 6)
    cell.data.qpos[:6] = q
    mujoco.mj_kinematics(cell.model, cell.data)
    T = forward_kinematics(q)
    site = cell.data.site("ft_sensor")
    assert np.abs(site.xpos - T[:3, 3]).max() < 1e-9
    assert np.abs(site.xmat.reshape(3, 3) - T[:3, :3]).max() < 1e-9
    cell.reset(seed=0)


@pytest.mark.parametrize("shape", ["rect", "star"])
def test_lowest_corner_depth_is_the_peg_outline_posed_by_the_robots_kinematics(cell, shape):
    # Tilt the peg about a horizontal axis at the start pose: the lowest vertex of the outline,
    # posed by the DH chain and the TCP offset, against the cell's reading from the model.
    cell.reset(shape=shape, seed=1)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = cell.joint_positions() + np.concatenate([np.zeros(3), rng.uniform(-0.2, 0.2, 3)])
        cell.data.qpos[:6] = q
        mujoco.mj_kinematics(cell.model, cell.data)
        T = forward_kinematics(q) @ cell.tcp_transform
        outline = cell.spec.peg_outline
        z = (T[:3, :3] @ np.column_stack([outline, np.zeros(len(outline))]).T)[2] + T[2, 3]
        expected = cell.hole_pose.pos[2] - z.min()
        assert abs(cell.lowest_corner_depth_m() - expected) < 1e-9
        # tilted, a corner is lower than the tip (the outline's centre)
        assert cell.lowest_corner_depth_m() > cell.hole_pose.pos[2] - T[2, 3]
    cell.reset(seed=0)


def test_masses_and_torque_limits_are_the_ur3s(cell):
    m = cell.model
    masses = [m.body_mass[m.body(f"link{i + 1}").id] for i in range(6)]
    assert np.allclose(masses, LINK_MASSES)
    assert np.allclose(m.actuator_forcerange[:, 1], JOINT_TORQUE_MAX)
    assert np.allclose(m.actuator_forcerange[:, 0], -JOINT_TORQUE_MAX)


@pytest.mark.parametrize("shape", SHAPES)
def test_reset_places_hole_with_the_papers_vision_error(cell, shape):
    for seed in range(10):
        info = cell.reset(shape=shape, seed=seed)
        err = np.linalg.norm(info.hole_pose_estimate.pos[:2] - info.hole_pose.pos[:2]) * 1e3
        yaw_err = abs(np.degrees(cell.hole_yaw_estimate - cell.hole_yaw))
        assert 5.0 <= err <= 10.0
        assert 2.0 <= yaw_err <= 3.0


def test_same_seed_gives_bit_identical_trajectories(cell):
    def run():
        cell.reset(shape="rect", seed=4)
        q = cell.joint_positions()
        out = []
        for k in range(200):
            cell.command_joint_positions(q + 0.002 * np.sin(0.05 * k))
            cell.step(2)
            out.append(np.concatenate([cell.joint_positions(), cell.wrench()]))
        return np.array(out)

    a, b = run(), run()
    assert np.array_equal(a, b)
    cell.reset(shape="rect", seed=5)
    q = cell.joint_positions()
    cell.command_joint_positions(q)
    cell.step(2)
    assert not np.array_equal(a[0, 6:], cell.wrench())  # another seed, other noise


def test_an_episode_does_not_depend_on_the_shapes_loaded_before():
    # Regression: the servo's velocity feed-forward gain came from the last model compiled, so a
    # rect episode changed after a star one had been run in the same process.
    def run(cell):
        cell.reset(shape="rect", seed=4)
        q = cell.joint_positions()
        out = []
        for k in range(100):
            cell.command_joint_positions(q + 0.002 * np.sin(0.05 * k), 0.0001 * np.cos(0.05 * k) * np.ones(6))
            cell.step(2)
            out.append(cell.joint_positions())
        return np.array(out)

    fresh = Cell()
    a = run(fresh)
    fresh.reset(shape="star", seed=1)
    fresh.reset(shape="triangle", seed=1)
    assert np.array_equal(a, run(fresh))


def test_servo_tracks_setpoints_stiffly(cell):
    cell.reset(shape="rect", seed=1)
    q0 = cell.joint_positions()
    target = q0 + np.array([0.05, -0.03, 0.04, 0.02, -0.02, 0.05])
    for k in range(1, 251):  # ramp over 0.5 s at 500 Hz, then settle
        cell.command_joint_positions(q0 + (target - q0) * min(1.0, k / 200))
        cell.step(2)
    assert np.abs(cell.joint_positions() - target).max() < 1e-3


def test_wrench_is_payload_compensated_tared_and_noisy(cell):
    cell.reset(shape="rect", seed=2)
    samples = []
    q = cell.joint_positions()
    for _ in range(300):
        cell.command_joint_positions(q)
        cell.step(1)
        samples.append(cell.wrench())
    samples = np.array(samples)
    assert np.abs(samples.mean(axis=0)[:3]).max() < 0.1  # tared, weight compensated
    assert 0.05 < samples[:, :3].std(axis=0).mean() < 0.3  # FT300-like noise
    assert np.abs(cell.true_wrench()).max() < 1e-6


def test_ft_reading_averages_the_two_physics_steps_of_a_500_hz_period():
    """CellConfig.ft_average_steps = 2 (the default, see CellConfig): each reading is the mean of this physics
    step's sensor values and the previous one's, so a reading does not depend on which of the two
    steps of a command period it falls on. Checked open loop (the reading does not act on the
    physics) against the raw per-step sensor of an identical cell, with the arm accelerating so
    that the tool's inertial wrench changes every step."""
    from dataclasses import replace

    readings = {}
    for steps in (1, 2):
        c = Cell(replace(CellConfig.from_yaml(), ft_average_steps=steps))
        c.reset(shape="rect", seed=4)
        q0 = c.joint_positions()
        out = []
        for k in range(200):
            c.command_joint_positions(q0 + 0.03 * np.sin(2 * np.pi * 3.0 * k * 0.002) * np.ones(6))
            for _ in range(2):
                c.step(1)
                out.append(c.true_wrench().copy())
        readings[steps] = np.array(out)
        c.close()
    raw, averaged = readings[1], readings[2]
    # The inertial wrench changes from step to step by far more than the tolerance below ...
    assert np.abs(np.diff(raw[:, :3], axis=0)).max() > 0.1
    # ... and the averaged reading is the two steps' mean, up to the payload compensation (it
    # uses the current pose for both halves: millinewtons at this speed).
    np.testing.assert_allclose(averaged[1:], 0.5 * (raw[1:] + raw[:-1]), rtol=1e-3, atol=0.01)
    with pytest.raises(ValueError, match="ft_average_steps"):
        CellConfig(ft_average_steps=3)


def test_compiled_wrench_is_the_payload_compensation_written_with_numpy(cell):
    """Cell.true_wrench (compiled) against its formula transcribed with numpy, on an arm that
    accelerates (inertial wrench) and turns (the payload's weight moves in the sensor frame)."""
    cell.reset(shape="rect", seed=6)
    q0 = cell.joint_positions()
    m, d = cell.model, cell.data
    sid, bid = m.site("ft_sensor").id, m.body("tool0").id
    fa, ta = int(m.sensor_adr[m.sensor("ft_force").id]), int(m.sensor_adr[m.sensor("ft_torque").id])
    mass = float(m.body_subtreemass[bid])
    for k in range(100):
        cell.command_joint_positions(q0 + 0.01 * np.sin(2 * np.pi * 2.0 * k * 0.002) * np.array([1, 1, 1, 1, 1, 10.0]))
        previous = d.sensordata[np.r_[fa:fa + 3, ta:ta + 3]].copy()
        cell.step(1)
        R = d.site_xmat[sid].reshape(3, 3)
        com = (d.subtree_com[bid] - d.site_xpos[sid]) @ R
        weight = (mass * m.opt.gravity) @ R
        raw = d.sensordata[np.r_[fa:fa + 3, ta:ta + 3]]
        raw = 0.5 * (raw + previous) if cell.config.ft_average_steps == 2 else raw
        expected = np.concatenate([raw[:3] + weight, raw[3:] + np.cross(com, weight)])
        np.testing.assert_allclose(cell.true_wrench(), expected, rtol=1e-12, atol=1e-12)
    # The reading is that plus the sensor model's offset, bias and noise, minus the tare: its
    # noise has the FT300's spread around the true wrench.
    diffs = []
    for _ in range(200):
        cell.step(1)
        diffs.append(cell.wrench() - cell.true_wrench_cached())
    diffs = np.array(diffs)
    assert 0.05 < diffs[:, :3].std(axis=0).mean() < 0.3 and diffs[:, 3:].std(axis=0).mean() < 0.02


@pytest.mark.parametrize("force,height", [((5.0, 0.0, 0.0), 0.0), ((0.0, 4.0, 0.0), 0.03), ((0.0, 0.0, 6.0), 0.0)])
def test_contact_wrench_at_tcp_recovers_an_external_force(cell, force, height):
    """An external force applied on the tool is read back, with its moment about the TCP."""
    cell.reset(shape="rect", seed=1)
    d, m = cell.data, cell.model
    body = m.body("tool0").id
    for _ in range(300):
        point = cell.tcp_position() + np.array([0.0, 0.0, height])
        d.xfrc_applied[body, :3] = force
        d.xfrc_applied[body, 3:] = np.cross(point - d.xipos[body], force)
        cell.step(1)
    T_flange = forward_kinematics(cell.joint_positions())
    f, mom = contact_wrench_at_tcp(cell.true_wrench(), T_flange[:3, :3], T_flange[:3, 3], cell.tcp_position())
    assert np.allclose(f, force, atol=0.05)
    assert np.allclose(mom, np.cross([0.0, 0.0, height], force), atol=0.01)


def test_bad_commands_are_rejected(cell):
    cell.reset(shape="rect", seed=0)
    with pytest.raises(CommandRejected, match="shape"):
        cell.command_joint_positions(np.zeros(5))
    with pytest.raises(CommandRejected, match="non-finite"):
        cell.command_joint_positions(np.array([0, 0, np.nan, 0, 0, 0]))
    with pytest.raises(CommandRejected, match="limits"):
        cell.command_joint_positions(np.array([0, 0, 7.0, 0, 0, 0]))


def test_driving_the_peg_into_the_plate_fails_loudly():
    """Honest physics: forcing the stiff servo deep into the plate is a PhysicsError."""
    from peghole_dmp.kinematics import inverse_kinematics

    c = Cell(CellConfig.from_yaml())
    c.reset(shape="rect", seed=0, start_offset_xy=(0.02, 0.0))
    T = forward_kinematics(c.joint_positions(), c.tcp_transform)
    with pytest.raises(PhysicsError):
        q = c.joint_positions()
        for k in range(2000):
            T[2, 3] -= 0.0001  # 5 cm/s straight down onto the plate, beyond any force limit
            q = inverse_kinematics(T, q, c.tcp_transform)
            c.command_joint_positions(q)
            c.step(2)
    c.close()


@pytest.mark.parametrize("shape", SHAPES)
def test_hole_is_peg_offset_by_half_the_clearance(shape):
    spec = CATALOGUE[shape]
    mirrored = spec.peg_outline * [1, -1]
    d = signed_distance(spec.hole_outline, mirrored)
    assert np.allclose(d, 0.0, atol=1e-9) is False  # vertices of the peg are inside the hole
    # every peg vertex is inside the hole and at least clearance/2 from its boundary
    assert np.all(d >= spec.clearance / 2 - 1e-9)


@pytest.mark.parametrize("shape", SHAPES)
def test_pieces_are_convex_and_cover_the_plate(shape):
    spec = CATALOGUE[shape]
    for piece in hole_pieces(spec) + peg_pieces(spec):
        e = np.roll(piece, -1, axis=0) - piece
        cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
        assert np.all(cross >= -1e-12) or np.all(cross <= 1e-12)
    # A point just outside the hole outline is inside some plate piece; one just inside is not.
    hole = spec.hole_outline
    mid = 0.5 * (hole + np.roll(hole, -1, axis=0))
    normal = mid / np.linalg.norm(mid, axis=1, keepdims=True)
    outside, inside = mid + 1e-4 * normal, mid - 1e-4 * normal
    pieces = hole_pieces(spec)
    in_piece = lambda p: any(signed_distance(q, p[None])[0] > 0 for q in pieces)  # noqa: E731
    assert all(in_piece(p) for p in outside)
    assert not any(in_piece(p) for p in inside)


def test_any_star_shaped_polygon_builds():
    """Not only the five: an irregular star-shaped polygon gives a valid, steppable cell model."""
    outline = np.array([[16, 2], [6, 9], [-4, 14], [-12, 3], [-9, -10], [3, -7], [12, -12]], float) * 1e-3
    spec = ShapeSpec("blob", outline)
    m = mujoco.MjModel.from_xml_string(build_mjcf(spec))
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d)
    assert m.ngeom > 10


@pytest.mark.parametrize("bad,msg", [
    (np.array([[0, 0], [1, 0]]) * 1e-3, "shape"),
    (np.array([[10, 0], [0, 10], [-10, 0], [0, np.nan]]) * 1e-3, "non-finite"),
    (np.array([[10, 10], [20, 10], [20, 20], [10, 20]]) * 1e-3, "star-shaped"),
])
def test_bad_outlines_are_refused_with_a_clear_error(bad, msg):
    with pytest.raises(ValueError, match=msg):
        ShapeSpec("bad", bad)


def test_unknown_shape_and_bad_seed_are_refused(cell):
    with pytest.raises(ValueError, match="unknown shape"):
        cell.reset(shape="octagon")
    with pytest.raises(ValueError, match="seed"):
        cell.reset(shape="rect", seed=-1)


def test_camera_renders_the_hole(cell):
    cell.reset(shape="rect", seed=0)
    img = cell.render_camera()
    assert img.shape == (cell.config.camera_height, cell.config.camera_width, 3)
    assert img.dtype == np.uint8 and img.std() > 5
    info = cell.camera_info()
    assert info["fx"] > 0 and info["width"] == img.shape[1]


@pytest.mark.parametrize("direction_deg", [30.0, 120.0, 210.0, 300.0])
def test_staged_offset_is_measured_from_the_true_hole_and_keeps_the_vision_error(cell, direction_deg):
    info0 = cell.reset(shape="rect", seed=77)
    info = cell.reset_offset_from_hole("rect", 77, np.radians(direction_deg), 0.0075)
    # Same seed: same hole and same vision error whether or not the hole pose is passed in.
    assert np.allclose(info.hole_pose.pos, info0.hole_pose.pos)
    assert np.allclose(info.hole_pose_estimate.pos, info0.hole_pose_estimate.pos)
    rel = cell.tcp_position()[:2] - cell.hole_pose.pos[:2]
    azimuth = np.degrees(np.arctan2(rel[1], rel[0]) - cell.hole_yaw) % 360
    assert abs(azimuth - direction_deg) < 0.01 and abs(np.hypot(*rel) - 0.0075) < 1e-6


@pytest.mark.parametrize("shape", SHAPES)
def test_every_start_is_on_the_elbow_up_wrist_down_branch(cell, shape):
    for seed in range(40):
        cell.reset(shape=shape, seed=seed)
        q = cell.joint_positions()
        assert np.sin(q[4]) < -0.5 and q[2] > 0.2, (seed, np.round(q, 2))


@pytest.mark.parametrize("shape", SHAPES)
def test_over_the_hole_every_hull_vertex_is_on_its_outline(cell, shape):
    # Staged on the hole's axis, the peg's corners lie on the hole's outline, off by the 2-3
    # degree yaw error of the vision only (a mirrored outline would put the triangle's 10 mm off).
    cell.reset_offset_from_hole(shape, 3, 0.0, 0.0)
    assert abs(cell.hull_vertex_over_hole_m()) < 1.2e-3
    cell.reset_offset_from_hole(shape, 3, 0.5, 0.06)  # 60 mm off: the whole peg over the plate
    assert cell.hull_vertex_over_hole_m() < -0.02
    cell.reset(seed=0)


def test_a_triangle_7_mm_off_toward_30_degrees_has_no_corner_over_the_hole(cell):
    # The triangle's edge faces 30 degrees: shifted that way, every corner is over the plate, so
    # no tilt can dip one into the hole; the rectangle shifted the same way keeps two corners over it.
    reach = {}
    for shape in ("triangle", "rect"):
        cell.reset_offset_from_hole(shape, 3, np.radians(30.0), 0.0075)
        reach[shape] = cell.hull_vertex_over_hole_m()
    assert reach["triangle"] < -1e-3 and reach["rect"] > 2e-3
    cell.reset(seed=0)


#: A pentagon peg, tilted, a corner resting on the seam between two hole pieces while the
#: insertion slides it (the full MuJoCo integration state 5 ms before a false contact; captured
#: from fig10_11's pentagon d300 trial 11 with the library of `reproduce all`, MuJoCo 4.0.1).
SEAM_STATE = Path(__file__).resolve().parents[1] / "data" / "pentagon_seam_state.npz"


def _step_from_seam_state(multiccd: bool) -> float:
    """Steps 60 ms from the seam state holding its last command; the deepest contact (m)."""
    with np.load(SEAM_STATE, allow_pickle=False) as z:
        state, spec = z["state"], int(z["spec"])
    c = Cell(CellConfig(contact=ContactSettings(multiccd=multiccd)), shape="pentagon")
    try:
        assert mujoco.mj_stateSize(c.model, spec) == state.size, "the pentagon model changed: recapture the seam state"
        mujoco.mj_setState(c.model, c.data, state, spec)
        mujoco.mj_forward(c.model, c.data)
        c.max_penetration_m = 0.0
        c.step(60)
        return c.max_penetration_m
    finally:
        c.close()


def test_a_corner_on_a_seam_of_the_hole_pieces_makes_no_false_contact():
    """The cell's contact settings: the peg stays on the plate surface, to a micrometre."""
    assert CellConfig.from_yaml().contact.multiccd is False
    assert _step_from_seam_state(multiccd=False) < 5e-6


def test_the_seam_state_still_witnesses_multiccds_false_contact():
    """Why multi-CCD is off: from the same state it makes a contact over 0.1 mm deep out of
    nothing. If a MuJoCo upgrade mends that, this fails, and multi-CCD can be reconsidered."""
    with pytest.raises(PhysicsError, match="penetrates the plate"):
        _step_from_seam_state(multiccd=True)
