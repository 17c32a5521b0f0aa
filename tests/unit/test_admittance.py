"""Admittance law: stability against a stiff spring environment and force tracking (no MuJoCo).

The plant is a point mass on a position servo (a stiff PD spring toward the commanded position,
as the UR's joint servo, with one command period of delay) touching a stiff wall; the FT
sensor measures the wall force plus the tool's own inertial force, as a real wrist sensor does.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from peghole_dmp.admittance import (
    AdmittanceGains,
    CartesianAdmittance,
    contact_wrench_at_tcp,
    rotation_matrix_from_rotvec,
    rotvec_from_rotation_matrix,
)

DT = 0.002
SUBSTEPS = 20  # plant integration steps per command period


def _run_wall(exerted_z: float, wall_stiffness: float, seconds: float = 1.5, noise: float = 0.15, seed: int = 0,
              gains: AdmittanceGains | None = None):
    """Press down onto a wall at z = 0 under force control on z; returns the force history."""
    rng = np.random.default_rng(seed)
    gains = gains or AdmittanceGains()
    adm = CartesianAdmittance(np.array([0.0, 0.0, 0.002]), np.eye(3), gains)
    tool_mass, servo_k, servo_d = 1.35, 1.0e5, 2.0 * math.sqrt(1.0e5 * 1.35)
    z, vz = 0.002, 0.0
    command = z
    forces = []
    acc = 0.0
    h = DT / SUBSTEPS
    for _ in range(int(seconds / DT)):
        wall = wall_stiffness * max(0.0, -z)  # upward force of the wall on the tool
        # The sensor reading is the force the flange exerts on the tool: m a - F_wall (z up),
        # i.e. it also carries the tool's own inertia.
        reading_world_z = tool_mass * acc - wall + noise * rng.standard_normal()
        # Sensor frame = world frame here (R = I), so the reading maps straight to a contact force.
        contact_force, contact_moment = contact_wrench_at_tcp(
            np.array([0.0, 0.0, reading_world_z, 0.0, 0.0, 0.0]), np.eye(3), np.zeros(3), np.zeros(3))
        pos, _ = adm.update(DT, adm.position.copy(), np.eye(3), contact_force, contact_moment,
                            np.array([0.0, 0.0, exerted_z]), stiffness=np.array([2000.0, 2000.0, 0.0]))
        target = command  # one command period of delay: the servo acts on the previous command
        command = float(pos[2])
        for _ in range(SUBSTEPS):
            wall = wall_stiffness * max(0.0, -z)
            acc = (servo_k * (target - z) - servo_d * vz + wall) / tool_mass
            vz += h * acc
            z += h * vz
        forces.append(wall)
    return np.array(forces)


@pytest.mark.parametrize("wall_stiffness", [2.0e4, 1.0e5, 1.0e6])
def test_force_control_is_stable_against_stiff_wall_and_tracks_the_force(wall_stiffness):
    forces = _run_wall(-10.0, wall_stiffness)
    steady = forces[-250:]
    assert abs(steady.mean() - 10.0) < 0.2, steady.mean()
    # No sustained oscillation: the steady spread is the sensor noise's doing (0.15 N), not a limit cycle.
    assert steady.std() < 0.5
    assert forces.max() < 25.0


def test_noise_free_force_tracking_is_exact():
    forces = _run_wall(-7.5, 1.0e5, noise=0.0)
    assert abs(forces[-1] - 7.5) < 1e-3


def test_stiffness_axes_return_to_reference_and_speed_is_capped():
    gains = AdmittanceGains(max_speed=0.01)
    adm = CartesianAdmittance(np.zeros(3), np.eye(3), gains)
    reference = np.array([0.05, 0.0, 0.0])
    speeds = []
    for _ in range(4000):
        adm.update(DT, reference, np.eye(3), np.zeros(3), np.zeros(3))
        speeds.append(np.linalg.norm(adm.velocity))
    assert max(speeds) <= 0.01 + 1e-12
    assert np.allclose(adm.position, reference, atol=1e-5)


def test_rotation_tracks_reference_and_complies_with_a_contact_moment():
    adm = CartesianAdmittance(np.zeros(3), np.eye(3))
    reference = rotation_matrix_from_rotvec([0.1, 0.0, 0.0])
    for _ in range(3000):
        adm.update(DT, np.zeros(3), reference, np.zeros(3), np.zeros(3))
    assert np.allclose(rotvec_from_rotation_matrix(adm.rotation), [0.1, 0.0, 0.0], atol=1e-5)
    # A steady contact moment of 0.3 N m about x deflects by moment / stiffness (6 N m/rad).
    for _ in range(4000):
        adm.update(DT, np.zeros(3), reference, np.zeros(3), np.array([0.3, 0.0, 0.0]))
    assert rotvec_from_rotation_matrix(adm.rotation)[0] == pytest.approx(0.1 + 0.3 / 6.0, abs=1e-4)


def test_rotation_maps_round_trip_including_near_pi():
    rng = np.random.default_rng(4)
    for _ in range(200):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0.0, math.pi - 1e-6)
        r = axis * angle
        R = rotation_matrix_from_rotvec(r)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.allclose(rotvec_from_rotation_matrix(R), r, atol=1e-9)
    assert np.allclose(rotvec_from_rotation_matrix(np.eye(3)), 0.0)
    assert np.allclose(rotation_matrix_from_rotvec([1e-10, 0.0, 0.0]), np.eye(3), atol=1e-9)


def test_contact_wrench_moves_the_moment_to_the_tcp():
    # Tool pointing down: sensor z = world -z. Pressing down reads +Fz; the plate pushes up.
    R = np.diag([1.0, -1.0, -1.0])
    force, moment = contact_wrench_at_tcp(np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0]), R,
                                          np.array([0.0, 0.0, 0.2]), np.array([0.01, 0.0, 0.1]))
    assert np.allclose(force, [0.0, 0.0, 10.0])
    # moment about the TCP of the sensor-side balance: (sensor - tcp) x force
    assert np.allclose(moment, np.cross([-0.01, 0.0, 0.1], [0.0, 0.0, 10.0]))


def test_bad_gains_and_shapes_raise_value_error():
    with pytest.raises(ValueError, match="mass"):
        AdmittanceGains(mass=0.0)
    with pytest.raises(ValueError, match="inertia"):
        AdmittanceGains(inertia=[0.1, 0.1])
    with pytest.raises(ValueError, match="shape"):
        CartesianAdmittance(np.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match=r"\(6,\)"):
        contact_wrench_at_tcp(np.zeros(5), np.eye(3), np.zeros(3), np.zeros(3))


@pytest.mark.parametrize("seed", range(5))
def test_compiled_step_is_the_law_written_with_scipy_rotations(seed):
    """The compiled step against the law of the module docstring transcribed with scipy."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng([seed, 0xAD])
    gains = AdmittanceGains()
    R0 = Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_matrix()
    adm = CartesianAdmittance(rng.normal(0, 0.1, 3), R0, gains)
    for step in range(50):
        x, v, R, w = adm.position.copy(), adm.velocity.copy(), adm.rotation.copy(), adm.angular_velocity.copy()
        x_ref, f, e = rng.normal(0, 0.01, 3) + x, rng.normal(0, 5.0, 3), rng.normal(0, 2.0, 3)
        # Half the steps with a large orientation error (up to ~170 degrees), half small.
        R_ref = Rotation.from_rotvec(rng.normal(0, 1.5 if step % 2 else 0.01, 3)).as_matrix() @ R
        m, em = rng.normal(0, 0.3, 3), rng.normal(0, 0.1, 3)
        k, d = rng.uniform(0, 3000, 3), rng.uniform(100, 1000, 3)
        k_r, d_r = rng.uniform(0, 10, 3), rng.uniform(0.1, 1.0, 3)
        v_cap, w_cap = (0.01, 0.2) if step % 3 == 0 else (10.0, 10.0)
        pos, rot = adm.update(DT, x_ref, R_ref, f, m, e, em, stiffness=k, damping=d, rotational_stiffness=k_r,
                              rotational_damping=d_r, max_speed=v_cap, max_angular_speed=w_cap)
        v_new = (gains.mass * v + DT * (k * (x_ref - x) + f + e)) / (gains.mass + DT * d)
        if np.linalg.norm(v_new) > v_cap:
            v_new *= v_cap / np.linalg.norm(v_new)
        err = Rotation.from_matrix(R_ref @ R.T).as_rotvec()
        w_new = (gains.inertia * w + DT * (k_r * err + m + em)) / (gains.inertia + DT * d_r)
        if np.linalg.norm(w_new) > w_cap:
            w_new *= w_cap / np.linalg.norm(w_new)
        assert np.allclose(adm.velocity, v_new, rtol=1e-12, atol=1e-15)
        assert np.allclose(adm.angular_velocity, w_new, rtol=1e-9, atol=1e-12)
        assert np.allclose(pos, x + v_new * DT, rtol=0, atol=1e-15)
        assert np.allclose(rot, Rotation.from_rotvec(w_new * DT).as_matrix() @ R, rtol=0, atol=1e-14)
        assert pos is adm.position and pos is not x


def test_step_refuses_a_malformed_reference():
    adm = CartesianAdmittance(np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="shape"):
        adm.update(DT, np.zeros(2), np.eye(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        adm.update(DT, np.zeros(3), np.eye(4), np.zeros(3), np.zeros(3))


def test_contact_wrench_matches_its_formula_for_any_pose():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    for _ in range(50):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(0, 2, 3)).as_matrix()
        T[:3, 3] = rng.normal(0, 0.3, 3)
        tcp = T[:3, 3] + rng.normal(0, 0.1, 3)
        reading = rng.normal(0, 10, 6)
        # Slices of a transform (not contiguous) are accepted as they are.
        force, moment = contact_wrench_at_tcp(reading, T[:3, :3], T[:3, 3], tcp)
        expected_force = -(T[:3, :3] @ reading[:3])
        np.testing.assert_allclose(force, expected_force, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(moment, -(T[:3, :3] @ reading[3:]) + np.cross(T[:3, 3] - tcp, expected_force),
                                   rtol=1e-12, atol=1e-12)
