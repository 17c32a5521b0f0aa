"""UR3 kinematics: DH forward kinematics, guarded inverse kinematics."""
from __future__ import annotations

import numpy as np
import pytest
from ur_analytic_ik import ur3

from peghole_dmp.kinematics import (
    IKError,
    IKGuard,
    flange_transform,
    forward_kinematics,
    geometric_jacobian,
    inverse_kinematics,
    singularity_distances,
)

Q_WORK = np.array([0.1, -1.2, 1.3, -1.6, -1.57, 0.2])


@pytest.mark.parametrize("seed", range(20))
def test_dh_forward_kinematics_matches_ur_analytic_ik(seed):
    q = np.random.default_rng(seed).uniform(-np.pi, np.pi, 6)
    assert np.abs(forward_kinematics(q) - ur3.forward_kinematics(*q)).max() < 1e-12
    assert np.abs(flange_transform(q) - forward_kinematics(q)).max() < 1e-12


def test_ik_round_trip_with_tcp_and_unwrapping():
    tcp = np.eye(4)
    tcp[2, 3] = 0.2175
    T = forward_kinematics(Q_WORK, tcp)
    q = inverse_kinematics(T, Q_WORK + 0.02, tcp)
    assert np.abs(q - Q_WORK).max() < 1e-9
    # A reference one turn away on wrist 3: the solution is unwrapped next to it.
    ref = Q_WORK - np.array([0, 0, 0, 0, 0, 2 * np.pi])
    q2 = inverse_kinematics(T, ref, tcp, IKGuard(max_joint_jump=0.5))
    assert np.isclose(q2[5], ref[5])


def test_jacobian_matches_finite_differences():
    J = geometric_jacobian(Q_WORK)
    eps = 1e-7
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        dp = (forward_kinematics(Q_WORK + dq)[:3, 3] - forward_kinematics(Q_WORK - dq)[:3, 3]) / (2 * eps)
        assert np.allclose(J[:3, i], dp, atol=1e-6)


def test_unreachable_far_and_singular_targets_raise_ikerror():
    T = forward_kinematics(Q_WORK)
    far = T.copy()
    far[:3, 3] = [2.0, 0.0, 0.3]
    with pytest.raises(IKError, match="reach"):
        inverse_kinematics(far, Q_WORK)
    moved = forward_kinematics(Q_WORK + np.array([0.9, 0, 0, 0, 0, 0]))
    with pytest.raises(IKError, match="from the reference"):
        inverse_kinematics(moved, Q_WORK)
    q_wrist_singular = Q_WORK.copy()
    q_wrist_singular[4] = 0.0
    assert singularity_distances(q_wrist_singular)[1] < 1e-9
    with pytest.raises(IKError, match="singularity"):
        inverse_kinematics(forward_kinematics(q_wrist_singular), q_wrist_singular)


@pytest.mark.parametrize("T,q,msg", [
    (np.eye(3), Q_WORK, "shape"),
    (np.eye(4), np.zeros(5), "shape"),
    (np.eye(4), np.array([0, 0, np.nan, 0, 0, 0]), "non-finite"),
])
def test_malformed_input_gives_valueerror(T, q, msg):
    with pytest.raises(ValueError, match=msg):
        inverse_kinematics(T, q)


@pytest.mark.parametrize("seed", range(10))
def test_compiled_closed_form_gives_the_same_solutions_as_ur_analytic_ik(seed):
    from peghole_dmp.kinematics import DH_A, DH_D
    from peghole_dmp.kinematics_kernels import all_solutions

    rng = np.random.default_rng([seed, 0x1C])
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        T = ur3.forward_kinematics(*q)
        ours = np.empty((8, 6))
        n = all_solutions(np.ascontiguousarray(T), DH_D, DH_A, ours)
        ours = ours[np.isfinite(ours[:, 0])]
        theirs = np.array([s.ravel() for s in ur3.inverse_kinematics(T)])
        assert n == len(ours) >= 1
        # Every solution poses the flange at T, and the two sets are the same (angles mod 2 pi).
        for s in ours:
            assert np.abs(ur3.forward_kinematics(*s) - T).max() < 1e-9
        wrapped = lambda x: (x + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
        for s in theirs:
            assert np.abs(wrapped(ours - s)).max(axis=1).min() < 1e-7
        for s in ours:
            assert np.abs(wrapped(theirs - s)).max(axis=1).min() < 1e-7


@pytest.mark.parametrize("seed", range(5))
def test_guarded_ik_picks_the_solution_ur_analytic_ik_calls_closest(seed):
    rng = np.random.default_rng([seed, 0x1D])
    tcp = np.eye(4)
    tcp[2, 3] = 0.2175
    checked = 0
    for _ in range(100):
        q = Q_WORK + rng.uniform(-0.6, 0.6, 6)
        if np.min(singularity_distances(q)[:2]) < 0.1:
            continue
        ref = q + rng.uniform(-0.2, 0.2, 6)
        T = forward_kinematics(q, tcp)
        theirs = ur3.inverse_kinematics_closest_with_tcp(T, tcp, *ref)[0].ravel()
        theirs = ref + (theirs - ref + np.pi) % (2 * np.pi) - np.pi
        ours = inverse_kinematics(T, ref, tcp, IKGuard(max_joint_jump=1.0, min_wrist_radius=0.0))
        assert np.abs(ours - theirs).max() < 1e-9
        assert np.abs(ours - q).max() < 1e-9
        checked += 1
    assert checked > 50


def test_non_finite_target_is_an_ik_error_not_a_crash():
    T = forward_kinematics(Q_WORK)
    T[0, 3] = np.nan
    with pytest.raises(IKError, match="non-finite"):
        inverse_kinematics(T, Q_WORK)
