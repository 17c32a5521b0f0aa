"""Orientation representation for DMPs: rotation vectors relative to a reference, no wraps.

Why this module exists
----------------------
The hole-search DMP moves the tool's rotation {rx, ry, rz} (Table 1 of the paper). Running a
DMP per axis on Euler angles, or on the absolute rotation vector a UR controller reports,
breaks whenever the representation wraps: a tool pointing down sits at |r| ~ pi, where the
UR rotation vector jumps between +pi and -pi from one sample to the next; Euler angles jump
at +-pi too. A DMP fitted on such a signal sees a 2 pi step and reproduces garbage.

The representation used here is the rotation vector (log map) of the orientation *relative
to a reference orientation* (by default the first sample, i.e. the skill's start pose), made
continuous along the trajectory:

1. quaternion sign continuity (q and -q are the same rotation: flip so consecutive samples
   have a non-negative dot product), then
2. the log map of each relative quaternion, then
3. unwrapping: of the equivalent rotation vectors r_hat * (theta + 2 pi m) the one closest
   to the previous sample is chosen, so the curve stays continuous even when the relative
   rotation passes through pi (its magnitude then simply exceeds pi).

The exp map accepts any magnitude, so the round trip quaternion -> rotation vector ->
quaternion is exact (up to the sign of q, which is irrelevant) however far the curve goes.
For the small tilts of a hole search the relative rotation vector is, to first order, the
tilt angle about each tool axis, which is what the paper's R_{x,y,z} mean.

Conventions: quaternions are (w, x, y, z), unit norm; rotation vectors are axis * angle in
radians; ``frame="body"`` composes relative rotations in the reference's own (tool) frame,
q = q_ref * exp(r), ``frame="world"`` in the base frame, q = exp(r) * q_ref.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "IDENTITY_QUATERNION",
    "normalize_quaternions",
    "quaternion_multiply",
    "quaternion_conjugate",
    "quaternion_from_rotvec",
    "rotvec_from_quaternion",
    "make_quaternions_continuous",
    "unwrap_rotvecs",
    "quaternions_to_rotvecs",
    "rotvecs_to_quaternions",
    "quaternion_angle",
    "matrix_from_quaternion",
    "quaternion_from_matrix",
]

IDENTITY_QUATERNION = np.array([1.0, 0.0, 0.0, 0.0])

# Below this rotation angle (rad) the exp/log maps switch to their Taylor series, where the
# closed forms lose precision (sin(x)/x and x/sin(x) at x -> 0).
_SMALL_ANGLE = 1e-8

_FRAMES = ("body", "world")


def _as_array(value, name: str, last_dim: int) -> np.ndarray:
    """Return ``value`` as a float array with trailing dimension ``last_dim``.

    Raises
    ------
    ValueError
        If the trailing dimension is wrong or any element is not finite.
    """
    array = np.asarray(value, dtype=float)
    if array.ndim == 0 or array.shape[-1] != last_dim:
        raise ValueError(f"{name} must have shape (..., {last_dim}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return array


def normalize_quaternions(quaternions) -> np.ndarray:
    """Normalise quaternions to unit length.

    Parameters
    ----------
    quaternions : array-like, shape (..., 4)
        Quaternions (w, x, y, z), any non-zero norm.

    Returns
    -------
    unit_quaternions : ndarray, shape (..., 4)

    Raises
    ------
    ValueError
        If the shape is not (..., 4), a value is not finite or a norm is (close to) zero.
    """
    q = _as_array(quaternions, "quaternions", 4)
    norms = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError("quaternions contain a zero-norm quaternion, which is no rotation")
    return q / norms


def quaternion_multiply(q1, q2) -> np.ndarray:
    """Hamilton product q1 * q2 (apply q2 first, then q1), broadcasting.

    Parameters
    ----------
    q1, q2 : array-like, shape (..., 4)
        Quaternions (w, x, y, z).

    Returns
    -------
    product : ndarray, shape (..., 4)
    """
    a = _as_array(q1, "q1", 4)
    b = _as_array(q2, "q2", 4)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quaternion_conjugate(quaternions) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion).

    Parameters
    ----------
    quaternions : array-like, shape (..., 4)

    Returns
    -------
    conjugates : ndarray, shape (..., 4)
    """
    q = _as_array(quaternions, "quaternions", 4).copy()
    q[..., 1:] *= -1.0
    return q


def quaternion_from_rotvec(rotvecs) -> np.ndarray:
    """Exp map: rotation vectors (axis * angle) to unit quaternions.

    Any magnitude is accepted (an angle beyond pi gives the equivalent rotation), which is
    what makes unwrapped curves round-trip.

    Parameters
    ----------
    rotvecs : array-like, shape (..., 3)

    Returns
    -------
    quaternions : ndarray, shape (..., 4)
        (w, x, y, z); w may be negative for angles beyond pi.
    """
    r = _as_array(rotvecs, "rotvecs", 3)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    small = angle < _SMALL_ANGLE
    safe_angle = np.where(small, 1.0, angle)
    # sin(theta/2)/theta with its series 1/2 - theta^2/48 near zero.
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe_angle)
    return np.concatenate([np.cos(half), scale * r], axis=-1)


def rotvec_from_quaternion(quaternions) -> np.ndarray:
    """Log map: unit quaternions to principal rotation vectors (angle in [0, pi]).

    Parameters
    ----------
    quaternions : array-like, shape (..., 4)
        (w, x, y, z); normalised internally.

    Returns
    -------
    rotvecs : ndarray, shape (..., 3)
        Rotation vectors with norm <= pi. For sequences use :func:`quaternions_to_rotvecs`,
        which also removes the jumps at pi.
    """
    q = normalize_quaternions(quaternions)
    # q and -q are the same rotation; w >= 0 picks the angle in [0, pi].
    q = np.where(q[..., :1] < 0.0, -q, q)
    w = q[..., :1]
    v = q[..., 1:]
    vector_norm = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(vector_norm, w)
    small = vector_norm < _SMALL_ANGLE
    safe_norm = np.where(small, 1.0, vector_norm)
    # angle / |v| -> 2 / w as |v| -> 0.
    scale = np.where(small, 2.0 / w, angle / safe_norm)
    return scale * v


def make_quaternions_continuous(quaternions) -> np.ndarray:
    """Flip quaternion signs so that consecutive samples lie in the same hemisphere.

    Parameters
    ----------
    quaternions : array-like, shape (n_samples, 4)

    Returns
    -------
    continuous : ndarray, shape (n_samples, 4)
        The same rotations with ``dot(q[k], q[k + 1]) >= 0`` for every k.
    """
    q = normalize_quaternions(quaternions)
    if q.ndim != 2:
        raise ValueError(f"quaternions must have shape (n_samples, 4), got {q.shape}")
    out = q.copy()
    for k in range(1, len(out)):
        if np.dot(out[k - 1], out[k]) < 0.0:
            out[k] = -out[k]
    return out


def unwrap_rotvecs(rotvecs) -> np.ndarray:
    """Remove 2 pi jumps from a sequence of rotation vectors.

    Each sample r_k = r_hat * theta is replaced by the equivalent r_hat * (theta + 2 pi m)
    (m integer) closest to the previous, already unwrapped sample, so that the curve is
    continuous wherever the underlying rotation is.

    Parameters
    ----------
    rotvecs : array-like, shape (n_samples, 3)

    Returns
    -------
    unwrapped : ndarray, shape (n_samples, 3)
        Same rotations; norms may exceed pi.
    """
    r = _as_array(rotvecs, "rotvecs", 3)
    if r.ndim != 2:
        raise ValueError(f"rotvecs must have shape (n_samples, 3), got {r.shape}")
    out = r.copy()
    for k in range(1, len(out)):
        previous = out[k - 1]
        angle = np.linalg.norm(out[k])
        if angle < _SMALL_ANGLE:
            # Identity: the axis is arbitrary, so take the previous sample's; then the
            # candidates are the full turns 2 pi m along it.
            previous_norm = np.linalg.norm(previous)
            if previous_norm < _SMALL_ANGLE:
                continue
            axis = previous / previous_norm
        else:
            axis = out[k] / angle
        # Distance^2 to previous = |prev|^2 - p^2 + (theta + 2 pi m - p)^2, p = prev . axis,
        # minimised by the m that brings theta + 2 pi m closest to p.
        projection = float(np.dot(previous, axis))
        turns = np.round((projection - angle) / (2.0 * np.pi))
        out[k] = axis * (angle + 2.0 * np.pi * turns)
    return out


def _check_frame(frame: str) -> None:
    if frame not in _FRAMES:
        raise ValueError(f"frame must be one of {_FRAMES}, got {frame!r}")


def quaternions_to_rotvecs(quaternions, reference=None, frame: str = "body") -> np.ndarray:
    """Continuous rotation vectors of orientations relative to a reference orientation.

    Parameters
    ----------
    quaternions : array-like, shape (n_samples, 4)
        Orientations (w, x, y, z) along a trajectory.
    reference : array-like, shape (4,), optional
        Reference orientation; default the first sample (so the curve starts at zero).
    frame : {"body", "world"}
        "body": r_k = log(q_ref^-1 * q_k), rotation expressed in the reference (tool)
        frame; "world": r_k = log(q_k * q_ref^-1), expressed in the base frame.

    Returns
    -------
    rotvecs : ndarray, shape (n_samples, 3)
        Continuous (no 2 pi jumps) rotation vectors; invert with
        :func:`rotvecs_to_quaternions` and the same reference and frame.
    """
    _check_frame(frame)
    q = make_quaternions_continuous(quaternions)
    ref = q[0] if reference is None else normalize_quaternions(reference)
    if ref.shape != (4,):
        raise ValueError(f"reference must have shape (4,), got {ref.shape}")
    ref_inv = quaternion_conjugate(ref)
    relative = (
        quaternion_multiply(ref_inv, q) if frame == "body" else quaternion_multiply(q, ref_inv)
    )
    return unwrap_rotvecs(rotvec_from_quaternion(relative))


def rotvecs_to_quaternions(rotvecs, reference=None, frame: str = "body") -> np.ndarray:
    """Orientations from rotation vectors relative to a reference (inverse of the above).

    Parameters
    ----------
    rotvecs : array-like, shape (..., 3)
    reference : array-like, shape (4,), optional
        Reference orientation (w, x, y, z); default identity.
    frame : {"body", "world"}
        As in :func:`quaternions_to_rotvecs`.

    Returns
    -------
    quaternions : ndarray, shape (..., 4)
        Unit quaternions with w >= 0.
    """
    _check_frame(frame)
    ref = IDENTITY_QUATERNION if reference is None else normalize_quaternions(reference)
    if ref.shape != (4,):
        raise ValueError(f"reference must have shape (4,), got {ref.shape}")
    relative = quaternion_from_rotvec(rotvecs)
    q = quaternion_multiply(ref, relative) if frame == "body" else quaternion_multiply(relative, ref)
    q = normalize_quaternions(q)
    return np.where(q[..., :1] < 0.0, -q, q)


def quaternion_angle(q1, q2) -> np.ndarray:
    """Angle of the rotation between two orientations (geodesic distance on SO(3)).

    Parameters
    ----------
    q1, q2 : array-like, shape (..., 4)

    Returns
    -------
    angle : ndarray, shape (...)
        In [0, pi] radians; insensitive to the sign of either quaternion.
    """
    relative = quaternion_multiply(quaternion_conjugate(normalize_quaternions(q1)),
                                   normalize_quaternions(q2))
    # atan2 form: accurate for tiny angles, unlike 2 acos(|w|).
    return 2.0 * np.arctan2(np.linalg.norm(relative[..., 1:], axis=-1), np.abs(relative[..., 0]))


def matrix_from_quaternion(quaternions) -> np.ndarray:
    """Rotation matrices from quaternions.

    Parameters
    ----------
    quaternions : array-like, shape (..., 4)
        (w, x, y, z), normalised internally.

    Returns
    -------
    matrices : ndarray, shape (..., 3, 3)
    """
    w, x, y, z = np.moveaxis(normalize_quaternions(quaternions), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quaternion_from_matrix(matrices) -> np.ndarray:
    """Quaternions from rotation matrices (numerically robust branch selection).

    Parameters
    ----------
    matrices : array-like, shape (..., 3, 3)
        Proper rotation matrices.

    Returns
    -------
    quaternions : ndarray, shape (..., 4)
        (w, x, y, z) with w >= 0.

    Raises
    ------
    ValueError
        If the shape is not (..., 3, 3), a value is not finite, or a matrix is not a
        rotation (orthonormal with determinant +1, tolerance 1e-6).
    """
    m = np.asarray(matrices, dtype=float)
    if m.ndim < 2 or m.shape[-2:] != (3, 3):
        raise ValueError(f"matrices must have shape (..., 3, 3), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError("matrices contain non-finite values (NaN or inf)")
    identity_error = np.abs(np.swapaxes(m, -1, -2) @ m - np.eye(3)).max(initial=0.0)
    if identity_error > 1e-6 or np.any(np.linalg.det(m) < 0.0):
        raise ValueError("matrices must be rotations (orthonormal, determinant +1)")
    flat = m.reshape(-1, 3, 3)
    out = np.empty((len(flat), 4))
    for i, r in enumerate(flat):
        trace = np.trace(r)
        # Pick the largest of w, x, y, z to divide by (Shepperd's method).
        candidates = np.array([trace, r[0, 0], r[1, 1], r[2, 2]])
        k = int(np.argmax(candidates))
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + trace)
            q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
        out[i] = q
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    out = np.where(out[:, :1] < 0.0, -out, out)
    return out.reshape(m.shape[:-2] + (4,))
