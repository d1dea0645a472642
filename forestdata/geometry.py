"""Rotations and rigid transforms: small, pure, vectorised numpy functions.

Conventions (as in ``forestdata.schema``):

- Quaternions are ``(w, x, y, z)``, unit norm; functions that return one return it with ``w >= 0``.
- A rotation matrix ``R_ab`` maps vectors in frame ``b`` to frame ``a`` (``v_a = R_ab v_b``);
  a 4x4 transform ``T_ab`` maps points in ``b`` to ``a`` and is also the pose of ``b`` in ``a``.
- Arrays carry leading batch axes: a quaternion array has shape ``(..., 4)``, a rotation matrix
  array ``(..., 3, 3)``, a transform array ``(..., 4, 4)``.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


# --- quaternions ------------------------------------------------------------------------------


def quat_canonical(q: np.ndarray) -> np.ndarray:
    """Normalise quaternions ``(..., 4)`` to unit norm and ``w >= 0``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)
    return np.where(q[..., :1] < 0, -q, q)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions ``(..., 4)`` (the rotation ``R(a) R(b)``)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse rotation for unit quaternions)."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_from_yaw(yaw: np.ndarray) -> np.ndarray:
    """Quaternions ``(..., 4)`` of rotations about z by ``yaw`` radians (``w >= 0``)."""
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    o = np.zeros_like(half)
    q = np.stack([np.cos(half), o, o, np.sin(half)], axis=-1)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (normalised first)."""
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
    """Quaternions ``(..., 4)`` (``w >= 0``) of rotation matrices ``(..., 3, 3)``.

    Shepperd's method: picks the numerically largest of ``w, x, y, z`` per matrix.
    """
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(diag, axis=1)
    q = np.empty((m.shape[0], 4))
    for i in range(4):
        s = k == i
        if not s.any():
            continue
        r = m[s]
        if i == 0:
            t = np.sqrt(np.maximum(1.0 + tr[s], _EPS)) * 2
            q[s] = np.stack(
                [
                    0.25 * t,
                    (r[:, 2, 1] - r[:, 1, 2]) / t,
                    (r[:, 0, 2] - r[:, 2, 0]) / t,
                    (r[:, 1, 0] - r[:, 0, 1]) / t,
                ],
                1,
            )
        elif i == 1:
            t = np.sqrt(np.maximum(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2], _EPS)) * 2
            q[s] = np.stack(
                [
                    (r[:, 2, 1] - r[:, 1, 2]) / t,
                    0.25 * t,
                    (r[:, 0, 1] + r[:, 1, 0]) / t,
                    (r[:, 0, 2] + r[:, 2, 0]) / t,
                ],
                1,
            )
        elif i == 2:
            t = np.sqrt(np.maximum(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2], _EPS)) * 2
            q[s] = np.stack(
                [
                    (r[:, 0, 2] - r[:, 2, 0]) / t,
                    (r[:, 0, 1] + r[:, 1, 0]) / t,
                    0.25 * t,
                    (r[:, 1, 2] + r[:, 2, 1]) / t,
                ],
                1,
            )
        else:
            t = np.sqrt(np.maximum(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1], _EPS)) * 2
            q[s] = np.stack(
                [
                    (r[:, 1, 0] - r[:, 0, 1]) / t,
                    (r[:, 0, 2] + r[:, 2, 0]) / t,
                    (r[:, 1, 2] + r[:, 2, 1]) / t,
                    0.25 * t,
                ],
                1,
            )
    return quat_canonical(q).reshape(R.shape[:-2] + (4,))


def quat_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, in ``[0, pi]``, of quaternions ``(..., 4)``."""
    q = quat_canonical(q)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), q[..., 0])


# --- SO(3) -----------------------------------------------------------------------------------


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices ``(..., 3, 3)`` of vectors ``(..., 3)``: ``hat(a) b = a x b``."""
    v = np.asarray(v, dtype=np.float64)
    x, y, z = np.moveaxis(v, -1, 0)
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2
    )


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors ``w`` (axis * angle, radians), Rodrigues' formula."""
    w = np.asarray(w, dtype=np.float64)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = hat(w)
    small = th < 1e-8
    a = np.where(small, 1.0 - th**2 / 6, np.sin(th) / np.where(small, 1.0, th))
    b = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(th)) / np.where(small, 1.0, th**2))
    return np.eye(3) + a * K + b * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (axis * angle, angle in ``[0, pi]``) of rotation matrices."""
    q = matrix_to_quat(R)
    n = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(n, q[..., :1])
    scale = np.where(n < 1e-12, 2.0, angle / np.maximum(n, 1e-12))
    return q[..., 1:] * scale


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation ``R`` (3x3) with ``R a / |a| = b / |b|`` for 3-vectors ``a, b``."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # opposite vectors: rotate pi about any axis orthogonal to a
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        return so3_exp(np.pi * perp / np.linalg.norm(perp))
    return so3_exp(axis / s * np.arctan2(s, c))


def yaw_of(R: np.ndarray) -> np.ndarray:
    """Heading (rad) of rotations ``(..., 3, 3)``: the angle of the body x axis in the xy plane."""
    R = np.asarray(R, dtype=np.float64)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def rot_z(yaw: np.ndarray) -> np.ndarray:
    """Rotations ``(..., 3, 3)`` about z by ``yaw`` radians."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s, o, i = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack(
        [np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2
    )


# --- SE(3) -----------------------------------------------------------------------------------


def make_transform(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """4x4 transforms ``(..., 4, 4)`` from rotations ``(..., 3, 3)`` and translations."""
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
    """Inverse of rigid transforms ``(..., 4, 4)``."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` mapped by one transform ``T`` (4x4)."""
    return points @ T[:3, :3].T + T[:3, 3]


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist coordinates ``(..., 6)`` = ``(rho, omega)`` of transforms (inverse of ``se3_exp``)."""
    T = np.asarray(T, dtype=np.float64)
    w = so3_log(T[..., :3, :3])
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = hat(w)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    # V^-1 = I - K/2 + (1/th^2) (1 - th sin th / (2 (1 - cos th))) K^2
    c = np.where(
        small, 1.0 / 12.0, (1.0 - ths * np.sin(ths) / (2.0 * (1.0 - np.cos(ths)))) / ths**2
    )
    Vinv = np.eye(3) - 0.5 * K + c * (K @ K)
    rho = (Vinv @ T[..., :3, 3:4])[..., 0]
    return np.concatenate([rho, w], axis=-1)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Transforms ``(..., 4, 4)`` of twists ``(..., 6)`` = ``(rho, omega)``."""
    xi = np.asarray(xi, dtype=np.float64)
    rho, w = xi[..., :3], xi[..., 3:]
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = hat(w)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    b = np.where(small, 0.5, (1 - np.cos(ths)) / ths**2)
    c = np.where(small, 1.0 / 6.0, (ths - np.sin(ths)) / ths**3)
    V = np.eye(3) + b * K + c * (K @ K)
    return make_transform(so3_exp(w), (V @ rho[..., None])[..., 0])


def interpolate_poses(times: np.ndarray, poses: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Poses at ``query`` times, interpolated on SE(3) between the two bracketing samples.

    ``times`` (K,) strictly increasing, ``poses`` (K, 4, 4), ``query`` (M,) inside
    ``[times[0], times[-1]]`` (values outside are clamped to the end poses). Between samples
    ``a`` and ``b`` the pose is ``T_a exp(s log(T_a^-1 T_b))`` with ``s`` the time fraction
    (constant body twist: the screw motion).
    """
    times = np.asarray(times, dtype=np.float64)
    query = np.clip(np.asarray(query, dtype=np.float64), times[0], times[-1])
    if len(times) == 1:
        return np.repeat(poses[:1], len(query), axis=0)
    i = np.clip(np.searchsorted(times, query, side="right") - 1, 0, len(times) - 2)
    s = (query - times[i]) / (times[i + 1] - times[i])
    rel = invert_transform(poses[i]) @ poses[i + 1]
    return poses[i] @ se3_exp(s[:, None] * se3_log(rel))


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
