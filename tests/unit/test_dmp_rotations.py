"""Tests of peghole_dmp.rotations: exp/log maps, continuity across +-pi, DMPs on orientations.

scipy.spatial.transform.Rotation is the independent reference (it uses (x, y, z, w) unless
scalar_first=True).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from peghole_dmp.dmp import DMP
from peghole_dmp.rotations import (
    make_quaternions_continuous,
    matrix_from_quaternion,
    normalize_quaternions,
    quaternion_angle,
    quaternion_conjugate,
    quaternion_from_matrix,
    quaternion_from_rotvec,
    quaternion_multiply,
    quaternions_to_rotvecs,
    rotvec_from_quaternion,
    rotvecs_to_quaternions,
    unwrap_rotvecs,
)

PROPERTY_SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)
rotvec_strategy = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3).map(np.array)


def random_quaternions(seed, count):
    return Rotation.random(count, rng=np.random.default_rng(seed)).as_quat(scalar_first=True)


def test_exp_log_and_products_agree_with_scipy():
    q = random_quaternions(0, 200)
    r = Rotation.from_quat(q, scalar_first=True)
    np.testing.assert_allclose(rotvec_from_quaternion(q), r.as_rotvec(), atol=1e-12)
    back = quaternion_from_rotvec(r.as_rotvec())
    assert np.all(quaternion_angle(back, q) < 1e-12)
    q2 = random_quaternions(1, 200)
    product = quaternion_multiply(q, q2)
    expected = (r * Rotation.from_quat(q2, scalar_first=True)).as_quat(scalar_first=True)
    assert np.all(quaternion_angle(product, expected) < 1e-12)
    np.testing.assert_allclose(matrix_from_quaternion(q), r.as_matrix(), atol=1e-12)
    assert np.all(quaternion_angle(quaternion_from_matrix(r.as_matrix()), q) < 1e-10)
    np.testing.assert_allclose(quaternion_multiply(q, quaternion_conjugate(q)),
                               np.tile([1.0, 0, 0, 0], (200, 1)), atol=1e-12)


@PROPERTY_SETTINGS
@given(rotvec=rotvec_strategy)
def test_log_inverts_exp_within_pi(rotvec):
    if np.linalg.norm(rotvec) >= np.pi - 1e-6:
        rotvec = rotvec * (np.pi - 1e-3) / np.linalg.norm(rotvec)
    np.testing.assert_allclose(rotvec_from_quaternion(quaternion_from_rotvec(rotvec)), rotvec, atol=1e-10)


def test_small_angles_keep_full_precision():
    tiny = np.array([1e-11, -2e-11, 3e-12])
    q = quaternion_from_rotvec(tiny)
    np.testing.assert_allclose(rotvec_from_quaternion(q), tiny, rtol=1e-9, atol=0)
    assert quaternion_angle(q, [1.0, 0, 0, 0]) == pytest.approx(np.linalg.norm(tiny), rel=1e-9)
    np.testing.assert_array_equal(rotvec_from_quaternion([1.0, 0, 0, 0]), np.zeros(3))


def test_rotation_through_pi_stays_continuous():
    """A yaw from 150 to 210 deg about a tilted axis: the principal log jumps at 180 deg."""
    axis = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    angles = np.deg2rad(np.linspace(150.0, 210.0, 121))
    q = Rotation.from_rotvec(angles[:, None] * axis).as_quat(scalar_first=True)
    q[::3] *= -1.0  # arbitrary quaternion signs, as sensors deliver them
    principal = rotvec_from_quaternion(q)
    assert np.linalg.norm(np.diff(principal, axis=0), axis=1).max() > 6.0  # the wrap bug
    rotvecs = quaternions_to_rotvecs(q, reference=[1.0, 0, 0, 0], frame="world")
    steps = np.linalg.norm(np.diff(rotvecs, axis=0), axis=1)
    assert steps.max() < 1.01 * np.deg2rad(0.5)
    np.testing.assert_allclose(np.linalg.norm(rotvecs, axis=1), angles, atol=1e-12)
    back = rotvecs_to_quaternions(rotvecs, reference=[1.0, 0, 0, 0], frame="world")
    assert quaternion_angle(back, q).max() < 1e-12


def test_tool_pointing_down_relative_representation_has_no_wrap():
    """A UR TCP points down: rotation pi about x. Its absolute rotation vector (what the UR
    controller reports) flips between +-pi x for tiny tilts; relative to the start it is the
    tilt itself."""
    down = Rotation.from_rotvec([np.pi, 0.0, 0.0])
    tilt = np.deg2rad(np.stack([3.0 * np.sin(np.linspace(0, 2 * np.pi, 101)),
                                2.0 * np.sin(np.linspace(0, np.pi, 101)), np.zeros(101)], axis=1))
    orientations = down * Rotation.from_rotvec(tilt)  # tilts in the tool frame
    q = orientations.as_quat(scalar_first=True)
    absolute = orientations.as_rotvec()
    assert np.linalg.norm(np.diff(absolute, axis=0), axis=1).max() > 6.0  # the UR wrap
    relative = quaternions_to_rotvecs(q)  # reference = first sample, tool frame
    np.testing.assert_allclose(relative, tilt, atol=1e-12)
    back = rotvecs_to_quaternions(relative, reference=q[0])
    assert quaternion_angle(back, q).max() < 1e-12
    world = quaternions_to_rotvecs(q, frame="world")
    back_world = rotvecs_to_quaternions(world, reference=q[0], frame="world")
    assert quaternion_angle(back_world, q).max() < 1e-12


def test_dmp_on_an_orientation_crossing_pi():
    axis = np.array([0.0, 0.3, 1.0]) / np.linalg.norm([0.0, 0.3, 1.0])
    u = np.linspace(0.0, 1.0, 150)
    smooth = 10 * u**3 - 15 * u**4 + 6 * u**5
    angles = np.deg2rad(140.0 + 80.0 * smooth)  # 140 -> 220 deg, through 180
    q = Rotation.from_rotvec(angles[:, None] * axis).as_quat(scalar_first=True)
    rotvecs = quaternions_to_rotvecs(q, reference=[1.0, 0, 0, 0], frame="world")
    dmp = DMP(3, 30).fit(rotvecs)
    reproduced = rotvecs_to_quaternions(dmp.rollout().positions, reference=[1.0, 0, 0, 0], frame="world")
    errors = quaternion_angle(reproduced, q)
    assert errors.max() < 0.01 * np.deg2rad(80.0)


def test_unwrap_handles_identity_samples_and_full_turns():
    axis = np.array([0.0, 0.0, 1.0])
    angles = np.linspace(0.0, 4.0 * np.pi, 81)  # two full turns, passing identity at 2 pi
    q = quaternion_from_rotvec(angles[:, None] * axis)
    rotvecs = unwrap_rotvecs(rotvec_from_quaternion(make_quaternions_continuous(q)))
    np.testing.assert_allclose(rotvecs[:, 2], angles, atol=1e-9)
    np.testing.assert_array_equal(unwrap_rotvecs(np.zeros((4, 3))), np.zeros((4, 3)))


@PROPERTY_SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_relative_round_trip_for_random_smooth_paths(seed):
    rng = np.random.default_rng(seed)
    start = Rotation.random(rng=rng)
    increments = rng.normal(0.0, 0.08, (60, 3))
    path = start * Rotation.from_rotvec(np.cumsum(increments, axis=0))
    q = path.as_quat(scalar_first=True) * rng.choice([-1.0, 1.0], (60, 1))
    for frame in ("body", "world"):
        rotvecs = quaternions_to_rotvecs(q, frame=frame)
        assert np.linalg.norm(np.diff(rotvecs, axis=0), axis=1).max() < 0.6
        back = rotvecs_to_quaternions(rotvecs, reference=q[0], frame=frame)
        assert quaternion_angle(back, q).max() < 1e-10


def test_invalid_rotation_inputs_are_rejected():
    with pytest.raises(ValueError, match=r"quaternions must have shape \(\.\.\., 4\), got \(3,\)"):
        normalize_quaternions([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="zero-norm"):
        normalize_quaternions([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="non-finite"):
        quaternion_from_rotvec([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"rotvecs must have shape \(n_samples, 3\)"):
        unwrap_rotvecs(np.zeros(3))
    with pytest.raises(ValueError, match="frame must be one of"):
        quaternions_to_rotvecs(np.tile([1.0, 0, 0, 0], (3, 1)), frame="tool")
    with pytest.raises(ValueError, match=r"reference must have shape \(4,\)"):
        rotvecs_to_quaternions(np.zeros((2, 3)), reference=np.tile([1.0, 0, 0, 0], (2, 1)))
    with pytest.raises(ValueError, match="must be rotations"):
        quaternion_from_matrix(np.diag([1.0, 1.0, -1.0]))
