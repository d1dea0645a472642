"""Rotations and rigid transforms: small, pure, vectorised functions on numpy arrays.

The rotation maths is scipy's (``scipy.spatial.transform.Rotation`` and ``RigidTransform``);
a function is hand-written only where scipy has no equivalent (its docstring says why).

Conventions (as in ``forestdata.schema``):

- Quaternions are ``(w, x, y, z)``, unit norm; functions that return one return it with ``w >= 0``.
- A rotation matrix ``R_ab`` maps vectors in frame ``b`` to frame ``a`` (``v_a = R_ab v_b``);
  a 4x4 transform ``T_ab`` maps points in ``b`` to ``a`` and is also the pose of ``b`` in ``a``.
- Arrays carry leading batch axes: a quaternion array has shape ``(..., 4)``, a rotation matrix
  array ``(..., 3, 3)``, a transform array ``(..., 4, 4)``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

_EPS = 1e-12
_IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])

# scipy's ``Rotation`` takes quaternions scalar-last by default: every call here passes
# ``scalar_first=True`` (scipy >= 1.14) for the ``(w, x, y, z)`` order, and canonical output
# (``w >= 0``). Batches are flattened to one axis for scipy and reshaped back, so any leading
# batch shape works.


def _rotations(q: np.ndarray) -> Rotation:
    """scipy rotations of quaternions ``(..., 4)`` flattened to ``(K, 4)``, normalised; a zero
    quaternion (which scipy rejects) is the identity, as the closed forms made it."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    zero = np.linalg.norm(q, axis=-1, keepdims=True) < _EPS
    return Rotation.from_quat(np.where(zero, _IDENTITY_QUAT, q), scalar_first=True)


def _from_matrices(R: np.ndarray) -> Rotation:
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64).reshape(-1, 3, 3))


def _quat(rot: Rotation, shape: tuple[int, ...]) -> np.ndarray:
    """``(w, x, y, z)`` quaternions of ``rot`` with ``w >= 0``, shaped ``shape + (4,)``."""
    return rot.as_quat(canonical=True, scalar_first=True).reshape(shape + (4,))


# --- quaternions ------------------------------------------------------------------------------


def quat_canonical(q: np.ndarray) -> np.ndarray:
    """Normalise quaternions ``(..., 4)`` to unit norm and ``w >= 0``.

    Hand-written: scipy's canonical form also flips a ``w = 0`` quaternion by its first
    nonzero component and rejects a zero norm; this keeps the sign unless ``w < 0`` (the
    schema's convention) and leaves a zero quaternion zero."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)
    return np.where(q[..., :1] < 0, -q, q)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions ``(..., 4)`` (the rotation ``R(a) R(b)``),
    broadcast; the inputs are normalised first, the product's sign is kept (not canonical)."""
    a, b = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    product = _rotations(a) * _rotations(b)
    return product.as_quat(scalar_first=True).reshape(a.shape)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate: the inverse rotation of unit quaternions ``(..., 4)`` (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    return _rotations(q).inv().as_quat(scalar_first=True).reshape(q.shape)


def quat_from_yaw(yaw: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` of rotations about z by ``yaw`` radians (``w >= 0``)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return _quat(Rotation.from_euler("z", yaw.reshape(-1, 1)), yaw.shape)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (normalised first).

    Hand-written closed form, kept bit for bit: scipy's ``Rotation.as_matrix`` agrees to one
    ulp, but the converter levels the map with it (``odometry.gravity_rotation``, with
    ``rot_z``) and the reference bags' first heightmap has a lidar point on a cell edge, so
    the last bit moves it (``tests/data/conversion_reference.npz`` pins that output)."""
    w, x, y, z = np.moveaxis(quat_canonical(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` (``w >= 0``) of rotation matrices ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=np.float64)
    return _quat(_from_matrices(R), R.shape[:-2])


def quat_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, in ``[0, pi]``, of quaternions ``(..., 4)``."""
    q = np.asarray(q, dtype=np.float64)
    return _rotations(q).magnitude().reshape(q.shape[:-1])


# --- SO(3) -----------------------------------------------------------------------------------


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices ``(..., 3, 3)`` of vectors ``(..., 3)``: ``hat(a) b = a x b``.

    Hand-written: scipy has no skew-symmetric (cross-product) matrix."""
    v = np.asarray(v, dtype=np.float64)
    x, y, z = np.moveaxis(v, -1, 0)
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2
    )


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors ``w`` (axis * angle, radians)."""
    w = np.asarray(w, dtype=np.float64)
    return Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(w.shape[:-1] + (3, 3))


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (axis * angle, angle in ``[0, pi]``) of rotation matrices."""
    R = np.asarray(R, dtype=np.float64)
    return _from_matrices(R).as_rotvec().reshape(R.shape[:-2] + (3,))


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation ``R`` (3x3) with ``R a / |a| = b / |b|`` for 3-vectors ``a, b``
    (opposite vectors: a half turn about an axis orthogonal to ``a``)."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    rot, _ = Rotation.align_vectors(b[None], a[None])  # one pair: the smallest rotation
    return rot.as_matrix()


def yaw_of(R: np.ndarray) -> np.ndarray:
    """Heading (rad) of rotations ``(..., 3, 3)``: the angle of the body x axis in the xy plane.

    Hand-written: scipy's ``as_euler("ZYX")`` yaw equals it except at pitch +-90 degrees,
    where scipy warns and sets the yaw to zero; this one is the x axis' heading always."""
    R = np.asarray(R, dtype=np.float64)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def rot_z(yaw: np.ndarray) -> np.ndarray:
    """Rotations ``(..., 3, 3)`` about z by ``yaw`` radians.

    Hand-written closed form (``cos``, ``sin``), kept bit for bit for the reason
    ``quat_to_matrix`` gives (scipy's ``Rotation.from_euler("z", yaw)`` agrees to one ulp)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s, o, i = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack(
        [np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2
    )


# --- SE(3) -----------------------------------------------------------------------------------


def make_transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """4x4 transforms ``(..., 4, 4)`` from rotations ``(..., 3, 3)`` and translations.

    Hand-written, like ``invert_transform`` and ``apply_transform``: plain algebra on the 4x4
    arrays, which keeps the given matrices as they are (scipy's ``RigidTransform`` would
    re-orthonormalise each rotation first)."""
    R, p = np.asarray(R, dtype=np.float64), np.asarray(p, dtype=np.float64)
    T = np.zeros(np.broadcast_shapes(R.shape[:-2], p.shape[:-1]) + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def transform_from_quat(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """4x4 transforms from quaternions ``(w, x, y, z)`` and translations."""
    return make_transform(quat_to_matrix(q), p)


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)`` (``R^T``, ``-R^T p``; see ``make_transform``)."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` mapped by one transform ``T`` (4x4) (see ``make_transform``)."""
    return points @ T[:3, :3].T + T[:3, 3]


def _rigid(T: np.ndarray) -> RigidTransform:
    return RigidTransform.from_matrix(np.asarray(T, dtype=np.float64).reshape(-1, 4, 4))


def _twist(exp_coords: np.ndarray) -> np.ndarray:
    """``(rho, omega)`` twists of scipy's exponential coordinates ``(omega, rho)`` (and back)."""
    return np.concatenate([exp_coords[..., 3:], exp_coords[..., :3]], axis=-1)


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist coordinates ``(..., 6)`` = ``(rho, omega)`` of transforms (inverse of ``se3_exp``)."""
    T = np.asarray(T, dtype=np.float64)
    return _twist(_rigid(T).as_exp_coords()).reshape(T.shape[:-2] + (6,))


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Transforms ``(..., 4, 4)`` of twists ``(..., 6)`` = ``(rho, omega)``: the screw motion
    (scipy's ``RigidTransform`` exponential map, whose coordinates are ``(omega, rho)``)."""
    xi = np.asarray(xi, dtype=np.float64)
    T = RigidTransform.from_exp_coords(_twist(xi.reshape(-1, 6))).as_matrix()
    return T.reshape(xi.shape[:-1] + (4, 4))


def interpolate_poses(times: np.ndarray, poses: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Poses at ``query`` times, interpolated on SE(3) between the two bracketing samples.

    ``times`` (K,) strictly increasing, ``poses`` (K, 4, 4), ``query`` (M,) inside
    ``[times[0], times[-1]]`` (values outside are clamped to the end poses). Between samples
    ``a`` and ``b`` the pose is ``T_a exp(s log(T_a^-1 T_b))`` with ``s`` the time fraction
    (constant body twist: the screw motion, whose rotation is the slerp of the two).
    """
    times = np.asarray(times, dtype=np.float64)
    query = np.clip(np.asarray(query, dtype=np.float64), times[0], times[-1])
    if len(times) == 1:
        return np.repeat(poses[:1], len(query), axis=0)
    i = np.clip(np.searchsorted(times, query, side="right") - 1, 0, len(times) - 2)
    s = (query - times[i]) / (times[i + 1] - times[i])
    poses = np.asarray(poses, dtype=np.float64)
    rel = se3_log(invert_transform(poses[:-1]) @ poses[1:])  # log(T_a^-1 T_b) per interval
    # a sample's own time gives its pose exactly: exp(0) is the identity matrix
    return poses[i] @ se3_exp(s[:, None] * rel[i])


def yaw_rate(q: np.ndarray, dt: float) -> np.ndarray:
    """Yaw rate (rad/s) of the angular velocity labels: quaternions ``(N, 4)`` ``(w, x, y, z)``
    of the rotation over one step of ``dt`` s (``velocity_labels``), about the base z axis."""
    q = np.asarray(q, dtype=np.float64)
    return 2.0 * np.arctan2(q[:, 3], q[:, 0]) / dt


def velocity_labels(poses: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The dataset's velocity labels from base poses ``(N, 4, 4)`` on a uniform grid of step ``dt``.

    For frame ``t >= 1``: linear ``R(t-dt)^T (p(t) - p(t-dt)) / dt`` (m/s, base frame at
    ``t - dt``) and angular = quaternion of ``R(t-dt)^T R(t)``. Returns ``(N, 3)`` and ``(N, 4)``;
    frame 0 has no predecessor and gets zero velocity and the identity rotation (mark it
    unavailable).
    """
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    lin = np.zeros((n, 3))
    ang = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    if n > 1:
        Rp = poses[:-1, :3, :3]
        dp = poses[1:, :3, 3] - poses[:-1, :3, 3]
        lin[1:] = np.einsum("nji,nj->ni", Rp, dp) / dt
        ang[1:] = matrix_to_quat(np.swapaxes(Rp, -1, -2) @ poses[1:, :3, :3])
    return lin, ang
