"""Lidar gaps: the motion across them (dead reckoning) and the pose's validity and segments.

A lidar gap is a scan interval longer than ``lidar_timeout`` (s): the sensor dropped out, the
driver restarted, the messages were lost. The lidar pass (``pipeline.LidarPass``) predicts the
robot's motion across the gap with ``predict_motion``, from the other streams of the bag, and
the odometry (``odometry.LidarOdometry.register``) registers the first scan after the gap
against its local map from that prediction. Where that fails, or the gap is longer than
``odometry.reacquire_max_gap_s``, the odometry starts a new map: a new pose segment.

``pose_validity`` then writes, per grid frame, ``pose.valid`` (the pose lies between two
registered scans of one segment no further apart than ``lidar_timeout``) and ``pose.segment``
(+1 at each restart of the map: a gap too long to try, or a re-registration that failed).

Frames: ``base`` x forward, y left, z up; ``map`` gravity-aligned (``forestdata.schema``).
Times in s on the reference clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from forestdata.geometry import make_transform, so3_exp

if TYPE_CHECKING:
    from forestdata.conversion.streams import Streams

GRAVITY = np.array([0.0, 0.0, 9.81])  # m/s^2, map frame (z up)
STEP = 0.01  # s, integration step of the dead reckoning


@dataclass
class MotionSources:
    """What a bag offers to predict the motion across a lidar gap (base frame, sorted)."""

    imu_t: np.ndarray  # (K,) s
    gyro: np.ndarray  # (K, 3) rad/s, base frame
    acc: np.ndarray  # (K, 3) m/s^2, specific force in base
    wheel: np.ndarray  # (W, 2): t, forward speed (m/s)
    command: np.ndarray  # (C, 3): t, linear x (m/s), angular z (rad/s)
    command_timeout: float  # s: an older command is zero

    @classmethod
    def of(cls, streams: Streams, command_timeout: float) -> MotionSources:
        """The sources a bag's small streams offer (IMU in base, its finite samples; wheel
        odometry; command)."""
        imu = streams.imu.finite()
        return cls(
            imu.t, imu.gyro, imu.acc, streams.wheel_odometry, streams.command, command_timeout
        )

    def covered(self, t: np.ndarray, t0: float, t1: float) -> bool:
        """Whether samples at times ``t`` cover ``[t0, t1]`` without a hole over 0.2 s."""
        if len(t) < 2 or t[0] > t0 + 0.2 or t[-1] < t1 - 0.2:
            return False
        inside = t[(t >= t0) & (t <= t1)]
        edges = np.concatenate([[t0], inside, [t1]])
        return bool(np.diff(edges).max() <= 0.2)


def gyro_rotation(sources: MotionSources, t0: float, t1: float) -> np.ndarray | None:
    """The base's rotation ``R_base(t0)_base(t1)`` (3x3) from the gyro integrated over ``[t0,
    t1]`` (s; trapezoid between the samples, linear in between), or ``None`` where the IMU does
    not cover it (no sample before ``t0`` or after ``t1``, or a hole over 0.2 s). The scan
    interval's rotation prior of the lidar odometry (``odometry.gyro_prior``); the gyro bias
    (0.004 rad/s, 0.02 degrees a scan, on the 20-minute simulated drive) is left to the
    registration."""
    t = sources.imu_t
    i0 = int(np.searchsorted(t, t0, side="right")) - 1  # the last sample at or before t0
    i1 = int(np.searchsorted(t, t1, side="left"))  # the first sample at or after t1
    if i0 < 0 or i1 >= len(t) or np.diff(t[i0 : i1 + 1]).max() > 0.2:
        return None
    knots = np.concatenate([[t0], t[i0 + 1 : i1], [t1]])
    g = np.stack([np.interp(knots, t[i0 : i1 + 1], w) for w in sources.gyro[i0 : i1 + 1].T], 1)
    R = np.eye(3)
    for k in range(len(knots) - 1):
        R = R @ so3_exp(0.5 * (g[k] + g[k + 1]) * (knots[k + 1] - knots[k]))
    return R


def predict_motion(
    sources: MotionSources,
    t0: float,
    t1: float,
    R_map_base0: np.ndarray,
    v0_base: np.ndarray,
) -> tuple[np.ndarray, str]:
    """The base's motion ``T_base(t0)_base(t1)`` (4x4) predicted from the streams, and how.

    Rotation: the gyro integrated (``imu``), else the command's yaw rate (``command``).
    Translation along the rotating base x axis at the wheel odometry's forward speed
    (``wheel``), else the command's (``command``), else the IMU's specific force integrated
    from the velocity before the gap (``imu``, ``v0_base`` m/s in base at ``t0``, with
    ``R_map_base0`` the attitude at ``t0`` for gravity), else that velocity held (``constant``).
    """
    n = max(1, int(np.ceil((t1 - t0) / STEP)))
    times = t0 + (t1 - t0) * (np.arange(n) + 0.5) / n  # midpoints of the n steps
    h = (t1 - t0) / n  # s
    has_imu = sources.covered(sources.imu_t, t0, t1)
    has_wheel = sources.covered(sources.wheel[:, 0], t0, t1)
    cmd_t = sources.command[:, 0]
    has_command = len(cmd_t) > 0 and cmd_t[0] <= t0 and cmd_t[-1] >= t1 - 1.0
    if has_imu:
        gyro = np.stack([np.interp(times, sources.imu_t, g) for g in sources.gyro.T], axis=1)
        rotation = "imu"
    elif has_command:
        gyro = np.zeros((n, 3))
        gyro[:, 2] = _held(sources, times, 2)
        rotation = "command"
    else:
        gyro, rotation = np.zeros((n, 3)), "none"
    if has_wheel:
        speed, translation = np.interp(times, sources.wheel[:, 0], sources.wheel[:, 1]), "wheel"
    elif has_command:
        speed, translation = _held(sources, times, 1), "command"
    elif has_imu:
        speed, translation = None, "imu"
    else:
        speed, translation = np.full(n, float(v0_base[0])), "constant"
    acc = (
        np.stack([np.interp(times, sources.imu_t, a) for a in sources.acc.T], axis=1)
        if speed is None
        else None
    )
    # state in the frame of the base at t0 (levelled by R_map_base0 for gravity)
    R, p, v = np.eye(3), np.zeros(3), np.asarray(v0_base, dtype=float).copy()
    g_base0 = R_map_base0.T @ GRAVITY
    for k in range(n):
        R_mid = R @ so3_exp(0.5 * h * gyro[k])
        if speed is None:  # inertial: v in the t0 base frame
            a = R_mid @ acc[k] - g_base0
            p = p + v * h + 0.5 * a * h * h
            v = v + a * h
        else:
            p = p + R_mid @ np.array([speed[k], 0.0, 0.0]) * h
        R = R @ so3_exp(h * gyro[k])
    return make_transform(R, p), f"rotation: {rotation}, translation: {translation}"


def _held(sources: MotionSources, times: np.ndarray, column: int) -> np.ndarray:
    """Column ``column`` of the command held at ``times`` (zero once older than the timeout)."""
    t = sources.command[:, 0]
    i = np.searchsorted(t, times, side="right") - 1
    ok = (i >= 0) & (times - t[np.maximum(i, 0)] <= sources.command_timeout)
    out = np.zeros(len(times))
    out[ok] = sources.command[i[ok], column]
    return out


def pose_validity(
    stamps: np.ndarray, scan_segments: np.ndarray, grid: np.ndarray, lidar_timeout: float
) -> tuple[np.ndarray, np.ndarray]:
    """``pose.valid`` (N, 1) bool and ``pose.segment`` (N, 1) int64 at the grid times.

    ``stamps`` (K,) s of the registered scans; ``scan_segments`` (K,) the odometry's map
    segment of each scan (``LidarPass``: +1 each time the map restarted). A frame at ``t``
    takes the segment of the last scan at or before ``t`` (frames inside a gap keep the
    segment before it); its pose is valid where the scans either side of ``t`` are in one
    segment and no further apart than ``lidar_timeout`` s.
    """
    eps = 1e-6  # s: grid times are sums of floats
    last = len(stamps) - 1
    before = np.clip(np.searchsorted(stamps, grid + eps, side="right") - 1, 0, last)
    after = np.clip(np.searchsorted(stamps, grid - eps, side="left"), 0, last)
    valid = (scan_segments[before] == scan_segments[after]) & (
        stamps[after] - stamps[before] <= lidar_timeout
    )
    valid &= (grid >= stamps[0] - eps) & (grid <= stamps[-1] + eps)
    return valid[:, None], scan_segments[before].astype(np.int64)[:, None]
