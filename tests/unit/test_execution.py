"""Skill executor against the real simulated cell (in process): tilt, force, stops, determinism."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from peghole_dmp.dmp import DMP
from peghole_dmp.execution import (
    ExecutionConfig,
    SkillExecutor,
    measured_dmp_state,
    run_skill_in_process,
)
from peghole_dmp.safety import SafetyLimits

cell_module = pytest.importorskip("peghole_sim_bridge.cell")

TILT = np.radians(6.0)
SEARCH_STEPS = 100  # 2 s at 50 Hz: tilt and return in 1.2 s, then hold
OFFSET = (0.0, 0.025)  # the peg on the plate beside the hole (clear of its edge)


def _tilt_profile(n=SEARCH_STEPS):
    t = np.arange(n) * 0.02
    s = np.clip(t / 1.2, 0.0, 1.0)
    profile = np.zeros((n, 3))
    profile[:, 0] = TILT * np.sin(np.pi * s) ** 2
    return profile


@pytest.fixture(scope="module")
def tilt_dmp():
    return DMP(3, 25).fit(_tilt_profile())


@pytest.fixture(scope="module")
def cell():
    # Start 3 mm above the plate so the approach is short.
    return cell_module.Cell(cell_module.CellConfig(start_height_m=0.003))


def _search(cell, dmp, seed=3, config=None, **kwargs):
    cell.reset("rect", seed=seed, start_offset_xy=OFFSET)
    executor = SkillExecutor("hole_search", dmp, cell.tcp_transform, config=config)
    return executor, run_skill_in_process(cell, executor, 5.0, **kwargs)


def test_hole_search_tilts_as_commanded_and_presses_with_the_desired_force(cell, tilt_dmp):
    executor, result = _search(cell, tilt_dmp)
    assert result.status == "completed" and result.success, result.reason
    assert result.n_steps == SEARCH_STEPS
    log = result.log
    assert log.rl_state.shape == (SEARCH_STEPS, 9)
    assert log.q.shape == (SEARCH_STEPS, 6) and log.tcp_quaternion.shape == (SEARCH_STEPS, 4)
    measured, setpoint = log.dmp_measured, log.dmp_setpoint
    assert np.allclose(setpoint, tilt_dmp.rollout().positions, atol=1e-9)  # the DMP, unchanged
    # The commanded tilt is reached: peak within 0.5 deg, back within 0.3 deg, no other axis.
    assert abs(measured[:, 0].max() - TILT) < np.radians(0.5)
    assert np.abs(measured[-25:, 0]).max() < np.radians(0.4)  # a position-only servo lags a little (0.33 deg)
    assert np.abs(measured[:, 1:]).max() < np.radians(0.5)
    # Pressing with the desired 10 N in steady state (the hold after the tilt).
    assert abs(log.wrench[-25:, 2].mean() - 10.0) < 1.0
    # Position held (tilt search without changing position).
    drift = np.abs(log.tcp_position[:, :2] - log.tcp_position[0, :2]).max()
    assert drift < 0.5e-3
    assert np.max(np.linalg.norm(log.wrench[:, :3], axis=1)) < 25.0
    assert result.rollout.n_steps == SEARCH_STEPS


def test_force_limit_violation_stops_within_one_command_period(cell, tilt_dmp):
    ticks = []
    config = ExecutionConfig(press_force=20.0, safety=SafetyLimits(max_force=15.0))
    cell.reset("rect", seed=3, start_offset_xy=OFFSET)
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform, config=config)
    result = run_skill_in_process(
        cell, executor, 5.0, on_tick=lambda t, q, w, qc, qd: ticks.append((t, np.linalg.norm(w[:3]), executor.state)))
    assert result.status == "safety" and "force limit" in result.reason and not result.success
    first_violation = next(t for t, force, _ in ticks if force > 15.0)
    # The tick that sees the violating sample already commands the ruckig stop.
    assert result.stop_time - first_violation <= 0.002 + 1e-9
    state_at_violation = next(state for t, _, state in ticks if t == first_violation)
    assert state_at_violation in ("stopping", "done")
    assert result.rest_time - result.stop_time < 0.05


def test_same_seed_gives_bit_identical_logs(cell, tilt_dmp):
    runs = [_search(cell, tilt_dmp, seed=5)[1] for _ in range(2)]
    a, b = (run.log.as_arrays() for run in runs)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert runs[0].n_steps == runs[1].n_steps and runs[0].status == runs[1].status


def test_stop_condition_ends_early_through_a_ruckig_stop(cell, tilt_dmp):
    executor, result = _search(cell, tilt_dmp, stop_condition=lambda c, ex: ex.n_steps_done >= 30)
    assert result.status == "stop_requested" and result.success
    assert result.n_steps == 30 and result.rollout.n_steps == 30 and result.rollout.stopped_early
    assert executor.smoother.at_rest


def test_a_target_hold_logs_the_held_sample_and_then_completes(cell, tilt_dmp):
    """hold_at_target (iPoWER's measured hold): the DMP stops advancing, each held 50 Hz sample
    is logged on the same dmp_index with what is measured meanwhile, and the skill completes."""
    def hold_at_30(_c, ex):
        if ex.n_steps_done >= 30 and not ex.holding_target:
            ex.hold_at_target(12)
        return False

    executor, result = _search(cell, tilt_dmp, stop_condition=hold_at_30)
    assert result.status == "completed" and result.success and "held the target for 12" in result.reason
    assert executor.target_hold_rows == 12 and result.n_steps == 30 + 12
    held = result.log.dmp_index[30:]
    assert len(set(held.tolist())) == 1 and held[0] == result.log.dmp_index[29] + 1
    assert result.rollout.n_steps == 31  # the held sample is executed, nothing after it
    # The set-point stands still through the hold, while the reading is measured, not copied.
    np.testing.assert_array_equal(result.log.dmp_setpoint[30:], np.repeat(result.log.dmp_setpoint[30:31], 12, 0))
    assert np.ptp(result.log.wrench[30:, 2]) > 0.0
    assert executor.smoother.at_rest
    with pytest.raises(RuntimeError, match="running"):
        executor.hold_at_target(3)


def test_peg_insertion_tracks_the_desired_force(cell, tilt_dmp):
    cell.reset("rect", seed=3, start_offset_xy=OFFSET)
    search = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform, n_steps=10)
    assert run_skill_in_process(cell, search, 3.0).status == "completed"
    n = 50
    profile = np.zeros((n, 6))
    profile[:, 2] = -8.0 + 0.5 * np.sin(np.pi * np.arange(n) / (n - 1))  # push down 7.5-8 N
    force_dmp = DMP(6, 10).fit(profile)
    exploration = np.zeros((6, 10))
    insertion = SkillExecutor("peg_insertion", force_dmp, cell.tcp_transform, exploration=exploration,
                              initial_command=cell.last_command)
    result = run_skill_in_process(cell, insertion, 3.0)
    assert result.status == "completed", result.reason
    log = result.log
    assert log.rl_state.shape == (n, 7)
    error = log.dmp_measured[-20:, 2] - log.dmp_setpoint[-20:, 2]
    assert abs(error.mean()) < 1.0
    assert np.abs(log.dmp_measured[-20:, 3:]).max() < np.radians(1.0)  # rotation held
    assert np.array_equal(result.rollout.exploration[0], exploration)


def test_stale_and_non_finite_inputs_stop_the_arm(cell, tilt_dmp):
    cell.reset("rect", seed=3, start_offset_xy=OFFSET)
    q, w = cell.joint_positions(), cell.wrench()
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform)
    executor.tick(0.0, q, w)
    executor.tick(0.002, q, w)
    assert executor.state == "approach"
    executor.tick(0.1, q, w, q_stamp=0.1, wrench_stamp=0.004)  # the wrench stream froze
    assert executor.stopping and "stale wrench" in executor.result().reason
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform)
    executor.tick(0.0, q, w)
    bad = w.copy()
    bad[4] = np.nan
    position, velocity = executor.tick(0.002, q, bad)
    assert np.all(np.isfinite(position)) and executor.stopping
    assert "non-finite wrench" in executor.result().reason


@pytest.mark.parametrize("streams_paused", [False, True])
def test_the_approach_holds_while_the_sensor_streams_pause(cell, tilt_dmp, streams_paused):
    """A stalled bridge or driver: the executor keeps ticking on its last inputs. Lowering its
    command blind would build a lead the servo closes into the plate when the streams resume
    (see ExecutionConfig.max_input_age); so the skill stands still, after at most the
    allowed age of travel."""
    from peghole_dmp.kinematics import flange_transform

    # The node's approach speed and its 100 ms stale-input watchdog (the default 20 ms would stop).
    config = ExecutionConfig(approach_speed=0.008, safety=SafetyLimits(wrench_timeout=0.1, joint_state_timeout=0.1))
    cell.reset("rect", seed=3, start_offset_xy=OFFSET)
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform, config=config)
    t = 0.0
    for _ in range(100):  # 0.2 s of a live approach: up to speed
        q_command, _ = executor.tick(t, cell.joint_positions(), cell.wrench())
        cell.command_joint_positions(q_command)
        cell.step(2)
        t += 0.002
    q, w, last = cell.joint_positions(), cell.wrench(), t - 0.002  # the inputs stop changing here
    z = []
    for _ in range(25):  # 50 ms
        stamp = last if streams_paused else t
        q_command, _ = executor.tick(t, q, w, q_stamp=stamp, wrench_stamp=stamp)
        z.append((flange_transform(q_command) @ cell.tcp_transform)[2, 3])
        t += 0.002
    assert executor.state == "approach" and not executor.stopping
    travel = z[0] - z[-1]
    if streams_paused:
        # At most the allowed age of travel at the approach speed (plus a tick), then a hold.
        assert travel < (config.max_input_age + 0.002) * config.approach_speed
        assert z[-1] == pytest.approx(z[-5], abs=1e-9)
    else:
        assert travel > 0.8 * 0.048 * config.approach_speed  # still lowering at speed


def _approach_until_contact(cell, tilt_dmp, config, max_ticks=4000):
    """The commanded TCP heights (m) and the largest |F| of an approach from 30 mm, to 0.3 s
    after the first contact."""
    from peghole_dmp.kinematics import flange_transform

    cell.reset("rect", seed=3, start_offset_xy=OFFSET, start_height_m=0.03)
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform, config=config)
    z, peak, contact = [], 0.0, None
    for k in range(max_ticks):
        t = 0.002 * k
        q_command, _ = executor.tick(t, cell.joint_positions(), cell.wrench())
        z.append((flange_transform(q_command) @ cell.tcp_transform)[2, 3])
        cell.command_joint_positions(q_command)
        cell.step(2)
        force = float(np.linalg.norm(cell.wrench()[:3]))
        peak = max(peak, force)
        if contact is None and force >= config.contact_force:
            contact = t
        if contact is not None and t > contact + 0.3:
            return np.array(z), peak
    raise AssertionError("no contact")


def test_a_known_surface_height_makes_the_approach_land_slowly(cell, tilt_dmp):
    """The guarded landing (ExecutionConfig.approach_surface_z): fast through free space, at the
    contact speed over the last few millimetres, and the impact is softer for it."""
    fast = ExecutionConfig(approach_speed=0.008)
    guarded = replace(fast, approach_surface_z=0.0, approach_slow_distance=0.004, approach_contact_speed=0.003)
    _, peak_fast = _approach_until_contact(cell, tilt_dmp, fast)
    z, peak = _approach_until_contact(cell, tilt_dmp, guarded)
    speed = -np.diff(z) / 0.002
    high = z[1:] > 0.010  # free space, above the slow zone
    low = (z[1:] < 0.003) & (z[1:] > 0.0005)  # inside it, before the plate pushes back
    assert np.max(speed[high]) == pytest.approx(0.008, rel=0.05)  # at approach_speed up there
    assert np.max(speed[low]) <= 0.003 * 1.02
    assert peak < 0.9 * peak_fast, (peak, peak_fast)  # and it hit the plate softer


def test_approach_input_age_must_be_positive():
    with pytest.raises(ValueError, match="max_input_age"):
        ExecutionConfig(max_input_age=0.0)


def test_changed_length_replays_the_tilt_faster(cell, tilt_dmp):
    cell.reset("rect", seed=3, start_offset_xy=OFFSET)
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform, n_steps=60,
                             goal=np.zeros(3))
    result = run_skill_in_process(cell, executor, 5.0)
    assert result.status == "completed" and result.n_steps == 60
    assert np.allclose(result.log.dmp_setpoint, tilt_dmp.rollout(60, goal=np.zeros(3)).positions, atol=1e-9)
    assert abs(result.log.dmp_measured[:, 0].max() - TILT) < np.radians(1.0)


class _FailingCell:
    """A stand-in plant whose physics fails after a few steps (as PhysicsError would)."""

    dt = 0.001

    def __init__(self, q, fail_after):
        self.q, self.time, self.fail_after, self.commands = q, 0.0, fail_after, 0

    def joint_positions(self):
        return self.q.copy()

    def wrench(self):
        return np.zeros(6)

    def command_joint_positions(self, q, qd=None):
        self.commands += 1

    def step(self, n=1):
        self.time += n * self.dt
        if self.commands >= self.fail_after:
            raise RuntimeError("peg penetrates the plate")


def test_runner_reports_physics_errors_and_timeouts(tilt_dmp):
    q0 = np.array([np.pi, -1.3, 1.6, -1.87, -1.57, 0.0])  # flange at (0.35, 0.11, 0.24) m, in the box
    executor = SkillExecutor("hole_search", tilt_dmp, np.eye(4))
    result = run_skill_in_process(_FailingCell(q0, 5), executor, 1.0)
    assert result.status == "physics_error" and "penetrates" in result.reason and not result.success
    # A plant that never pushes back: the approach finds no contact, then the runner's max_time.
    executor = SkillExecutor("hole_search", tilt_dmp, np.eye(4), config=ExecutionConfig(approach_timeout=10.0))
    result = run_skill_in_process(_FailingCell(q0, 10**9), executor, 0.05)
    assert result.status == "timeout" and result.n_steps == 0
    with pytest.raises(ValueError, match="fresh"):
        run_skill_in_process(_FailingCell(q0, 10**9), executor, 0.05)


def test_unusable_first_observation_holds_the_initial_command_or_raises(tilt_dmp):
    q0 = np.array([0.0, -1.3, 1.6, -1.87, -1.57, 0.0])
    bad_q = q0.copy()
    bad_q[1] = np.inf
    executor = SkillExecutor("hole_search", tilt_dmp, np.eye(4), initial_command=q0)
    position, velocity = executor.tick(0.0, bad_q, np.zeros(6))
    assert np.array_equal(position, q0) and not np.any(velocity) and executor.done
    assert executor.result().status == "safety"
    with pytest.raises(ValueError, match="initial_command"):
        SkillExecutor("hole_search", tilt_dmp, np.eye(4)).tick(0.0, bad_q, np.zeros(6))


def test_measured_state_convention_and_validation(tilt_dmp):
    R_down = np.diag([1.0, -1.0, -1.0])
    state = measured_dmp_state("peg_insertion", R_down, np.array([0.0, 0.0, 10.0, 0, 0, 0]), R_down, R_down)
    assert np.allclose(state, [0.0, 0.0, -10.0, 0.0, 0.0, 0.0])  # pressing down: fz < 0 (world)
    with pytest.raises(ValueError, match="n_dims = 6"):
        SkillExecutor("peg_insertion", tilt_dmp, np.eye(4))
    with pytest.raises(ValueError, match="skill_type"):
        SkillExecutor("screwing", tilt_dmp, np.eye(4))
    with pytest.raises(ValueError, match="exploration"):
        SkillExecutor("hole_search", tilt_dmp, np.eye(4), exploration=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="wrench_filter"):
        ExecutionConfig(wrench_filter=0.0)


# --------------------------------------------------------------------------- insertion regime
def test_insertion_force_state_is_in_the_estimated_hole_frame():
    from peghole_dmp.execution import force_frame, measured_dmp_state

    yaw = np.radians(12.0)
    c, s = np.cos(yaw), np.sin(yaw)
    tool_down = np.diag([1.0, -1.0, -1.0])
    reference = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ tool_down
    frame = force_frame(reference)
    assert np.allclose(frame @ frame.T, np.eye(3)) and np.allclose(frame[:, 2], [0, 0, 1])
    # A push along the hole's x axis (world: turned by the yaw) reads as +x in the state.
    world_push = frame @ np.array([2.0, 0.0, -5.0])
    state = measured_dmp_state("peg_insertion", reference, np.concatenate([world_push, np.zeros(3)]),
                               np.eye(3), reference)
    assert np.allclose(state[:3], [2.0, 0.0, -5.0]) and np.allclose(state[3:], 0.0)


@pytest.mark.parametrize("field", ["friction_compensation", "deep_push_force", "deep_max_speed",
                                   "insertion_lateral_damping", "insertion_max_speed", "rim_yaw_stiffness",
                                   "rim_stall_speed", "rim_rock_deg", "rim_min_press", "deep_upright_first_deg",
                                   "deep_upright_press"])
def test_insertion_settings_reject_impossible_values(field):
    from peghole_dmp.execution import ExecutionConfig

    with pytest.raises(ValueError, match=field):
        ExecutionConfig(**{field: -1.0})
    with pytest.raises(ValueError, match="deep_rotational_stiffness"):
        ExecutionConfig(deep_rotational_stiffness=np.array([1.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="rim_rock_stiffness"):
        ExecutionConfig(rim_rock_stiffness=np.array([4.0, 4.0]))


def _press_then_push(cell, flat_dmp, push_dmp, config, max_time, stop_condition=None):
    """A flat hole search (the peg pressed where it is), then the push as a peg insertion."""
    search = run_skill_in_process(cell, SkillExecutor("hole_search", flat_dmp, cell.tcp_transform, n_steps=10,
                                                      config=config), 3.0)
    assert search.status == "completed", search.reason
    insertion = SkillExecutor("peg_insertion", push_dmp, cell.tcp_transform, config=config,
                              initial_command=cell.last_command,
                              surface_height=float(search.log.tcp_position[0][2]))
    return run_skill_in_process(cell, insertion, max_time, stop_condition=stop_condition)


@pytest.mark.parametrize("seed", [4, 5])
def test_rim_rock_drops_an_upright_peg_the_yaw_error_holds_on_the_rim(cell, seed):
    """Right over the hole, upright, at the vision's 2-3 degree yaw error: the push alone leaves
    the peg on the rim; rocking it about its axis (rim_rock_deg) drops it in."""
    from dataclasses import replace

    flat = DMP(3, 10).fit(np.zeros((20, 3)))
    push = np.zeros((100, 6))
    push[:, 2] = -8.0
    push_dmp = DMP(6, 10).fit(push)
    depth = {}
    for rock in (0.0, 3.5):
        cell.reset_offset_from_hole("rect", seed, 0.0, 0.0, start_height_m=0.003)
        assert 2.0 <= abs(np.degrees(cell.hole_yaw_estimate - cell.hole_yaw)) <= 3.0
        # The skills' 6 N m moment limit: with the position-only servo (as on the graph) the
        # rock's moment reaches the default 3 N m (measured seed 4: a safety stop at 0.4 mm).
        config = replace(ExecutionConfig(), rim_rock_deg=rock, insertion_overrun_steps=250,
                         insertion_rotational_stiffness=np.array([8.0, 8.0, 2.0]),
                         safety=replace(ExecutionConfig().safety, max_moment=6.0))
        result = _press_then_push(cell, flat, push_dmp, config, 8.0,
                                  stop_condition=lambda c, ex: c.insertion_depth_m() > 0.015)
        depth[rock] = cell.insertion_depth_m()
        if rock == 0.0:  # the DMP's horizon, no overrun: the peg never got into the hole
            assert result.status == "completed" and result.n_steps == 100
    assert depth[0.0] < 0.0005
    assert depth[3.5] > 0.015


def test_rim_min_press_keeps_the_peg_pressed_on_the_plate_when_the_dmp_push_fades(cell):
    """Off the hole, an insertion DMP whose push fades to nothing (as the demonstrations' does
    once their peg is in): without rim_min_press the plate carries nothing at the end, with it
    the floor's force."""
    from dataclasses import replace

    flat = DMP(3, 10).fit(np.zeros((20, 3)))
    push = np.zeros((100, 6))
    push[:, 2] = np.minimum(0.0, np.linspace(-6.0, 1.5, 100))
    push_dmp = DMP(6, 10).fit(push)
    pressed = {}
    for press in (0.0, 3.0):
        cell.reset_offset_from_hole("rect", 4, 0.0, 0.015, start_height_m=0.003)
        result = _press_then_push(cell, flat, push_dmp, replace(ExecutionConfig(), rim_min_press=press), 4.0)
        assert result.status == "completed" and result.n_steps == 100, result.reason
        # The force the peg exerts on the plate, world z (pressing: < 0), over the last 0.3 s.
        pressed[press] = -float(np.mean(result.log.dmp_measured[-15:, 2]))
        assert cell.insertion_depth_m() < 0.0005  # never near the hole
    assert abs(pressed[0.0]) < 0.5
    assert pressed[3.0] == pytest.approx(3.0, abs=0.6)


def _tilt_deg(log_quaternion) -> float:
    from peghole_dmp.rotations import matrix_from_quaternion

    z = matrix_from_quaternion(np.asarray(log_quaternion))[:, 2]
    return float(np.degrees(np.arccos(np.clip(-z[2], -1.0, 1.0))))


def test_contact_settle_presses_the_peg_flat_before_the_dmp_starts(cell, tilt_dmp):
    from dataclasses import replace

    # Beside the hole, so the whole face can touch: flat means many contact points.
    config = replace(ExecutionConfig(), contact_settle=0.3)
    executor, result = _search(cell, tilt_dmp, config=config)
    assert result.success, result.reason
    log = result.log
    # The approach and the settle are logged at 50 Hz up to the DMP's first sample ...
    assert log.approach_wrench.shape == (log.approach_time.shape[0], 6) and log.approach_time.shape[0] > 15
    assert np.all(np.diff(log.approach_time) > 0.019) and log.approach_time[-1] < log.time[0]
    # ... and the DMP starts a settle after the first contact, pressing with the press force.
    assert log.time[0] - executor.contact_time == pytest.approx(0.3, abs=0.003)
    assert abs(log.approach_wrench[-5:, 2].mean() - 10.0) < 1.5
    # Held flat against the servo's deflection (without the hold: 0.01-0.1 deg, one corner).
    assert _tilt_deg(log.tcp_quaternion[0]) < 0.005


def test_contact_probe_wobbles_the_pressed_peg_once_before_the_dmp_starts(cell, tilt_dmp):
    from dataclasses import replace

    from peghole_dmp.probe import probe_duration

    config = replace(ExecutionConfig(), contact_settle=0.3, contact_probe_deg=1.5)
    tilts = []

    def watch(t, q, wrench, q_command, qd_command):
        from peghole_dmp.kinematics import flange_transform

        z = (flange_transform(q_command) @ cell.tcp_transform)[:3, 2]
        tilts.append((t, np.degrees(np.arctan2(z[1], z[0])), np.degrees(np.arccos(np.clip(-z[2], -1, 1)))))

    executor, result = _search(cell, tilt_dmp, config=config, on_tick=watch)
    assert result.success, result.reason
    log = result.log
    probe = probe_duration(config.contact_probe_period, config.contact_probe_ramp)
    assert executor.contact_probe_s == pytest.approx(probe)
    # The DMP starts a settle and a whole probe after the first contact ...
    assert log.time[0] - executor.contact_time == pytest.approx(0.3 + probe, abs=0.003)
    # ... the commanded tilt stays near the cone through the revolution (below it where the
    # plate pushes back: the probe yields to the contact moment, as the search does) and turns
    # all the way round ...
    t0 = executor.contact_time + 0.3 + config.contact_probe_ramp
    during = np.array([(az, tilt) for t, az, tilt in tilts if t0 + 0.05 < t < t0 + config.contact_probe_period - 0.05])
    assert 0.3 < during[:, 1].min() and 1.2 < during[:, 1].max() < 1.7, (during[:, 1].min(), during[:, 1].max())
    assert np.ptp(np.unwrap(np.radians(during[:, 0]))) > np.radians(300)
    # ... and the peg is back near upright when the DMP starts (within what the contact moment
    # bends the compliant probe: measured 0.64 deg; the DMP starts from the measured rotation).
    assert _tilt_deg(log.tcp_quaternion[0]) < 1.0


@pytest.mark.parametrize("pause_after_contact_s", [0.1, 0.8])  # in the settle, in the probe
def test_a_stream_pause_during_the_contact_phase_stops_its_clock(cell, tilt_dmp, pause_after_contact_s):
    """Frozen inputs in the flat settle or half-way through the probe (a stalled bridge: the cell
    does not move): the command stays at its last setpoint instead of pressing or wobbling on
    blind, and the contact phase goes on from where it was, so the DMP starts that much later
    (see ExecutionConfig.max_input_age)."""
    config = replace(ExecutionConfig(), contact_settle=0.3, contact_probe_deg=1.5,
                     safety=SafetyLimits(wrench_timeout=0.1, joint_state_timeout=0.1))
    cell.reset("rect", seed=3, start_offset_xy=OFFSET)
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform, config=config)
    pause_ticks, t, paused, held, peak = 30, 0.0, False, [], 0.0
    while executor.state != "running" and t < 6.0:
        q_command, _ = executor.tick(t, cell.joint_positions(), cell.wrench())
        dmp_start = t  # the tick that started the DMP ends the loop
        cell.command_joint_positions(q_command)
        cell.step(2)
        peak = max(peak, float(np.linalg.norm(cell.wrench()[:3])))
        t += 0.002
        if not paused and executor.contact_time is not None and t > executor.contact_time + pause_after_contact_s:
            paused, q, w, last = True, cell.joint_positions(), cell.wrench(), t - 0.002
            for _ in range(pause_ticks):  # 60 ms on the last inputs, under the 100 ms watchdog
                held.append(executor.tick(t, q, w, q_stamp=last, wrench_stamp=last)[0])
                t += 0.002
    assert paused and executor.state == "running", (executor.state, executor.result().reason)
    held = np.array(held)
    # Blind once the inputs are older than max_input_age: after 2-3 ticks (t is summed in floating point).
    blind = pause_ticks - executor.blind_ticks
    assert 2 <= blind <= 3, executor.blind_ticks
    assert np.array_equal(held[blind:], np.repeat(held[blind:blind + 1], pause_ticks - blind, axis=0))
    # The probe's clock stood still for the blind ticks: the DMP starts that much later ...
    assert dmp_start - executor.contact_time == pytest.approx(
        config.contact_phase_s + 0.002 * (pause_ticks - blind), abs=0.003)
    # ... and resuming did not kick the peg into the plate (measured: 55 N when ruckig was
    # braked to rest through the pause; 22.7 N without a pause).
    assert peak < 30.0, peak


def test_a_stop_during_a_stream_pause_is_the_hold(cell, tilt_dmp):
    """A stop (a cancel, a watchdog) while the skill stands still for lack of inputs: ruckig's
    motion from before the pause is dropped, so the stop does not move the arm on, blind."""
    config = ExecutionConfig(approach_speed=0.008, safety=SafetyLimits(wrench_timeout=0.1, joint_state_timeout=0.1))
    cell.reset("rect", seed=3, start_offset_xy=OFFSET, start_height_m=0.03)
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform, config=config)
    t = 0.0
    for _ in range(150):  # 0.3 s of approach: lowering at speed
        q_command, _ = executor.tick(t, cell.joint_positions(), cell.wrench())
        cell.command_joint_positions(q_command)
        cell.step(2)
        t += 0.002
    q, w, last = cell.joint_positions(), cell.wrench(), t - 0.002
    for _ in range(10):  # 20 ms without fresh inputs: standing still
        held, _ = executor.tick(t, q, w, q_stamp=last, wrench_stamp=last)
        t += 0.002
    assert executor.blind_ticks > 0
    executor.request_stop("cancel")
    stop = []
    while not executor.done and len(stop) < 500:
        stop.append(executor.tick(t, q, w, q_stamp=last, wrench_stamp=last)[0])
        t += 0.002
    assert executor.done
    assert np.max(np.abs(np.array(stop) - held)) < 1e-12  # the stop is the hold: no further motion


def test_probe_tilt_is_a_smooth_single_revolution():
    from peghole_dmp.probe import probe_tilt

    u = np.arange(0.0, 1.5, 0.002)
    tilt = np.array([probe_tilt(x, 0.02, 1.0, 0.2)[0] for x in u])
    done = [probe_tilt(x, 0.02, 1.0, 0.2)[1] for x in u]
    assert not any(done[:700]) and all(done[700:])  # 1.4 s: ramp, revolution, ramp
    assert np.all(tilt[:, 2] == 0.0) and np.allclose(tilt[0], 0.0) and np.allclose(tilt[-1], 0.0)
    assert np.allclose(np.linalg.norm(tilt[100:600], axis=1), 0.02)
    # No step anywhere: the fastest change is the smoothstep ramp's 1.5 x amplitude / ramp.
    assert np.max(np.linalg.norm(np.diff(tilt, axis=0), axis=1)) <= 1.5 * 0.02 / 0.2 * 0.002 * 1.001
    for bad in ((1.0, 0.0, 0.2), (1.0, 1.0, -0.1)):
        with pytest.raises(ValueError, match="period"):
            probe_tilt(0.1, 0.02, bad[1], bad[2])
    with pytest.raises(ValueError, match="contact_probe_period"):
        ExecutionConfig(contact_probe_period=0.0)


def test_without_a_settle_the_dmp_starts_at_first_contact(cell, tilt_dmp):
    executor, result = _search(cell, tilt_dmp)
    assert result.success
    assert result.log.time[0] == executor.contact_time
    assert result.log.approach_time.shape[0] >= 1  # the approach is logged either way


def test_orientation_hold_removes_a_static_deflection_and_stays_bounded():
    from peghole_dmp.admittance import OrientationHold, rotation_matrix_from_rotvec, rotvec_from_rotation_matrix

    deflection = rotation_matrix_from_rotvec([np.radians(0.1), -np.radians(0.05), 0.0])
    desired = rotation_matrix_from_rotvec([0.0, 0.0, 0.3]) @ np.diag([1.0, -1.0, -1.0])
    hold, measured = OrientationHold(gain=0.1), desired
    for _ in range(200):  # the servo ends up deflected from whatever it is commanded
        measured = deflection @ hold.update(desired, measured)
    residual = np.linalg.norm(rotvec_from_rotation_matrix(desired @ measured.T))
    assert residual < 1e-8
    # A wrong measurement (far off) cannot turn the command by more than the limit.
    hold = OrientationHold(gain=1.0, limit=np.radians(1.0))
    command = hold.update(desired, rotation_matrix_from_rotvec([0.5, 0.0, 0.0]) @ desired)
    assert np.degrees(np.linalg.norm(hold.correction_)) == pytest.approx(1.0)
    assert np.allclose(command, rotation_matrix_from_rotvec(hold.correction_) @ desired)
    # Non-finite measurements leave the correction as it was.
    before = hold.correction_.copy()
    hold.update(desired, np.full((3, 3), np.nan))
    assert np.array_equal(hold.correction_, before)
    for bad in ({"gain": 0.0}, {"gain": 1.5}, {"limit": -1.0}, {"limit": np.inf}):
        with pytest.raises(ValueError, match="gain|limit"):
            OrientationHold(**bad)
    with pytest.raises(ValueError, match="contact_settle"):
        ExecutionConfig(contact_settle=-0.1)


def test_each_logged_wrench_is_the_mean_of_its_ticks_as_the_classifier_resamples(cell, tilt_dmp):
    """A 50 Hz row carries the mean of the ticks' FT readings since the previous row (a 20 ms
    boxcar, as the classifier node's Resampler and the demonstrations' loader), not every tenth
    reading: HMMs trained on these rows must see the reaction the node scores live."""
    seen = []

    def watch(t, q, wrench, q_command, qd_command):
        seen.append((t, np.array(wrench, dtype=float)))

    _executor, result = _search(cell, tilt_dmp, on_tick=watch)
    assert result.success, result.reason
    log = result.log
    times = np.array([t for t, _ in seen])
    readings = np.array([w for _, w in seen])
    rows = np.concatenate([log.approach_time, log.time])
    logged = np.vstack([log.approach_wrench, log.wrench])
    assert len(rows) > 50
    counts = []
    for k in range(1, len(rows)):
        ticks = (times > rows[k - 1] + 1e-9) & (times <= rows[k] + 1e-9)
        counts.append(int(ticks.sum()))
        np.testing.assert_allclose(logged[k], readings[ticks].mean(axis=0), rtol=0, atol=1e-12)
    # Ten 2 ms ticks per row, but for the DMP's first row: it starts on the tick of the contact,
    # off the approach's grid, and averages the ticks since the approach's last row.
    assert counts.count(10) == len(counts) - 1 and 1 <= min(counts), counts
    # The mean is not a point sample: the readings within a row differ (sensor noise).
    assert np.ptp(readings[(times > rows[-2] + 1e-9) & (times <= rows[-1] + 1e-9)], axis=0).max() > 0.0


@pytest.mark.parametrize("stall", [0, 40])
def test_the_insertion_overrun_ends_once_the_peg_stops_getting_deeper(cell, stall):
    """A peg pressed onto the plate beside the hole rocks there (it earns the overrun) and never
    gets deeper: with a stall window the overrun ends that many samples after T, without one it
    runs its whole budget."""
    from dataclasses import replace

    push = np.zeros((60, 6))
    push[:, 2] = -8.0
    push_dmp = DMP(6, 10).fit(push)
    flat = DMP(3, 10).fit(np.zeros((20, 3)))
    config = replace(ExecutionConfig(), rim_rock_deg=3.5, insertion_overrun_steps=150,
                     insertion_overrun_stall_steps=stall, safety=replace(ExecutionConfig().safety, max_moment=6.0))
    cell.reset("rect", seed=3, start_offset_xy=OFFSET)
    result = _press_then_push(cell, flat, push_dmp, config, 12.0)
    assert result.status == "completed", result.reason
    assert cell.insertion_depth_m() < 0.0005  # still on the plate
    # Rows: the 60 DMP samples, then the overrun (the first overrun row records the stall start).
    assert result.n_steps == 60 + (stall if stall else 150)


def test_overrun_settings_must_be_non_negative_ints():
    with pytest.raises(ValueError, match="insertion_overrun_stall_steps"):
        ExecutionConfig(insertion_overrun_stall_steps=-1)
    with pytest.raises(ValueError, match="insertion_overrun_steps"):
        ExecutionConfig(insertion_overrun_steps=2.5)


def _tilt_then_upright(n=60, lateral=6.0, tilt_deg=5.0):
    """An insertion path: push down and sideways while tilting 5 degrees, then upright."""
    k = np.arange(n)
    tilt = np.radians(tilt_deg) * np.clip(np.minimum(k / 15.0, (n - 10 - k) / 15.0), 0.0, 1.0)
    path = np.zeros((n, 6))
    path[:, 0] = lateral
    path[:, 2] = -8.0
    path[:, 4] = tilt
    return DMP(6, 15).fit(path)


@pytest.mark.parametrize("hold_speed, lateral", [(0.0, 6.0), (0.0003, 6.0), (0.0003, 0.0)])
def test_the_upright_waits_while_the_tilted_peg_still_slides(cell, hold_speed, lateral):
    """upright_hold_speed: a peg pushed sideways over the plate keeps sliding, so the DMP holds
    the sample where its tilt starts to come down for the whole hold budget (0.5 s = 25
    samples), then goes on; off, or with a peg that does not slide, it never holds."""
    from dataclasses import replace

    flat = DMP(3, 10).fit(np.zeros((20, 3)))
    dmp = _tilt_then_upright(lateral=lateral)
    config = replace(ExecutionConfig(), upright_hold_speed=hold_speed, upright_hold_max_s=0.5,
                     friction_compensation=0.2, safety=replace(ExecutionConfig().safety, max_moment=6.0))
    cell.reset("rect", seed=3, start_offset_xy=OFFSET)
    result = _press_then_push(cell, flat, dmp, config, 6.0)
    assert result.status == "completed", result.reason
    index = result.log.dmp_index
    assert np.all(np.diff(index) >= 0) and index[-1] == 59
    repeats = np.flatnonzero(np.diff(index) == 0)
    if hold_speed > 0.0 and lateral > 0.0:
        assert len(index) == 60 + 25 and len(repeats) == 25
        held = index[repeats[0]]
        assert np.all(index[repeats] == held)  # one hold, at one sample ...
        tilt = np.linalg.norm(result.log.dmp_setpoint[:, 3:5], axis=1)
        # ... just past the tilt's peak (below 0.9 of it, still well tilted) ...
        assert 0.5 * tilt.max() < tilt[repeats[0]] < 0.9 * tilt.max()
        # ... while the peg slid on: the TCP moved sideways during the hold.
        moved = np.linalg.norm(result.log.tcp_position[repeats[-1], :2] - result.log.tcp_position[repeats[0], :2])
        assert moved > 0.0003
    else:
        assert len(index) == 60 and len(repeats) == 0


def test_upright_hold_settings_must_be_non_negative():
    for name in ("upright_hold_speed", "upright_hold_max_s"):
        with pytest.raises(ValueError, match=name):
            ExecutionConfig(**{name: -1.0})
        with pytest.raises(ValueError, match=name):
            ExecutionConfig(**{name: float("nan")})


def test_time_limit_covers_each_skills_phases():
    cfg = ExecutionConfig(approach_timeout=5.0, contact_settle=0.4, insertion_overrun_steps=750,
                          upright_hold_max_s=3.0)
    assert cfg.time_limit("hole_search", 100) == pytest.approx(5.0 + 0.4 + 2.0 + 2.0)
    assert cfg.time_limit("peg_insertion", 600) == pytest.approx((600 + 750) * 0.02 + 3.0 + 2.0)
    with pytest.raises(ValueError, match="skill_type"):
        cfg.time_limit("search", 100)
    with pytest.raises(ValueError, match="n_steps"):
        cfg.time_limit("hole_search", 0)


@pytest.mark.parametrize("gap_ticks, seed", [(4, 5), (5, 3)])  # the starts that tripped on wall time
def test_late_ticks_through_the_contact_phase_run_it_on_the_tick_clock(cell, tilt_dmp, gap_ticks, seed):
    """A starved command thread ticks every 8-10 ms through the settle and the probe while the
    cell runs on at the last setpoint: the skill clock advances a period per tick, as the
    admittance and ruckig do, so the probe's wobble is not chased ahead of them (on wall time:
    force stops at 45.0 and 41.4 N on these starts, 2 of 24 starts at 8-16 ms; now none)."""
    config = replace(ExecutionConfig(), contact_settle=0.3, contact_probe_deg=1.5)
    cell.reset("rect", seed=seed, start_offset_xy=OFFSET)
    executor = SkillExecutor("hole_search", tilt_dmp, cell.tcp_transform, config=config)
    t, peak, ticks_in_contact = 0.0, 0.0, 0
    while executor.state in ("init", "approach") and t < 20.0:
        slow = executor.contact_time is not None
        ticks_in_contact += slow
        q_command, _ = executor.tick(t, cell.joint_positions(), cell.wrench())
        cell.command_joint_positions(q_command)
        for _ in range(gap_ticks if slow else 1):
            cell.step(2)
            peak = max(peak, float(np.linalg.norm(cell.wrench()[:3])))
            t += 0.002
    assert executor.state == "running", (executor.state, executor.result().reason)
    assert executor.blind_ticks == 0 and executor.late_ticks >= ticks_in_contact - 2
    # The contact phase took its ticks, not its wall time: ~gap_ticks times longer on the wall.
    assert ticks_in_contact * 0.002 == pytest.approx(config.contact_phase_s, abs=0.01)
    assert executor.paused_s == pytest.approx(ticks_in_contact * 0.002 * (gap_ticks - 1), abs=0.01)
    assert peak < 30.0, peak
