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

from collections import deque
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
    bias = gyro_bias(rv_gyro, rv_lidar, dt, covered)
    R = np.empty((len(stamps), 3, 3))
    R[0] = poses[0, :3, :3]
    for k in range(1, len(stamps)):
        step = rv_gyro[k - 1] - bias * dt[k - 1] if covered[k - 1] else rv_lidar[k - 1]
        R[k] = attitude_step(R[k - 1], step, poses[k, :3, :3], dt[k - 1], tau)
    return R, bias


def attitude_step(
    R_prev: np.ndarray, step: np.ndarray, R_lidar: np.ndarray, dt: float, tau: float
) -> np.ndarray:
    """One scan of the complementary filter of ``fuse_attitude``: the previous fused attitude
    ``R_prev`` (3x3, map frame) turned by ``step`` (rad, base frame: the bias-corrected
    integrated gyro, else the lidar's rotation), pulled toward the lidar attitude ``R_lidar``
    by ``min(1, dt / tau)`` of the difference (``dt`` s since the previous scan)."""
    Rk = R_prev @ so3_exp(step)
    err = so3_log(Rk.T @ R_lidar)
    return Rk @ so3_exp(min(1.0, dt / tau) * err)


def gyro_bias(rv_gyro: np.ndarray, rv_lidar: np.ndarray, dt: np.ndarray, covered) -> np.ndarray:
    """The gyro bias (rad/s, base frame) of ``fuse_attitude``: the median over the scan
    intervals the IMU covers of (integrated gyro - lidar rotation) / interval (``(K-1, 3)``
    rad, ``(K-1,)`` s); zero with fewer than 5 such intervals."""
    if covered.sum() < 5:
        return np.zeros(3)
    return np.median((rv_gyro - rv_lidar)[covered] / dt[covered, None], axis=0)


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
    noise = Noise(sigma_lidar, sigma_acc, sigma_bias, gate, sigma_still)
    filtered = _filter(stamps, positions, dp, dv, noise, still)
    xs = _rts_smooth(filtered)
    return xs[:, :, 0], xs[:, :, 1], filtered.rejected


@dataclass
class Noise:
    """The smoother's noise model (see ``smooth_positions_imu``)."""

    sigma_lidar: float  # m, per lidar position
    sigma_acc: float  # m/s^2 per sqrt(Hz), white acceleration
    sigma_bias: float  # m/s^2 per sqrt(s), accelerometer bias walk
    gate: float  # sigmas: a larger innovation rejects the lidar position
    sigma_still: float  # m/s, std of a zero-velocity update

    @classmethod
    def of(cls, labels) -> Noise:
        """The noise model of a profile's ``labels`` settings (``profile.LabelsConfig``)."""
        return cls(
            labels.sigma_lidar, labels.sigma_acc, labels.sigma_bias, labels.gate, labels.sigma_still
        )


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


def _transition(dt: float, noise: Noise, still: bool) -> tuple[np.ndarray, np.ndarray]:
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


def _filter(stamps, positions, dp, dv, noise: Noise, still) -> _Filtered:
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
    sigma_p0 = noise.sigma_lidar if usable[0] == 0 else START_SIGMA_M
    x[0], P[0] = filter_start(positions[usable[0]], noise, sigma_p0)
    rejected = np.zeros(k, dtype=bool)
    rejected[: usable[0]] = True
    for i in range(1, k):
        is_still = still is not None and bool(still[i])
        step = filter_step(
            x[i - 1], P[i - 1], dp[i - 1], dv[i - 1], dt_all[i - 1], positions[i], noise, is_still
        )
        xp[i], Pp[i], x[i], P[i], Fs[i], rejected[i] = step
    return _Filtered(x, P, xp, Pp, Fs, rejected)


def filter_start(position: np.ndarray, noise: Noise, sigma_p0: float | None = None):
    """The forward filter's state ``(x (3 axes, 3), P (3, 3, 3))`` at its first scan: at the
    lidar ``position`` (m, map frame), velocity 0 +- 0.5 m/s, bias 0 +- 0.3 m/s^2; position
    std ``sigma_p0`` m (default ``noise.sigma_lidar``)."""
    x = np.zeros((3, 3))
    x[:, 0] = position
    sigma = noise.sigma_lidar if sigma_p0 is None else sigma_p0
    return x, np.broadcast_to(np.diag([sigma**2, 0.5**2, 0.3**2]), (3, 3, 3)).copy()


def filter_step(x, P, dp, dv, dt: float, position, noise: Noise, still: bool):
    """One scan of the forward Kalman filter (``smooth_positions_imu``), per map axis with
    state ``(p m, v m/s, b m/s^2)``: predict from the previous scan's ``x`` (3, 3), ``P``
    (3, 3, 3) with the IMU increments ``dp`` (3,) m and ``dv`` (3,) m/s over the ``dt`` s
    interval, update with the lidar ``position`` (3,) m unless non-finite or gated, then the
    zero-velocity update where ``still``. Returns ``(xp, Pp, x, P, F, rejected)``."""
    F, Q = _transition(dt, noise, still)
    xp = x @ F.T + np.stack([dp, dv, np.zeros(3)], axis=1)
    Pp = F @ P @ F.T + Q
    S = Pp[:, 0, 0] + noise.sigma_lidar**2
    innov = position - xp[:, 0]
    gated = bool(np.any(np.abs(innov) > noise.gate * np.sqrt(S)))
    rejected = not np.isfinite(innov).all() or gated
    if rejected:
        x, P = xp, Pp
    else:
        K = Pp[:, :, 0] / S[:, None]  # (axis, state)
        x = xp + K * innov[:, None]
        P = Pp - K[:, :, None] * Pp[:, None, 0, :]
    if still:  # zero-velocity update: v = 0 m/s, std sigma_still
        S_v = P[:, 1, 1] + noise.sigma_still**2
        K_v = P[:, :, 1] / S_v[:, None]  # (axis, state)
        x = x - K_v * x[:, 1:2]
        P = P - K_v[:, :, None] * P[:, None, 1, :]
    return xp, Pp, x, P, F, rejected


def _rts_smooth(f: _Filtered) -> np.ndarray:
    """The Rauch-Tung-Striebel backward pass: the smoothed states ``(K, 3 axes, 3)``."""
    xs = f.x.copy()
    Ps = f.P.copy()
    for i in range(len(xs) - 2, -1, -1):
        C = f.P[i] @ f.Fs[i + 1].T @ np.linalg.inv(f.Pp[i + 1])
        xs[i] = f.x[i] + np.einsum("aij,aj->ai", C, xs[i + 1] - f.xp[i + 1])
        Ps[i] = f.P[i] + C @ (Ps[i + 1] - f.Pp[i + 1]) @ np.swapaxes(C, 1, 2)
    return xs


#: scan intervals (5 min at 10 Hz) over which the forward filter takes the gyro bias's median
BIAS_INTERVALS = 3000


class ForwardFusion:
    """The causal half of the lidar-IMU fusion, one scan at a time: the attitude filter of
    ``fuse_attitude`` (its gyro bias the median over the scan intervals so far, at most
    ``BIAS_INTERVALS``, not over the whole run) and the forward Kalman filter of
    ``smooth_positions_imu`` (``filter_step``), without the Rauch-Tung-Striebel backward
    pass and without zero-velocity updates (their standstill detection,
    ``labels.stationary_scans``, looks ahead). With ``lever_arm`` (3,)
    m the filter runs on the IMU's mounting point, as ``labels.label_trajectory`` does.

    ``update`` takes each registered scan's ``T_map_base`` (4x4) at its stamp (s) and the
    IMU samples (base frame) up to at least the previous stamp; ``reset`` starts a new run
    (a new pose segment, a lidar gap)."""

    def __init__(self, noise: Noise, tau: float, lever_arm: np.ndarray | None = None) -> None:
        self.noise, self.tau = noise, tau
        self.lever_arm = np.zeros(3) if lever_arm is None else np.asarray(lever_arm, float)
        self.reset()

    def reset(self) -> None:
        self.stamp: float | None = None  # s, the last scan's
        self.R_lidar = self.R = np.eye(3)  # the last scan's registered and fused attitude
        self.x, self.P = np.zeros((3, 3)), np.zeros((3, 3, 3))
        # per scan interval of the last BIAS_INTERVALS: integrated gyro (rad), lidar rotation
        # (rad), seconds, covered by the IMU
        self.history: deque[tuple[np.ndarray, np.ndarray, float, bool]] = deque(
            maxlen=BIAS_INTERVALS
        )
        self.bias = np.zeros(3)  # rad/s

    def update(self, stamp: float, T_map_base: np.ndarray, imu_t, gyro, acc, exclude: bool):
        """The fused ``T_map_base`` (4x4) at ``stamp`` and whether the scan's position was
        left out (``exclude``: failed by a rule; or rejected by the innovation gate)."""
        R_lidar = T_map_base[:3, :3]
        if self.stamp is None:  # the run's first scan: the lidar pose
            self.stamp, self.R_lidar, self.R = stamp, R_lidar, R_lidar
            self.x, self.P = filter_start(T_map_base[:3, 3] + R_lidar @ self.lever_arm, self.noise)
            return np.array(T_map_base, dtype=np.float64), False
        dt = stamp - self.stamp
        stamps = np.array([self.stamp, stamp])
        rv_lidar = so3_log(self.R_lidar.T @ R_lidar)
        rv_gyro = interval_gyro(stamps, imu_t, gyro)[0]
        covered = bool(len(imu_t) and stamp <= imu_t[-1] and self.stamp >= imu_t[0])
        self.history.append((rv_gyro, rv_lidar, dt, covered))
        g, lid, dts, cov = (np.array(c) for c in zip(*self.history, strict=True))
        self.bias = gyro_bias(g, lid, dts, cov)
        step = rv_gyro - self.bias * dt if covered else rv_lidar
        R = attitude_step(self.R, step, R_lidar, dt, self.tau)
        dp, dv = _imu_increments(stamps, imu_t, acc, np.stack([self.R, R]))
        lever = R @ self.lever_arm
        position = np.full(3, np.nan) if exclude else T_map_base[:3, 3] + lever
        _, _, self.x, self.P, _, rejected = filter_step(
            self.x, self.P, dp[0], dv[0], dt, position, self.noise, False
        )
        self.stamp, self.R_lidar, self.R = stamp, R_lidar, R
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, self.x[:, 0] - lever
        return T, bool(rejected)
