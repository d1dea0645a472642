"""Labels on the 0.1 s grid: velocities, poses, IMU, command and the availability flags.

``label_frames`` runs, in order:

1. failures: ``odometry.scan_failures`` flags implausible scan intervals (jumps, gyro or wheel
   disagreement);
2. the label trajectory: ``label_trajectory`` smooths the scan poses (lidar-IMU smoother of
   ``fusion``, else ``smooth_positions``); scans its innovation gate rejects count as failed;
3. velocity labels: the label poses interpolated on SE(3) at the grid times, base-frame
   velocity over ``(t - dt, t]`` (``forestdata.geometry.velocity_labels``), valid where
   ``velocity_available``;
4. the IMU mean over ``(t - dt, t]`` (base frame) and the command held over ``[t, t + dt)``;
5. the availability flags, one column per ``schema.MODALITIES``.
"""

from __future__ import annotations

import numpy as np
from forestdata.conversion.fusion import fuse_attitude, interp_rows, smooth_positions_imu
from forestdata.conversion.gaps import pose_validity
from forestdata.conversion.odometry import scan_failures
from forestdata.conversion.profile import LabelsConfig, Profile
from forestdata.conversion.resample import hold_command, window_mean
from forestdata.conversion.streams import Imu, Streams

from forestdata.geometry import interpolate_poses, make_transform, matrix_to_quat, velocity_labels
from forestdata.schema import DT, MODALITIES


def label_frames(
    scan_stamps: np.ndarray,
    scan_poses: np.ndarray,
    scan_segments: np.ndarray,
    grid: np.ndarray,
    streams: Streams,
    lidar_ok: np.ndarray,
    camera_ok: np.ndarray,
    profile: Profile,
) -> tuple[dict[str, np.ndarray], np.ndarray, dict]:
    """The grid's label, pose, IMU and command features, the availability flags (N, 5) and
    the label-quality figures.

    ``scan_stamps`` (K,) s, ``scan_poses`` (K, 4, 4) ``T_map_base`` and ``scan_segments``
    (K,) the odometry's map segment of each scan, from the lidar pass; ``grid`` (N,) s;
    ``lidar_ok`` / ``camera_ok`` (N,) the flags of those passes."""
    imu = streams.imu
    label_poses, bad_scan, quality = _label_trajectory_checked(
        scan_stamps, scan_poses, scan_segments, imu, streams.wheel_odometry, profile
    )
    P = interpolate_poses(scan_stamps, label_poses, grid)  # T_map_base at the grid times
    pose_valid, pose_segment = pose_validity(
        scan_stamps, scan_segments, grid, profile.lidar_timeout
    )
    linear, angular = velocity_labels(P, DT)
    velocity_ok = velocity_available(scan_stamps, bad_scan, grid, profile.lidar_timeout)
    imu_mean, imu_ok = window_mean(imu.t, imu.acc, grid, DT)
    imu_ok &= np.isfinite(imu_mean).all(axis=1)
    command = streams.command
    action = hold_command(command[:, 0], command[:, 1:3], grid, profile.command_timeout)
    flags = {
        "velocity_linear": velocity_ok,
        "velocity_angular": velocity_ok,
        "imu": imu_ok,
        "lidar": lidar_ok,
        "camera": camera_ok,
    }
    available = np.stack([flags[m] for m in MODALITIES], axis=1)
    frames = {
        "action": action.astype(np.float32),
        "observation.velocity.linear": linear.astype(np.float32),
        "observation.velocity.angular": angular.astype(np.float32),
        "observation.imu.linear_acceleration": np.nan_to_num(imu_mean).astype(np.float32),
        "observation.available": available,
        "pose.position": P[:, :3, 3].astype(np.float32),
        "pose.orientation": matrix_to_quat(P[:, :3, :3]).astype(np.float32),
        "pose.valid": pose_valid,
        "pose.segment": pose_segment,
    }
    quality["pose_valid_fraction"] = float(pose_valid.mean())
    quality["pose_segments"] = int(pose_segment[-1, 0]) + 1
    quality["odometry_failed_frames"] = int((~velocity_ok[1:]).sum())
    quality["duration_s"] = float(grid[-1] - grid[0])
    quality["distance_m"] = float(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum())
    return frames, available, quality


def _label_trajectory_checked(
    stamps, poses, segments, imu: Imu, wheel: np.ndarray, profile: Profile
):
    """The label poses at the scan stamps, the failed scans (``bad[k]``: the interval
    ``(stamps[k-1], stamps[k]]``, by ``scan_failures`` or the smoother's gate) and quality.

    The label trajectory is smoothed over each pose segment (``segments``: the odometry's map
    segment per scan) on its own: poses of two segments are in frames that do not line up,
    and smoothing across would bend both."""
    reasons = scan_failures(
        stamps, poses, imu.t, imu.gyro, wheel[:, 0], wheel[:, 1], profile.odometry
    )
    bad_scan = np.logical_or.reduce(list(reasons.values()))
    failure_counts = {name: int(mask.sum()) for name, mask in reasons.items()}
    label_poses = poses.copy()
    rejected = np.zeros(len(stamps), dtype=bool)
    fusion_quality = []
    for run in np.split(np.arange(len(stamps)), np.flatnonzero(np.diff(segments)) + 1):
        if len(run) < 2:  # a segment of one scan: its pose as registered
            continue
        out, q, rej = label_trajectory(
            stamps[run], poses[run], imu.t, imu.gyro, imu.acc, profile.labels
        )
        label_poses[run], rejected[run] = out, rej
        fusion_quality.append(q)
    quality = {"label_trajectory": fusion_quality[0], "odometry_failures": failure_counts}
    if len(fusion_quality) > 1:  # the first segment's above; every segment's here
        quality["label_trajectory_per_segment"] = fusion_quality
    return label_poses, bad_scan | rejected, quality


def velocity_available(stamps, bad_scan, grid, lidar_timeout: float) -> np.ndarray:
    """Frames whose velocity label is valid: ``(t-dt, t]`` lies inside the scan span, between
    scans no further apart than ``lidar_timeout`` s, and no scan interval touching it failed
    (``bad_scan[k]`` marks the interval ``(stamps[k-1], stamps[k]]``). Frame 0 never is."""
    ok = np.zeros(len(grid), dtype=bool)
    ok[1:] = True
    bad_interval = bad_scan[1:] | (np.diff(stamps) > lidar_timeout)
    eps = 1e-6  # s: grid times are sums of floats
    lo = np.searchsorted(stamps, grid - DT + eps, side="right") - 1  # interval holding t - dt
    hi = np.searchsorted(stamps, grid - eps, side="left")  # first scan at or after t
    c = np.concatenate([[0], np.cumsum(bad_interval)])
    last = len(stamps) - 1
    ok &= (c[np.clip(hi, 0, last)] - c[np.clip(lo, 0, last)]) == 0
    ok &= (grid - DT >= stamps[0] - 1e-9) & (grid <= stamps[-1] + 1e-9)
    return ok


def label_trajectory(stamps, poses, imu_t, gyro_base, acc_base, settings: LabelsConfig):
    """The base poses at the scan stamps that the labels are computed from.

    With an IMU (and ``settings.fusion``): lidar-inertial smoothing (``fusion``): fused
    attitude, RTS-smoothed positions; scans the innovation gate rejects are returned as a mask.
    Without: positions smoothed by ``smooth_positions`` over ``smooth_scans`` scans.
    Returns ``(poses (K, 4, 4), quality dict, rejected (K,) bool)``.
    """
    k = len(stamps)
    if settings.fusion and len(imu_t) > 10 and k > 5:
        R, bias = fuse_attitude(stamps, poses, imu_t, gyro_base, settings.tau)
        p, _, rejected = smooth_positions_imu(
            stamps,
            poses[:, :3, 3],
            imu_t,
            acc_base,
            R,
            sigma_lidar=settings.sigma_lidar,
            sigma_acc=settings.sigma_acc,
            sigma_bias=settings.sigma_bias,
            gate=settings.gate,
        )
        # mean specific force in the map frame: +g up when the map is level (check)
        f_map = np.einsum("nij,nj->ni", R, interp_rows(stamps, imu_t, acc_base))
        tilt = float(
            np.degrees(np.arccos(np.clip(f_map.mean(0)[2] / np.linalg.norm(f_map.mean(0)), -1, 1)))
        )
        q = {
            "method": "lidar_imu_smoother",
            "gyro_bias": bias.tolist(),
            "rejected_scans": int(rejected.sum()),
            "gravity_tilt_check_deg": tilt,
        }
        return make_transform(R, p), q, rejected
    out = smooth_positions(stamps, poses, settings.smooth_scans)
    return (
        out,
        {"method": "savgol", "smooth_scans": settings.smooth_scans},
        np.zeros(k, dtype=bool),
    )


def smooth_positions(stamps: np.ndarray, poses: np.ndarray, window: int) -> np.ndarray:
    """Scan poses with positions smoothed by a local quadratic fit (Savitzky-Golay) over
    ``window`` scans (odd; 0 or 1: no smoothing), rotations unchanged.

    Registration noise of a few mm per scan becomes several cm/s of noise in a velocity over
    0.1 s; a quadratic fit removes most of it and keeps constant accelerations unbiased.
    The fit runs separately over each run of scans no further apart than 1.5x their median
    spacing, so gaps are not smoothed across.
    """
    from scipy.signal import savgol_filter

    out = poses.copy()
    if window < 3 or len(stamps) < 3:
        return out
    window = window if window % 2 else window + 1
    step = np.median(np.diff(stamps))
    breaks = np.flatnonzero(np.diff(stamps) > 1.5 * step) + 1
    for seg in np.split(np.arange(len(stamps)), breaks):
        if len(seg) >= window:
            out[seg, :3, 3] = savgol_filter(poses[seg, :3, 3], window, 2, axis=0, mode="interp")
    return out
