"""Labels on the 0.1 s grid: velocities, poses, IMU, command and the availability flags.

``label_frames`` runs, in order:

1. failures: ``odometry.scan_failures`` flags implausible scan intervals (jumps beyond the
   limits of ``limits.detector_limits``: the profile's, else measured in the bag; gyro or wheel
   disagreement);
2. the label trajectory: ``label_trajectory`` smooths the scan poses (lidar-IMU smoother of
   ``fusion``, else ``smooth_positions``); scans its innovation gate rejects count as failed;
   with ``labels.zero_velocity``, standstills (``stationary_scans``: wheels and gyro at rest)
   are zero-velocity updates of the smoother; with ``labels.imu_lever_arm``, the smoother runs
   on the IMU's mounting point (whose acceleration the accelerometer measures);
3. velocity labels: the label poses interpolated on SE(3) at the grid times (with
   ``labels.gyro_grid_attitude`` the attitude carried by the gyro from the last scan stamp
   instead, ``gyro_grid_attitude``), base-frame velocity over ``(t - dt, t]``
   (``forestdata.geometry.velocity_labels``), valid where ``velocity_available``; the frames
   that lost them, per reason (``velocity_lost``), and where a failed scan interval took
   them, ``pose.valid`` is false too;
4. the IMU mean over ``(t - dt, t]`` (base frame) and the command held over ``[t, t + dt)``;
5. the availability flags, one column per ``schema.MODALITIES``.

Two velocities per frame, with the same definition (``velocity_labels`` of grid poses) and the
same flags: ``label.velocity.*`` from the label trajectory of step 2 (the smoother's backward
pass reads the scans after ``t``: a training and scoring target), and ``observation.velocity.*``
from its causal half (``causal_trajectory``: the forward filter over the scans up to the one
after ``t``, as the online front end computes it on the robot: a model's input).
"""

from __future__ import annotations

import numpy as np
from forestdata.conversion.fusion import (
    ForwardFusion,
    Noise,
    fuse_attitude,
    integrated_gyro,
    interp_rows,
    interval_gyro,
    smooth_positions_imu,
)
from forestdata.conversion.gaps import pose_validity
from forestdata.conversion.limits import DetectorLimits, detector_limits
from forestdata.conversion.odometry import scan_failures
from forestdata.conversion.profile import LabelsConfig, Profile
from forestdata.conversion.resample import hold_command, window_mean
from forestdata.conversion.streams import Imu, Streams

from forestdata.geometry import (
    interpolate_poses,
    make_transform,
    matrix_to_quat,
    so3_exp,
    velocity_labels,
)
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
    limits: DetectorLimits | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray, dict]:
    """The grid's label, pose, IMU and command features, the availability flags (N, 5) and
    the label-quality figures.

    ``scan_stamps`` (K,) s, ``scan_poses`` (K, 4, 4) ``T_map_base`` and ``scan_segments``
    (K,) the odometry's map segment of each scan, from the lidar pass; ``grid`` (N,) s;
    ``lidar_ok`` / ``camera_ok`` (N,) the flags of those passes; ``limits`` the failure
    detector's (``conversion.limits``; ``None``: from the profile and ``streams``)."""
    imu = streams.imu.finite()  # the NaN samples: the dynamics interpolate over them
    if limits is None:
        limits = trajectory_limits(profile, streams)
    wheel = streams.wheel_odometry
    reasons = scan_failures(
        scan_stamps, scan_poses, imu.t, imu.gyro, wheel[:, 0], wheel[:, 1], profile.odometry, limits
    )
    label_poses, bad_scan, quality, gyro_bias = _label_trajectory_checked(
        scan_stamps, scan_poses, scan_segments, imu, wheel, profile, reasons
    )
    P = grid_poses(scan_stamps, scan_poses, label_poses, gyro_bias, grid, imu, profile)
    pose_valid, pose_segment = pose_validity(
        scan_stamps, scan_segments, grid, profile.lidar_timeout
    )
    linear, angular = velocity_labels(P, DT)
    rule_failed = np.logical_or.reduce(list(reasons.values()))
    causal, causal_bias = causal_trajectory(
        scan_stamps, scan_poses, scan_segments, imu, rule_failed, profile
    )
    P_online = grid_poses(scan_stamps, scan_poses, causal, causal_bias, grid, imu, profile)
    online_linear, online_angular = velocity_labels(P_online, DT)
    velocity_ok = velocity_available(scan_stamps, bad_scan, grid, profile.lidar_timeout)
    lost, failed = velocity_lost(scan_stamps, reasons, bad_scan, grid, profile.lidar_timeout)
    # a frame that lost its velocity label to a failed scan interval has no trusted pose either
    pose_valid[:, 0] &= ~failed
    imu_mean, imu_ok = window_mean(streams.imu.t, streams.imu.acc, grid, DT)  # NaN: not ok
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
        "observation.velocity.linear": online_linear.astype(np.float32),
        "observation.velocity.angular": online_angular.astype(np.float32),
        "label.velocity.linear": linear.astype(np.float32),
        "label.velocity.angular": angular.astype(np.float32),
        "observation.imu.linear_acceleration": np.nan_to_num(imu_mean).astype(np.float32),
        "observation.available": available,
        "pose.position": P[:, :3, 3].astype(np.float32),
        "pose.orientation": matrix_to_quat(P[:, :3, :3]).astype(np.float32),
        "pose.valid": pose_valid,
        "pose.segment": pose_segment,
    }
    quality.update(_frame_quality(grid, P, available, pose_valid, pose_segment, lost))
    return frames, available, quality


def causal_trajectory(
    stamps: np.ndarray,
    poses: np.ndarray,
    segments: np.ndarray,
    imu: Imu,
    exclude: np.ndarray,
    profile: Profile,
) -> tuple[np.ndarray, np.ndarray]:
    """The causal half of the label trajectory at the scan stamps: ``T_map_base`` (K, 4, 4)
    of ``fusion.ForwardFusion`` run over the registered ``poses`` one scan at a time (a new
    run at each new pose segment and each interval over ``lidar_timeout``, as the online front
    end does), and its gyro bias (K, 3) rad/s at each scan (NaN without fusion). ``exclude``
    (K,) bool: scans failed by ``scan_failures``' rules (their positions are not used). Without
    ``labels.fusion`` or an IMU: the registered poses. Each pose reads the scans and IMU
    samples up to its own stamp only."""
    labels = profile.labels
    if not labels.fusion or len(imu.t) <= 1:
        return np.array(poses, dtype=np.float64), np.full((len(stamps), 3), np.nan)
    lever_arm = imu.p_base_imu if labels.imu_lever_arm else None
    fusion = ForwardFusion(Noise.of(labels), labels.tau, lever_arm)
    out = np.empty((len(stamps), 4, 4))
    bias = np.empty((len(stamps), 3))
    for k in range(len(stamps)):
        new_run = k == 0 or segments[k] != segments[k - 1]
        if new_run or stamps[k] - stamps[k - 1] > profile.lidar_timeout:
            fusion.reset()
        # the IMU samples from the one before the previous scan to the one after this scan:
        # the filter integrates over that interval only (the whole arrays: quadratic time)
        a = max(int(np.searchsorted(imu.t, stamps[k - 1] if k else stamps[k])) - 1, 0)
        b = int(np.searchsorted(imu.t, stamps[k], side="right")) + 1
        out[k], _ = fusion.update(
            stamps[k], poses[k], imu.t[a:b], imu.gyro[a:b], imu.acc[a:b], bool(exclude[k])
        )
        bias[k] = fusion.bias
    return out, bias


def trajectory_limits(profile: Profile, streams: Streams) -> DetectorLimits:
    """The failure detector's limits for a trajectory: the profile's, else from its commands,
    wheel odometry and gyro, else the defaults (``conversion.limits``)."""
    odometry = profile.odometry
    return detector_limits(
        odometry.max_speed,
        odometry.max_rate,
        streams.command,
        streams.wheel_odometry,
        streams.imu.finite().gyro,
    )


def grid_poses(stamps, scan_poses, label_poses, gyro_bias, grid, imu: Imu, profile) -> np.ndarray:
    """``T_map_base`` (N, 4, 4) at the grid times: the label poses interpolated on SE(3), the
    attitude carried by the gyro from the last scan where ``labels.gyro_grid_attitude``."""
    if not np.isfinite(label_poses).all():  # a bug, not an input fault: say where
        bad = np.flatnonzero(~np.isfinite(label_poses).all(axis=(1, 2)))
        raise ValueError(
            f"label poses not finite at {len(bad)} scans (first at {stamps[bad[0]]:.3f} s; "
            f"registered poses finite there: {np.isfinite(scan_poses[bad]).all()})"
        )
    P = interpolate_poses(stamps, label_poses, grid)  # T_map_base at the grid times
    if profile.labels.gyro_grid_attitude:
        R_grid, carried = gyro_grid_attitude(
            grid, stamps, label_poses[:, :3, :3], gyro_bias, imu.t, imu.gyro, profile
        )
        P[carried, :3, :3] = R_grid[carried]
    return P


def _frame_quality(grid, P, available, pose_valid, pose_segment, lost: dict) -> dict:
    """The per-frame figures of ``quality``: availability per modality, the velocity labels
    kept and lost (per reason, ``velocity_lost``), pose validity and segments, duration (s),
    distance (m), speed (m/s, median and 95th percentile over the frames)."""
    velocity_ok = available[:, MODALITIES.index("velocity_linear")]
    speed = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1) / DT  # m/s, per frame
    return {
        "pose_valid_fraction": float(pose_valid.mean()),
        "pose_segments": int(pose_segment[-1, 0]) + 1,
        "odometry_failed_frames": int((~velocity_ok[1:]).sum()),
        "duration_s": float(grid[-1] - grid[0]),
        "distance_m": float(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum()),
        "available_fraction": {m: float(available[:, i].mean()) for i, m in enumerate(MODALITIES)},
        # of the frames that can hold one (all but the first)
        "velocity_kept_fraction": float(velocity_ok[1:].mean()) if len(grid) > 1 else 0.0,
        "velocity_lost": lost,
        # the label trajectory's speed: what the failure detector's max_speed has to exceed
        "speed_m_s": {
            "median": float(np.median(speed)) if len(speed) else 0.0,
            "p95": float(np.percentile(speed, 95)) if len(speed) else 0.0,
        },
    }


def velocity_lost(
    stamps: np.ndarray,
    reasons: dict[str, np.ndarray],
    masked: np.ndarray,
    grid: np.ndarray,
    lidar_timeout: float,
) -> tuple[dict[str, int], np.ndarray]:
    """The frames that lost their velocity label: per reason ``{jump, gyro, wheel, gate,
    gap}`` -> count (a frame may count under several), and ``(N,)`` bool the frames lost to
    a failed scan interval (any reason but ``gap``).

    ``reasons``: ``scan_failures``' masks (K,); ``masked`` (K,) the scans whose intervals lose
    their labels (failed by a rule or the smoother's gate, not bridged); ``gate`` counts those
    the gate alone failed; ``gap``: frames (but the first, which never has one) outside the
    scan intervals of at most ``lidar_timeout`` s (lidar gaps)."""
    none = np.zeros(len(stamps), dtype=bool)
    could = velocity_available(stamps, none, grid, lidar_timeout)  # no scan failed
    by_rule = np.logical_or.reduce(list(reasons.values())) if reasons else none
    lost = {}
    for name, mask in {**reasons, "gate": masked & ~by_rule}.items():
        kept = velocity_available(stamps, mask & masked, grid, lidar_timeout)
        lost[name] = int((could & ~kept).sum())
    lost["gap"] = int((~could[1:]).sum())
    return lost, could & ~velocity_available(stamps, masked, grid, lidar_timeout)


def _label_trajectory_checked(
    stamps, poses, segments, imu: Imu, wheel: np.ndarray, profile: Profile, reasons=None
):
    """The label poses at the scan stamps, the scans whose intervals lose their labels
    (``bad[k]``: the interval ``(stamps[k-1], stamps[k]]``, failed by ``scan_failures`` or the
    smoother's gate and not bridged: ``unbridged``), quality, and
    the gyro bias (rad/s, base) the lidar-IMU smoother found for each scan's run ``(K, 3)``
    (NaN where no smoother ran).

    The label trajectory is smoothed over each run of scans on its own. A run ends at each new
    pose segment (``segments``: the odometry's map segment per scan), whose poses are in a
    frame that does not line up with the last one, and at each lidar gap bridged in the same
    segment (an interval over ``lidar_timeout``): across it the smoother would integrate the
    accelerometer over seconds with the attitude interpolated between the gap's ends, not
    along the gyro's path (a 9.6 s gap: tens of metres off, its gate then rejected the next
    ~100 scans; BENCHMARKS.md "Lidar gaps"). ``reasons``: ``scan_failures``' masks (``None``:
    computed with the profile's limits, else the defaults)."""
    if reasons is None:
        reasons = scan_failures(
            stamps, poses, imu.t, imu.gyro, wheel[:, 0], wheel[:, 1], profile.odometry
        )
    bad_scan = np.logical_or.reduce(list(reasons.values()))
    failure_counts = {name: int(mask.sum()) for name, mask in reasons.items()}
    label_poses = poses.copy()
    rejected = np.zeros(len(stamps), dtype=bool)
    bridgeable = np.zeros(len(stamps), dtype=bool)  # scans of a run the IMU smoother carried
    run_of = np.zeros(len(stamps), dtype=np.int64)  # the smoother run of each scan
    still = None
    if profile.labels.zero_velocity:
        still = stationary_scans(
            stamps, poses[:, :3, 3], imu.t, imu.gyro, wheel[:, 0], wheel[:, 1], profile.labels
        )
    fusion_quality = []
    gyro_bias = np.full((len(stamps), 3), np.nan)
    breaks = (np.diff(segments) != 0) | (np.diff(stamps) > profile.lidar_timeout)
    for i, run in enumerate(np.split(np.arange(len(stamps)), np.flatnonzero(breaks) + 1)):
        run_of[run] = i
        if len(run) < 2:  # a segment of one scan: its pose as registered
            continue
        run_still = None
        if still is not None:
            run_still = still[run].copy()
            run_still[0] = False  # the interval before a segment's first scan is not in it
        lever_arm = imu.p_base_imu if profile.labels.imu_lever_arm else None
        exclude = bad_scan[run]  # failed by a rule: its position is not used
        if exclude.all():  # no position to smooth: the poses as registered (all masked)
            continue
        out, q, rej = label_trajectory(
            stamps[run],
            poses[run],
            imu.t,
            imu.gyro,
            imu.acc,
            profile.labels,
            run_still,
            lever_arm,
            exclude,
        )
        label_poses[run], rejected[run] = out, rej & ~exclude  # rejected: by the gate
        bridgeable[run] = q["method"] == "lidar_imu_smoother"
        if "gyro_bias" in q:
            gyro_bias[run] = q["gyro_bias"]
        fusion_quality.append(q)
    quality = {
        "label_trajectory": fusion_quality[0] if fusion_quality else {},
        "odometry_failures": failure_counts,
    }
    if still is not None:
        quality["zero_velocity_scans"] = int(still.sum())
    if len(fusion_quality) > 1:  # the first run's above; every run's here
        quality["label_trajectory_per_run"] = fusion_quality
    failed = bad_scan | rejected
    masked = unbridged(stamps, failed, bridgeable, run_of, profile.labels.bridge_s)
    quality["bridged_scans"] = int((failed & ~masked).sum())
    return label_poses, masked, quality, gyro_bias


def unbridged(
    stamps: np.ndarray,
    failed: np.ndarray,
    bridgeable: np.ndarray,
    run_of: np.ndarray,
    bridge_s: float,
) -> np.ndarray:
    """The failed scans whose intervals lose their labels ``(K,)`` bool.

    A run of consecutive failed scans (by a rule or the gate: the smoother left their
    positions out) is bridged, its labels kept, when the smoother carried it on the IMU
    (``bridgeable``) and the scans it did use either side, in the same smoother run
    (``run_of``), are at most ``bridge_s`` s apart. Longer runs, runs at either end of a
    smoother run, and runs without the IMU smoother lose them."""
    masked = failed.copy()
    k = len(stamps)
    starts = np.flatnonzero(failed & ~np.concatenate([[False], failed[:-1]]))
    for a in starts:
        b = a
        while b + 1 < k and failed[b + 1]:
            b += 1
        if a == 0 or b == k - 1 or not bridgeable[a : b + 1].all():
            continue
        if run_of[a - 1] != run_of[b + 1]:
            continue
        if stamps[b + 1] - stamps[a - 1] <= bridge_s + 1e-6:
            masked[a : b + 1] = False
    return masked


def gyro_grid_attitude(
    grid: np.ndarray,
    stamps: np.ndarray,
    R_scans: np.ndarray,
    gyro_bias: np.ndarray,
    imu_t: np.ndarray,
    gyro_base: np.ndarray,
    profile: Profile,
) -> tuple[np.ndarray, np.ndarray]:
    """Base attitudes at the grid times ``(N, 3, 3)`` (map frame) and where they apply
    ``(N,)`` bool.

    Each is the label attitude ``R_scans`` at the last scan stamp at or before the grid time,
    times the gyro (rad/s, base frame) integrated from that stamp to the grid time less the
    scan's ``gyro_bias`` (rad/s). The label attitude between scans is the gyro's
    (``fusion.fuse_attitude``); interpolating it from the scan stamps instead loses the
    rotation between them. Applies inside the scan span, where the next scan is no further
    than ``lidar_timeout`` and the smoother found a bias, and the IMU covers the stretch
    (nowhere without an IMU)."""
    if len(stamps) < 2 or len(imu_t) < 2:  # no IMU (or one scan): nothing to carry
        return np.repeat(np.eye(3)[None], len(grid), axis=0), np.zeros(len(grid), dtype=bool)
    last = len(stamps) - 1
    k = np.clip(np.searchsorted(stamps, grid, side="right") - 1, 0, last)
    nxt = np.minimum(k + 1, last)
    carried = (grid >= stamps[0]) & (grid <= stamps[-1])
    carried &= (stamps[nxt] - stamps[k]) <= profile.lidar_timeout
    carried &= np.isfinite(gyro_bias[k]).all(axis=1)
    carried &= (stamps[k] >= imu_t[0]) & (grid <= imu_t[-1])
    bias = np.nan_to_num(gyro_bias[k])
    rotation = integrated_gyro(grid, imu_t, gyro_base) - integrated_gyro(
        stamps[k], imu_t, gyro_base
    )
    rotation -= bias * (grid - stamps[k])[:, None]  # rad, base frame at the scan
    return R_scans[k] @ so3_exp(rotation), carried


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


def stationary_scans(
    stamps: np.ndarray,
    positions: np.ndarray,
    imu_t: np.ndarray,
    gyro_base: np.ndarray,
    wheel_t: np.ndarray,
    wheel_v: np.ndarray,
    settings: LabelsConfig,
) -> np.ndarray:
    """The scan intervals where the robot stands still, (K,) bool: entry ``k`` for the
    interval ``(stamps[k-1], stamps[k]]`` (entry 0 False), the smoother's zero-velocity updates.

    Still: every wheel odometry sample (``wheel_t`` s, forward speed ``wheel_v`` m/s) from
    0.1 s before to 0.1 s after the interval reads ``|v| < still_wheel_speed`` (and there is
    one), the gyro's mean over the interval (rad/s, base frame, bias included) has norm
    ``< still_gyro``, such intervals run on for at least ``still_seconds``, and over the run
    the scans' horizontal positions (``positions`` (K, 3) m, map frame) fit a velocity under
    ``still_lidar_speed`` (least squares: the scan match may wander about a standstill, but
    it sees a robot that slides on with its wheels stopped, as on mud after a stop: 0.09 m/s
    in the 20-minute maple-grove drive). Without wheel odometry nothing is still: the gyro
    alone cannot tell a standstill from a straight drive."""
    k = len(stamps)
    still = np.zeros(k, dtype=bool)
    if k < 2 or len(wheel_t) < 2 or len(imu_t) < 2:
        return still
    margin = 0.1  # s, wheel samples just outside the interval count too
    moving = np.concatenate([[0], np.cumsum(np.abs(wheel_v) >= settings.still_wheel_speed)])
    lo = np.searchsorted(wheel_t, stamps[:-1] - margin, side="left")
    hi = np.searchsorted(wheel_t, stamps[1:] + margin, side="right")
    wheels_still = (hi > lo) & (moving[hi] - moving[lo] == 0)
    gyro_mean = interval_gyro(stamps, imu_t, gyro_base) / np.diff(stamps)[:, None]  # rad/s
    covered = (stamps[:-1] >= imu_t[0]) & (stamps[1:] <= imu_t[-1])
    gyro_still = covered & (np.linalg.norm(gyro_mean, axis=1) < settings.still_gyro)
    still[1:] = wheels_still & gyro_still
    # runs of still intervals: (stamps[first - 1], stamps[end - 1]] must last still_seconds and
    # the scans from first - 1 to end - 1 must fit a horizontal velocity under still_lidar_speed
    edges = np.diff(np.concatenate([[0], still.astype(np.int8), [0]]))
    for first, end in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        scans = np.arange(first - 1, end)
        t = stamps[scans] - stamps[scans].mean()  # s
        if t[-1] - t[0] < settings.still_seconds:
            still[first:end] = False
            continue
        velocity = t @ (positions[scans, :2] - positions[scans, :2].mean(0)) / (t @ t)  # m/s
        if np.linalg.norm(velocity) >= settings.still_lidar_speed:
            still[first:end] = False
    return still


def label_trajectory(
    stamps,
    poses,
    imu_t,
    gyro_base,
    acc_base,
    settings: LabelsConfig,
    still: np.ndarray | None = None,
    lever_arm: np.ndarray | None = None,
    exclude: np.ndarray | None = None,
):
    """The base poses at the scan stamps that the labels are computed from.

    With an IMU (and ``settings.fusion``): lidar-inertial smoothing (``fusion``): fused
    attitude, RTS-smoothed positions; scans the innovation gate rejects are returned as a mask.
    ``still`` (K,) bool: the standstill intervals (``stationary_scans``), zero-velocity updates
    of the smoother (None: none). ``lever_arm`` (3,) m: the IMU's position in base; given,
    the smoother runs on the positions of that point (the lidar's base positions plus the
    lever arm turned by the fused attitude), whose acceleration the accelerometer measures,
    and the result is moved back to the base origin (None: the base origin's positions,
    as if the IMU sat there). ``exclude`` (K,) bool: scans whose positions the smoother does
    not use (failed by ``scan_failures``; returned as rejected), carried on the IMU.
    Without an IMU: positions smoothed by ``smooth_positions`` over ``smooth_scans`` scans
    (``still``, ``lever_arm``, ``exclude`` unused).
    Returns ``(poses (K, 4, 4), quality dict, rejected (K,) bool)``.
    """
    k = len(stamps)
    if settings.fusion and len(imu_t) > 10 and k > 5:
        R, bias = fuse_attitude(stamps, poses, imu_t, gyro_base, settings.tau)
        lever_map = np.zeros((k, 3))  # m, map frame: base origin -> IMU
        if lever_arm is not None:
            lever_map = np.einsum("nij,j->ni", R, np.asarray(lever_arm, dtype=np.float64))
        positions = poses[:, :3, 3] + lever_map
        if exclude is not None:  # failed scans: no lidar update, the IMU carries the state
            positions = np.where(exclude[:, None], np.nan, positions)
        p, _, rejected = smooth_positions_imu(
            stamps,
            positions,
            imu_t,
            acc_base,
            R,
            sigma_lidar=settings.sigma_lidar,
            sigma_acc=settings.sigma_acc,
            sigma_bias=settings.sigma_bias,
            gate=settings.gate,
            still=still,
            sigma_still=settings.sigma_still,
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
        return make_transform(R, p - lever_map), q, rejected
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
