"""The teaching hand's fused kernels agree with the separate functions they replace in its tick."""
import numpy as np
import pytest

from peghole_dmp.admittance import AdmittanceGains, CartesianAdmittance, contact_wrench_at_tcp
from peghole_dmp.kinematics import (DH_A, DH_ALPHA, DH_D, JOINT_LOWER, JOINT_UPPER, IKError, IKGuard, flange_transform,
                                    ik_failure, inverse_kinematics, inverse_transform_cached)
from peghole_dmp.kinematics_kernels import IK_OK
from peghole_sim_bridge.hand_kernels import hand_command, hand_sense, turned
from peghole_sim_bridge.physics_kernels import NONFINITE_VELOCITY, physics_health
from peghole_sim_bridge.shapes import lowest_vertex_depth
from peghole_sim_bridge.transforms import rot_from_rotvec

Q_HOME = np.array([0.3, -1.6, 1.7, -1.67, -1.57, 0.2])
TCP = np.eye(4)
TCP[2, 3] = 0.21
KINEMATICS = np.vstack([DH_D, DH_A, JOINT_LOWER, JOINT_UPPER])
GUARD = IKGuard()
GUARD_ARRAY = np.array([GUARD.max_joint_jump, GUARD.min_sin_elbow, GUARD.min_sin_wrist, GUARD.min_wrist_radius])


def _random_rotation(rng):
    return rot_from_rotvec(rng.normal(0.0, 0.5, 3))


@pytest.mark.parametrize("seed", range(5))
def test_hand_sense_is_fk_filter_tremor_and_contact_wrench(seed):
    rng = np.random.default_rng(seed)
    q = Q_HOME + rng.normal(0.0, 0.2, 6)
    wrench, w_filt = rng.normal(0.0, 5.0, 6), rng.normal(0.0, 5.0, 6)
    draw, tremor = rng.normal(0.0, 1e-4, 3), rng.normal(0.0, 1e-4, 3)
    expected_filt = w_filt + 0.5 * (wrench - w_filt)
    expected_tremor = tremor + 0.05 * (draw - tremor)
    T_flange, T_tcp, force, moment = np.empty((4, 4)), np.empty((4, 4)), np.empty(3), np.empty(3)
    hand_sense(q, wrench, TCP, DH_D, DH_A, DH_ALPHA, w_filt, draw, tremor, T_flange, T_tcp, force, moment)
    F = flange_transform(q)
    np.testing.assert_array_equal(T_flange, F)
    np.testing.assert_allclose(T_tcp, F @ TCP, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(w_filt, expected_filt)
    np.testing.assert_array_equal(tremor, expected_tremor)
    f_ref, m_ref = contact_wrench_at_tcp(expected_filt, F[:3, :3], F[:3, 3], (F @ TCP)[:3, 3])
    np.testing.assert_allclose(force, f_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(moment, m_ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_hand_command_is_the_admittance_step_then_the_guarded_ik(seed):
    rng = np.random.default_rng(seed)
    q_ref = Q_HOME + rng.normal(0.0, 0.1, 6)
    T0 = flange_transform(q_ref) @ TCP
    gains = AdmittanceGains()
    law = CartesianAdmittance(T0[:3, 3], T0[:3, :3], gains)
    reference = T0[:3, 3] + rng.normal(0.0, 1e-3, 3)
    offset = rng.normal(0.0, 1e-4, 3)
    reference_rotation = rot_from_rotvec(rng.normal(0.0, 0.02, 3)) @ T0[:3, :3]
    force, moment, exerted = rng.normal(0.0, 5.0, 3), rng.normal(0.0, 0.2, 3), rng.normal(0.0, 5.0, 3)
    k, k_r = np.array([2000.0, 2000.0, 0.0]), np.array([20.0, 20.0, 2.0])
    zero = np.zeros(3)
    pos, vel, rot, omega = np.empty(3), np.empty(3), np.empty((3, 3)), np.empty(3)
    q, qd, info, T_cmd = np.empty(6), np.empty(6), np.empty(3), np.empty((4, 4))
    status = hand_command(0.002, gains.mass, gains.inertia, law.position, law.velocity, law.rotation,
                          law.angular_velocity, reference, offset, reference_rotation, force, exerted, k,
                          gains.damping, moment, zero, k_r, gains.rotational_damping, 0.01, 0.1,
                          pos, vel, rot, omega, inverse_transform_cached(TCP), q_ref, KINEMATICS, GUARD_ARRAY,
                          T_cmd, q, qd, info)
    assert status == IK_OK
    p_ref, R_ref = law.update(0.002, reference + offset, reference_rotation, force, moment, exerted, zero,
                              stiffness=k, rotational_stiffness=k_r, max_speed=0.01, max_angular_speed=0.1)
    np.testing.assert_array_equal(pos, p_ref)
    np.testing.assert_array_equal(rot, R_ref)
    np.testing.assert_array_equal(vel, law.velocity)
    np.testing.assert_array_equal(omega, law.angular_velocity)
    q_expected = inverse_kinematics(law.pose_matrix(), q_ref, TCP)
    np.testing.assert_allclose(q, q_expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qd, (q_expected - q_ref) / 0.002, rtol=0, atol=1e-9)


def test_hand_command_reports_an_unreachable_pose_with_the_ik_error():
    q_ref = Q_HOME.copy()
    T0 = flange_transform(q_ref) @ TCP
    gains = AdmittanceGains()
    law = CartesianAdmittance(T0[:3, 3] + np.array([2.0, 0.0, 0.0]), T0[:3, :3], gains)  # 2 m away: out of reach
    zero = np.zeros(3)
    q, qd, info, T_cmd = np.empty(6), np.empty(6), np.empty(3), np.empty((4, 4))
    out = np.empty(3), np.empty(3), np.empty((3, 3)), np.empty(3)
    status = hand_command(0.002, gains.mass, gains.inertia, law.position, law.velocity, law.rotation,
                          law.angular_velocity, law.position, zero, law.rotation, zero, zero, gains.stiffness,
                          gains.damping, zero, zero, gains.rotational_stiffness, gains.rotational_damping, 0.05, 0.6,
                          *out, inverse_transform_cached(TCP), q_ref, KINEMATICS, GUARD_ARRAY, T_cmd, q, qd, info)
    assert status != IK_OK
    error = ik_failure(status, T_cmd, q, info, GUARD)
    assert isinstance(error, IKError) and "out of reach" in str(error)
    with pytest.raises(IKError, match="out of reach"):
        inverse_kinematics(T_cmd, q_ref, TCP)


@pytest.mark.parametrize("seed", range(5))
def test_turned_is_the_rotation_vector_applied_on_the_left(seed):
    rng = np.random.default_rng(seed)
    R = _random_rotation(rng)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = float(rng.uniform(-0.3, 0.3))
    out = np.empty((3, 3))
    turned(*(axis * angle), R, out)
    np.testing.assert_allclose(out, rot_from_rotvec(axis * angle) @ R, rtol=0, atol=1e-14)
    turned(0.0, 0.0, 0.0, R, out)
    np.testing.assert_allclose(out, R, rtol=0, atol=1e-15)


def test_physics_health_sums_the_warnings_and_flags_a_nonfinite_velocity():
    counts = np.zeros((7, 2), dtype=np.int32)[:, 1]  # strided, as MjData.warning.number is
    qvel = np.zeros(8)
    assert physics_health(counts, qvel) == 0
    counts_full = np.zeros((7, 2), dtype=np.int32)
    counts_full[3, 1], counts_full[5, 1] = 2, 1
    assert physics_health(counts_full[:, 1], qvel) == 3
    qvel[4] = np.nan
    assert physics_health(counts, qvel) == NONFINITE_VELOCITY
    qvel[4] = np.inf
    assert physics_health(counts, qvel) == NONFINITE_VELOCITY


@pytest.mark.parametrize("seed", range(5))
def test_lowest_vertex_depth_is_that_of_the_posed_outline(seed):
    rng = np.random.default_rng(seed)
    outline = np.column_stack([rng.normal(0.0, 0.01, (6, 2)), np.zeros(6)])
    R, p = _random_rotation(rng), rng.normal(0.0, 0.1, 3)
    points = (R @ outline.T).T + p
    assert lowest_vertex_depth(outline, R, p, 0.05) == pytest.approx(0.05 - points[:, 2].min(), abs=1e-15)
