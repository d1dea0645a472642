"""Geometry helpers against closed forms."""

import numpy as np
import pytest

from forestdata import geometry as g


def _random_rotations(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return g.quat_to_matrix(rng.normal(size=(n, 4)))


def test_quaternion_matrix_round_trip_and_canonical_sign():
    R = _random_rotations(200)
    q = g.matrix_to_quat(R)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(q), R, atol=1e-10)
    # near-pi rotations (the w ~ 0 branch of Shepperd's method)
    Rpi = g.so3_exp(np.array([[np.pi - 1e-9, 0, 0], [0, 0, np.pi]]))
    np.testing.assert_allclose(g.quat_to_matrix(g.matrix_to_quat(Rpi)), Rpi, atol=1e-8)


def test_rotation_about_z_closed_form():
    yaw = 0.7
    q = g.matrix_to_quat(g.rot_z(yaw))
    np.testing.assert_allclose(q, [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], atol=1e-12)
    assert g.yaw_of(g.rot_z(yaw)) == pytest.approx(yaw)
    assert g.quat_angle(q) == pytest.approx(yaw)


def test_quat_from_yaw_is_the_rotation_about_z_with_w_nonnegative():
    yaw = np.array([-3.5, -np.pi / 2, 0.0, 0.3, 2.0, 4.0])
    q = g.quat_from_yaw(yaw)
    np.testing.assert_allclose(q, g.matrix_to_quat(g.rot_z(yaw)), atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(q[3], [np.cos(0.15), 0, 0, np.sin(0.15)], atol=1e-15)


def test_quat_mul_matches_matrix_product():
    R1, R2 = _random_rotations(50, 1), _random_rotations(50, 2)
    q = g.quat_mul(g.matrix_to_quat(R1), g.matrix_to_quat(R2))
    np.testing.assert_allclose(g.quat_to_matrix(q), R1 @ R2, atol=1e-10)
    np.testing.assert_allclose(
        g.quat_to_matrix(g.quat_conj(g.matrix_to_quat(R1))), np.swapaxes(R1, 1, 2), atol=1e-10
    )


def test_so3_exp_log_round_trip():
    rng = np.random.default_rng(3)
    w = rng.normal(size=(100, 3))
    w *= (rng.uniform(0, 3.0, size=100) / np.linalg.norm(w, axis=1))[:, None]
    np.testing.assert_allclose(g.so3_log(g.so3_exp(w)), w, atol=1e-9)
    np.testing.assert_allclose(g.so3_exp(np.zeros(3)), np.eye(3))


def test_se3_exp_log_round_trip_and_screw_closed_form():
    rng = np.random.default_rng(4)
    xi = rng.normal(size=(50, 6)) * 0.8
    np.testing.assert_allclose(g.se3_log(g.se3_exp(xi)), xi, atol=1e-8)
    # a unit-speed forward motion while turning at rate w for time 1: an arc of radius 1/w
    w = 0.5
    T = g.se3_exp(np.array([1.0, 0, 0, 0, 0, w]))
    np.testing.assert_allclose(T[:3, 3], [np.sin(w) / w, (1 - np.cos(w)) / w, 0], atol=1e-12)


def test_rotation_between_aligns_vectors():
    a, b = np.array([0.1, -0.2, 9.7]), np.array([0.0, 0.0, 1.0])
    R = g.rotation_between(a, b)
    np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b, atol=1e-12)
    # no yaw introduced: R's axis is horizontal
    assert abs(g.so3_log(R)[2]) < 1e-12
    np.testing.assert_allclose(g.rotation_between(b, -b) @ b, -b, atol=1e-12)


def test_transform_inverse():
    T = g.make_transform(_random_rotations(5, 5), np.arange(15.0).reshape(5, 3))
    np.testing.assert_allclose(g.invert_transform(T) @ T, np.tile(np.eye(4), (5, 1, 1)), atol=1e-12)


def test_interpolate_poses_on_an_arc():
    """Constant twist: the interpolation reproduces the exact circular motion."""
    v, w = 1.2, 0.4
    times = np.array([0.0, 1.0, 2.0])
    poses = g.se3_exp(times[:, None] * np.array([v, 0, 0, 0, 0, w]))
    q = np.array([0.25, 1.5, 2.0, 3.0])  # last one is clamped to the end
    out = g.interpolate_poses(times, poses, q)
    expect = g.se3_exp(np.minimum(q, 2.0)[:, None] * np.array([v, 0, 0, 0, 0, w]))
    np.testing.assert_allclose(out, expect, atol=1e-10)


def test_velocity_labels_closed_form():
    """Circular motion at forward speed v and yaw rate w, sampled at dt."""
    v, w, dt, n = 0.8, 0.3, 0.1, 20
    t = np.arange(n) * dt
    poses = g.se3_exp(t[:, None] * np.array([v, 0, 0, 0, 0, w]))
    lin, ang = g.velocity_labels(poses, dt)
    chord = 2 * v / w * np.sin(w * dt / 2) / dt
    np.testing.assert_allclose(lin[1:, 0], chord * np.cos(w * dt / 2), atol=1e-10)
    np.testing.assert_allclose(lin[1:, 1], chord * np.sin(w * dt / 2), atol=1e-10)
    np.testing.assert_allclose(lin[1:, 2], 0, atol=1e-12)
    np.testing.assert_allclose(
        ang[1:], np.tile([np.cos(w * dt / 2), 0, 0, np.sin(w * dt / 2)], (n - 1, 1)), atol=1e-10
    )
    np.testing.assert_allclose(ang[0], [1, 0, 0, 0])
    np.testing.assert_allclose(lin[0], 0)


def test_velocity_labels_lever_arm():
    """A point offset from the rotation centre moves while the centre stays: v = w x r."""
    w, dt, r = 1.0, 0.01, np.array([0.5, 0.0, 0.0])
    t = np.arange(3) * dt
    centre = g.se3_exp(t[:, None] * np.array([0, 0, 0, 0, 0, w]))
    offset = g.make_transform(np.eye(3), r)
    lin, _ = g.velocity_labels(centre @ offset, dt)
    np.testing.assert_allclose(lin[1:, 1], w * r[0], rtol=1e-3)
