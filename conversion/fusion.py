"""Lidar-inertial smoothing of the odometry trajectory (the label trajectory).

Scan-to-map registration on forest ground is precise to a centimetre or two per scan (range
noise; smooth pitching ground, kiss-icp issue 151), which is 0.1-0.2 m/s of noise in a
velocity over 0.1 s. The IMU measures the fast part of the motion well and the lidar the slow
part, so the two are fused after the fact, at the scan rate (times in s; map frame
gravity-aligned, z up; base-frame IMU data):

1. ``fuse_attitude``: gyro bias = median disagreement between the gyro and the lidar rotation
   over the scan intervals; each scan's attitude is the previous one times the bias-corrected
   integrated gyro, pulled toward the lidar attitude with time constant ``tau`` (a
   complementary filter): relative rotations over 0.1 s come from the gyro, drift is held by
   the lidar ("IMU-aided attitude").
2. ``smooth_positions_imu``: a Kalman filter and Rauch-Tung-Striebel smoother, state
   ``(p, v, b)`` per map axis (position, velocity, accelerometer bias), driven by the IMU
   acceleration ``R(t) f(t) - g`` integrated over each scan interval and corrected by the
   lidar positions. A lidar position whose innovation exceeds ``gate`` sigmas is rejected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forestdata.geometry import invert_transform, so3_exp, so3_log

GRAVITY = np.array([0.0, 0.0, 9.81])
START_SIGMA_M = 100.0  # m: the position prior of a run that starts without a lidar position


def _cumulative(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Trapezoid cumulative integral of samples ``y`` (K, D) at times ``t`` (K,)."""
    inc = 0.5 * (y[1:] + y[:-1]) * np.diff(t)[:, None]
    return np.concatenate([np.zeros((1, y.shape[1])), np.cumsum(inc, axis=0)])


def interp_rows(tq: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Each column of samples ``y`` (K, D) at times ``t`` linearly interpolated at ``tq``."""
    return np.stack([np.interp(tq, t, y[:, i]) for i in range(y.shape[1])], axis=1)


def integrated_gyro(times: np.ndarray, imu_t: np.ndarray, gyro: np.ndarray) -> np.ndarray:
    """The gyro ``(M, 3)`` (rad/s) integrated from ``imu_t[0]`` to each of ``times`` (s):
    ``(N, 3)`` rad, trapezoid, linear between samples, constant outside them."""
    return interp_rows(times, imu_t, _cumulative(imu_t, gyro))


def interval_gyro(stamps: np.ndarray, imu_t: np.ndarray, gyro: np.ndarray) -> np.ndarray:
    """Integrated gyro (rotation vector, rad) over each scan interval ``(K-1, 3)``."""
    G = interp_rows(stamps, imu_t, _cumulative(imu_t, gyro))
    return np.diff(G, axis=0)


def fuse_attitude(stamps, poses, imu_t, gyro, tau: float = 1.0):
    """Fused base attitudes at the scan stamps ``(K, 3, 3)`` and the gyro bias (rad/s).

    ``poses`` (K, 4, 4) lidar-odometry base poses in the map frame; ``gyro`` (M, 3) base frame.
    """
    dt = np.diff(stamps)
    rel = invert_transform(poses[:-1]) @ poses[1:]
    rv_lidar = so3_log(rel[:, :3, :3])
    rv_gyro = interval_gyro(stamps, imu_t, gyro)
    covered = (stamps[1:] <= imu_t[-1]) & (stamps[:-1] >= imu_t[0])
    bias = (
        np.median((rv_gyro - rv_lidar)[covered] / dt[covered, None], axis=0)
        if covered.sum() >= 5
        else np.zeros(3)
    )
    R = np.empty((len(stamps), 3, 3))
    R[0] = poses[0, :3, :3]
    for k in range(1, len(stamps)):
        step = rv_gyro[k - 1] - bias * dt[k - 1] if covered[k - 1] else rv_lidar[k - 1]
        Rk = R[k - 1] @ so3_exp(step)
        err = so3_log(Rk.T @ poses[k, :3, :3])
        R[k] = Rk @ so3_exp(min(1.0, dt[k - 1] / tau) * err)
    return R, bias


def smooth_positions_imu(
    stamps: np.ndarray,
    positions: np.ndarray,
    imu_t: np.ndarray,
    acc_base: np.ndarray,
    R_scans: np.ndarray,
    sigma_lidar: float = 0.02,
    sigma_acc: float = 0.3,
    sigma_bias: float = 0.02,
    gate: float = 6.0,
    still: np.ndarray | None = None,
    sigma_still: float = 0.005,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RTS-smoothed positions (K, 3) and velocities (K, 3) at the scan stamps, and the mask of
    scans whose lidar position the innovation gate rejected.

    ``acc_base`` (M, 3) specific force in base (m/s^2) at ``imu_t``; ``R_scans`` (K, 3, 3)
    the base attitude at the stamps (``fuse_attitude``), interpolated per IMU sample on
    the rotation vector between scans. Noise: ``sigma_lidar`` m per scan, ``sigma_acc``
    m/s^2 white acceleration (per sqrt(Hz) over the interval), ``sigma_bias`` bias walk.
    ``still`` (K,) bool, optional: zero-velocity updates, ``still[k]`` marks the interval
    ``(stamps[k-1], stamps[k]]`` as a standstill (``labels.stationary_scans``), over which
    the model has no acceleration noise and after whose lidar update comes a measurement
    "velocity 0 on each map axis" of std ``sigma_still`` m/s: a feature-poor scan match that
    wanders while the robot stands does not become motion (its positions are averaged).
    ``None``: no such update (the output is what it was without the argument).
    """
    dp, dv = _imu_increments(stamps, imu_t, acc_base, R_scans)
    noise = _Noise(sigma_lidar, sigma_acc, sigma_bias, gate, sigma_still)
    filtered = _filter(stamps, positions, dp, dv, noise, still)
    xs = _rts_smooth(filtered)
    return xs[:, :, 0], xs[:, :, 1], filtered.rejected


@dataclass
class _Noise:
    """The smoother's noise model (see ``smooth_positions_imu``)."""

    sigma_lidar: float  # m, per lidar position
    sigma_acc: float  # m/s^2 per sqrt(Hz), white acceleration
    sigma_bias: float  # m/s^2 per sqrt(s), accelerometer bias walk
    gate: float  # sigmas: a larger innovation rejects the lidar position
    sigma_still: float  # m/s, std of a zero-velocity update


@dataclass
class _Filtered:
    """The forward Kalman pass, per scan and map axis; state ``(p m, v m/s, b m/s^2)``."""

    x: np.ndarray  # (K, 3 axes, 3) filtered state
    P: np.ndarray  # (K, 3 axes, 3, 3) its covariance
    xp: np.ndarray  # (K, 3, 3) predicted state (before the lidar update)
    Pp: np.ndarray  # (K, 3, 3, 3) its covariance
    Fs: np.ndarray  # (K, 3, 3) transition into each scan from the one before
    rejected: np.ndarray  # (K,) bool, lidar position left out (gate, non-finite, before start)


def _imu_increments(stamps, imu_t, acc_base, R_scans) -> tuple[np.ndarray, np.ndarray]:
    """``(dp, dv)`` (K-1, 3) per scan interval, map frame: the position (m) and velocity
    (m/s) change of the IMU acceleration ``R(t) f(t) - g`` integrated over the interval from
    zero velocity at its start (trapezoid over the IMU samples inside the span and the
    stamps; ``R(t)`` on the rotation vector between the scans' attitudes)."""
    k = len(stamps)
    # IMU samples inside the span, plus the stamps themselves
    sel = (imu_t > stamps[0]) & (imu_t < stamps[-1])
    t = np.unique(np.concatenate([stamps, imu_t[sel]]))
    f = interp_rows(t, imu_t, acc_base)
    j = np.clip(np.searchsorted(stamps, t, side="right") - 1, 0, k - 2)
    s = (t - stamps[j]) / (stamps[j + 1] - stamps[j])
    rv = so3_log(np.swapaxes(R_scans[:-1], 1, 2) @ R_scans[1:])  # per interval
    Rt = R_scans[j] @ so3_exp(s[:, None] * rv[j])
    a_map = np.einsum("nij,nj->ni", Rt, f) - GRAVITY
    V = _cumulative(t, a_map)  # velocity change since stamps[0]
    D = _cumulative(t, V)  # position change with zero initial velocity
    Vs, Ds = interp_rows(stamps, t, V), interp_rows(stamps, t, D)
    dv = np.diff(Vs, axis=0)
    dp = np.diff(Ds, axis=0) - Vs[:-1] * np.diff(stamps)[:, None]
    return dp, dv


def _transition(dt: float, noise: _Noise, still: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(F, Q)`` of one scan interval of ``dt`` s, state ``(p, v, b)`` of one axis; standing
    still: no acceleration noise over the interval."""
    F = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    q = noise.sigma_acc**2 * dt
    Q = np.array(
        [
            [q * dt * dt / 3, q * dt / 2, 0.0],
            [q * dt / 2, q, 0.0],
            [0.0, 0.0, noise.sigma_bias**2 * dt],
        ]
    )
    if still:
        Q[:2, :2] = 0.0
    return F, Q


def _filter(stamps, positions, dp, dv, noise: _Noise, still) -> _Filtered:
    """The forward pass: predict each scan from the previous one with the IMU increments,
    then update with its lidar position (m, map frame) unless the gate rejects it, then a
    zero-velocity update where ``still``."""
    k = len(stamps)
    dt_all = np.diff(stamps)
    x = np.zeros((k, 3, 3))  # [scan, axis, (p, v, b)]
    P = np.zeros((k, 3, 3, 3))
    xp, Pp = np.zeros_like(x), np.zeros_like(P)
    Fs = np.zeros((k, 3, 3))
    # the start: the first finite lidar position (the scans before it, NaN, have none); from a
    # later scan, with a position prior wide enough (START_SIGMA_M) for the first update to
    # take it over, the IMU carrying the state back to the earlier scans in the RTS pass
    usable = np.flatnonzero(np.isfinite(positions).all(axis=1))
    if len(usable) == 0:
        raise ValueError(f"smooth_positions_imu: no finite lidar position in {k} scans")
    x[0, :, 0] = positions[usable[0]]
    sigma_p0 = noise.sigma_lidar if usable[0] == 0 else START_SIGMA_M
    P[0] = np.diag([sigma_p0**2, 0.5**2, 0.3**2])
    rejected = np.zeros(k, dtype=bool)
    rejected[: usable[0]] = True
    for i in range(1, k):
        is_still = still is not None and bool(still[i])
        F, Q = _transition(dt_all[i - 1], noise, is_still)
        Fs[i] = F
        xp[i] = x[i - 1] @ F.T + np.stack([dp[i - 1], dv[i - 1], np.zeros(3)], axis=1)
        Pp[i] = F @ P[i - 1] @ F.T + Q
        S = Pp[i][:, 0, 0] + noise.sigma_lidar**2
        innov = positions[i] - xp[i][:, 0]
        if not np.isfinite(innov).all() or np.any(np.abs(innov) > noise.gate * np.sqrt(S)):
            rejected[i] = True
            x[i], P[i] = xp[i], Pp[i]
        else:
            K = Pp[i][:, :, 0] / S[:, None]  # (axis, state)
            x[i] = xp[i] + K * innov[:, None]
            P[i] = Pp[i] - K[:, :, None] * Pp[i][:, None, 0, :]
        if is_still:  # zero-velocity update: v = 0 m/s, std sigma_still
            S_v = P[i][:, 1, 1] + noise.sigma_still**2
            K_v = P[i][:, :, 1] / S_v[:, None]  # (axis, state)
            x[i] = x[i] - K_v * x[i][:, 1:2]
            P[i] = P[i] - K_v[:, :, None] * P[i][:, None, 1, :]
    return _Filtered(x, P, xp, Pp, Fs, rejected)


def _rts_smooth(f: _Filtered) -> np.ndarray:
    """The Rauch-Tung-Striebel backward pass: the smoothed states ``(K, 3 axes, 3)``."""
    xs = f.x.copy()
    Ps = f.P.copy()
    for i in range(len(xs) - 2, -1, -1):
        C = f.P[i] @ f.Fs[i + 1].T @ np.linalg.inv(f.Pp[i + 1])
        xs[i] = f.x[i] + np.einsum("aij,aj->ai", C, xs[i + 1] - f.xp[i + 1])
        Ps[i] = f.P[i] + C @ (Ps[i + 1] - f.Pp[i + 1]) @ np.swapaxes(C, 1, 2)
    return xs
