"""The conversion pipeline: one trajectory's bags -> one episode, through a per-episode cache.

``process_trajectory`` reads a trajectory in three streaming passes (never loading a bag whole):

1. small streams: IMU, command, wheel odometry, ground truth, terrain, static transforms;
2. lidar: decode -> odometry (point-to-plane refinement) -> base poses in the gravity-aligned map
   frame -> heightmap of the rolling map at each grid time (appended to a file on disk);
3. camera: decode, resize, keep the latest image per grid frame (a memory-mapped file).

Then labels on the 0.1 s grid (poses interpolated on SE(3) at grid times), resampled IMU and
commands, availability flags, and quality figures. Everything lands in ``WORK/<trajectory>/``
(``.npy`` files + ``episode.json``), written in a temporary folder and renamed when complete:
a cache folder that exists is finished, which is what ``--resume`` relies on.
``convert`` then writes the dataset from the caches with the foundation's ``DatasetWriter``.

Handling of bad input (each is counted in the episode's ``quality.input``):
out-of-order samples are sorted, duplicate stamps dropped, non-finite stamps dropped;
lidar scans stamped at or before their predecessor are dropped (more than 10 % of them: an
error, the clock went backward); a forward jump of the lidar stamps beyond
``odometry.max_gap_s`` is an error (shorter gaps leave the frames inside unavailable); gaps in
the other streams leave their frames unavailable (staleness); corrupt messages are skipped
and counted; empty / all-NaN scans are missing lidar frames; scans with all-equal point times
are registered without deskewing (kiss-icp would abort the process); odometry failures leave
velocity labels unavailable; a robot that never moves gets zero velocities (valid labels).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from forestdata.conversion.bag import BagSet, Trajectory, sha256, stamp_of, static_transforms
from forestdata.conversion.heightmap import RollingMap
from forestdata.conversion.lidar import LidarError, make_decoder
from forestdata.conversion.odometry import (
    LidarOdometry,
    OdometryError,
    gravity_rotation,
    scan_failures,
)
from forestdata.conversion.profile import Profile
from forestdata.conversion.resample import clean_stamps, hold_command, window_mean

from forestdata.geometry import (
    interpolate_poses,
    invert_transform,
    make_transform,
    matrix_to_quat,
    rot_z,
    transform_from_quat,
    velocity_labels,
    yaw_of,
)
from forestdata.schema import DT, MODALITIES, Schema

IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])
SMALL_ROLES = ("imu", "command", "wheel_odometry", "ground_truth", "terrain")


class ConversionError(RuntimeError):
    pass


@dataclass
class Options:
    """Conversion settings that are not part of the robot's profile."""

    refine: bool = True
    assume_serialization: str | None = None
    image_size: int | None = None  # default: the profile's camera.image_size
    max_seconds: float | None = None  # convert only the first seconds of each bag (debugging)
    progress: bool = True
    extra: dict = field(default_factory=dict)


def _vec(v) -> list[float]:
    return [v.x, v.y, v.z]


def _extrinsics(profile: Profile, tf: dict) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Pose of each sensor in base (4x4) from the profile, else the bag's static transforms."""
    frames, out, how = profile["frames"], {}, {}
    for sensor in ("lidar", "imu", "camera"):
        given = profile["extrinsics"].get(sensor)
        if given is not None:
            x = np.asarray(given, dtype=np.float64)
            out[sensor] = transform_from_quat(x[3:7], x[:3])
            how[sensor] = "profile"
        elif (frames["base"], frames[sensor]) in tf:
            out[sensor] = tf[(frames["base"], frames[sensor])]
            how[sensor] = "tf_static"
        elif (frames[sensor], frames["base"]) in tf:
            out[sensor] = invert_transform(tf[(frames[sensor], frames["base"])])
            how[sensor] = "tf_static (inverted)"
        else:
            out[sensor] = np.eye(4)
            how[sensor] = "identity (not in profile nor tf_static)"
    return out, how


def _read_small_streams(bag: BagSet, roles: dict[str, str], t_end: float | None) -> dict:
    """Pass 1: IMU, command, wheel odometry, ground truth, terrain as time-sorted arrays."""
    rows: dict[str, list] = {r: [] for r in SMALL_ROLES}
    sel = {r: roles[r] for r in SMALL_ROLES if r in roles}
    for role, lt, msg in bag.messages(sel):
        if t_end is not None and lt > t_end:
            break
        if role == "imu":
            o = msg.orientation
            rows["imu"].append(
                [
                    stamp_of(msg, lt),
                    *_vec(msg.linear_acceleration),
                    *_vec(msg.angular_velocity),
                    o.w,
                    o.x,
                    o.y,
                    o.z,
                ]
            )
        elif role == "command":
            tw = getattr(msg, "twist", msg)  # Twist or TwistStamped
            rows["command"].append([stamp_of(msg, lt), tw.linear.x, tw.angular.z])
        elif role == "wheel_odometry":
            rows["wheel_odometry"].append([stamp_of(msg, lt), msg.twist.twist.linear.x])
        elif role == "ground_truth":
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            rows["ground_truth"].append([stamp_of(msg, lt), p.x, p.y, p.z, q.w, q.x, q.y, q.z])
        elif role == "terrain":
            rows["terrain"].append((stamp_of(msg, lt), str(msg.data)))
    out, counts = {}, {}
    for r, v in rows.items():
        if r == "terrain":
            t = np.array([x[0] for x in v], dtype=np.float64)
            order, c = clean_stamps(t)
            out[r] = (t[order], [v[i][1] for i in order])
        else:
            a = np.asarray(v, dtype=np.float64).reshape(
                -1, {"imu": 11, "command": 3, "wheel_odometry": 2, "ground_truth": 8}[r]
            )
            order, c = clean_stamps(a[:, 0])
            a = a[order]
            a = a[np.isfinite(a[:, 1:]).all(axis=1) | (r == "imu")]
            out[r] = a
        counts[r] = c
    out["counts"] = counts
    return out


class _Appender:
    """Append fixed-shape arrays to a raw file; read back as a memory map."""

    def __init__(self, path: Path, shape: tuple, dtype) -> None:
        self.path, self.shape, self.dtype, self.n = path, shape, np.dtype(dtype), 0
        self.fh = open(path, "wb")

    def append(self, a: np.ndarray) -> None:
        self.fh.write(np.ascontiguousarray(a, dtype=self.dtype).tobytes())
        self.n += 1

    def to_npy(self, out: Path, n: int) -> None:
        """Write the first ``n`` records as a ``.npy`` file (streamed in chunks; the raw file
        is removed): memory stays bounded whatever the number of records."""
        self.fh.close()
        n = min(n, self.n)
        record = int(np.prod(self.shape)) * self.dtype.itemsize
        with open(out, "wb") as fo, open(self.path, "rb") as fi:
            header = {
                "descr": np.lib.format.dtype_to_descr(self.dtype),
                "fortran_order": False,
                "shape": (n, *self.shape),
            }
            np.lib.format.write_array_header_1_0(fo, header)
            left = n * record
            while left > 0:
                chunk = fi.read(min(left, 1 << 24))
                fo.write(chunk)
                left -= len(chunk)
        self.path.unlink()


def _stage(times: dict, name: str, t0: float) -> float:
    now = time.perf_counter()
    times[name] = times.get(name, 0.0) + now - t0
    return now


def process_trajectory(
    traj: Trajectory,
    profile: Profile,
    work_dir: Path,
    site: str,
    trajectory: str,
    options: Options | None = None,
    progress_position: int = 0,
) -> Path:
    """Convert one trajectory to its cache folder ``work_dir/<trajectory>`` and return it."""
    from tqdm import tqdm

    options = options or Options()
    final = Path(work_dir) / trajectory
    tmp = Path(work_dir) / f".{trajectory}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    stage: dict[str, float] = {}
    tic = time.perf_counter()
    hm_cfg, cam_size = profile["heightmap"], options.image_size or profile["camera"]["image_size"]
    cells, size_m = int(hm_cfg["cells"]), float(hm_cfg["size_m"])
    with BagSet(traj.paths, options.assume_serialization) as bag:
        roles, notes = bag.resolve_roles(profile)
        t_end = bag.start_time + options.max_seconds if options.max_seconds else None
        tf = static_transforms(bag, roles["tf_static"]) if "tf_static" in roles else {}
        ext, ext_how = _extrinsics(profile, tf)
        T_BL, T_BI = ext["lidar"], ext["imu"]
        small = _read_small_streams(bag, roles, t_end)
        imu = small["imu"]
        imu_t, acc, gyro = imu[:, 0], imu[:, 1:4], imu[:, 4:7]
        tic = _stage(stage, "read_small", tic)

        # --- pass 2: lidar ------------------------------------------------------------------
        lidar_type = bag.reader.topics[roles["lidar"]].msgtype
        decoder = make_decoder(lidar_type, profile["lidar"])
        odo = LidarOdometry(profile["odometry"], profile["refinement"] if options.refine else None)
        hmap = RollingMap(
            int(hm_cfg["max_scans"]),
            float(hm_cfg["map_radius_m"]),
            float(hm_cfg["fine_m"]),
            float(hm_cfg["window_m"]),
        )
        hm_file = _Appender(tmp / "heightmap.raw", (3, cells, cells), np.float32)
        mask_file = _Appender(tmp / "heightmap_mask.raw", (cells, cells), np.bool_)
        hm_ok: list[bool] = []
        stamps: list[float] = []
        poses: list[np.ndarray] = []  # T_map_base per scan
        lidar_counts = {"scans": 0, "empty": 0, "corrupt": 0, "out_of_order": 0, "failed": 0}
        T_map_L0 = None
        grid0 = None
        lidar_timeout = float(profile["lidar_timeout"])
        near_r2 = (float(hm_cfg["map_radius_m"]) + 1.0) ** 2
        max_gap = float(profile["odometry"]["max_gap_s"])
        bar = tqdm(
            total=bag.count(roles["lidar"]),
            desc=f"{trajectory} lidar",
            unit="scan",
            position=progress_position,
            leave=False,
            disable=not options.progress,
        )
        for _, lt, msg in bag.messages({"lidar": roles["lidar"]}):
            bar.update(1)
            if t_end is not None and lt > t_end:
                break
            t_dec = time.perf_counter()
            try:
                scan = decoder.decode(msg)
            except LidarError:
                lidar_counts["corrupt"] += 1
                continue
            _stage(stage, "decode", t_dec)
            if scan is None:
                lidar_counts["empty"] += 1
                continue
            if stamps and scan.stamp <= stamps[-1]:
                lidar_counts["out_of_order"] += 1
                continue
            if stamps and scan.stamp - stamps[-1] > max_gap:
                raise ConversionError(
                    f"{traj.paths[0]}: the lidar stamps jump forward by "
                    f"{scan.stamp - stamps[-1]:.1f} s after {stamps[-1] - stamps[0]:.1f} s "
                    f"(more than odometry.max_gap_s = {max_gap:g} s): a clock jump or a long "
                    "recording gap; split the bag there, or convert the part before it with "
                    "--max-seconds"
                )
            t_odo = time.perf_counter()
            try:
                T_L0_L = odo.register(scan)
            except OdometryError:  # too few points in range to register
                lidar_counts["failed"] += 1
                continue
            _stage(stage, "odometry", t_odo)
            lidar_counts["scans"] += 1
            if T_map_L0 is None:
                R_grav, gravity_method = gravity_rotation(
                    imu_t,
                    acc,
                    gyro,
                    T_BI[:3, :3],
                    scan.stamp,
                    float(profile["gravity"]["still_seconds"]),
                    float(profile["gravity"]["gyro_still"]),
                    imu[:, 7:11],
                )
                T_map_L0 = make_transform(R_grav, np.zeros(3)) @ T_BL
                grid0 = scan.stamp
            T_map_L = T_map_L0 @ T_L0_L
            T_map_B = T_map_L @ invert_transform(T_BL)
            # heightmaps at grid times in [s_{k-1}, s_k): map holds scans up to k-1
            t_hm = time.perf_counter()
            if stamps:
                s0, s1 = stamps[-1], scan.stamp
                k0 = math.ceil((s0 - grid0) / DT - 1e-9)
                k1 = math.ceil((s1 - grid0) / DT - 1e-9)
                while len(hm_ok) < k0:  # frames skipped by a gap before s0 (none normally)
                    hm_file.append(np.zeros((3, cells, cells)))
                    mask_file.append(np.zeros((cells, cells), bool))
                    hm_ok.append(False)
                if k1 > k0:
                    g = grid0 + DT * np.arange(k0, k1)
                    P = interpolate_poses(np.array([s0, s1]), np.stack([poses[-1], T_map_B]), g)
                    for j in range(len(g)):
                        if s1 - s0 > lidar_timeout:
                            h, m = np.zeros((3, cells, cells)), np.zeros((cells, cells), bool)
                        else:
                            h, m = hmap.query(
                                P[j, :3, 3], float(yaw_of(P[j, :3, :3])), cells, size_m
                            )
                        hm_file.append(h)
                        mask_file.append(m)
                        hm_ok.append(s1 - s0 <= lidar_timeout and bool(m.any()))
            # full-resolution points near the robot, deskewed, into the map
            near = np.einsum("ij,ij->i", scan.points[:, :2], scan.points[:, :2]) <= near_r2
            pts = odo.deskew_points(scan.points[near], scan.times[near])
            hmap.add(pts @ T_map_L[:3, :3].T + T_map_L[:3, 3], scan.intensity[near], T_map_B[:3, 3])
            _stage(stage, "heightmap", t_hm)
            stamps.append(scan.stamp)
            poses.append(T_map_B)
        bar.close()
        lidar_counts["corrupt"] += bag.corrupt
        total = sum(lidar_counts.values())
        if lidar_counts["out_of_order"] > 0.1 * max(total, 1):
            raise ConversionError(
                f"{traj.paths[0]}: {lidar_counts['out_of_order']} of {total} lidar scans have "
                "stamps at or before their predecessor's (a clock that jumped backward?)"
            )
        lidar_counts["equal_time_scans"] = odo.equal_time_scans
        if len(stamps) < 2:
            raise ConversionError(
                f"{traj.paths[0]}: fewer than 2 usable lidar scans on {roles['lidar']} "
                f"({lidar_counts})"
            )
        stamps_a, poses_a = np.asarray(stamps), np.stack(poses)
        n = int(math.floor((stamps_a[-1] - grid0) / DT + 1e-9)) + 1
        # the last grid time can coincide with the last scan: its heightmap is the full map
        while len(hm_ok) < n:
            P = poses_a[-1]
            h, m = hmap.query(P[:3, 3], float(yaw_of(P[:3, :3])), cells, size_m)
            hm_file.append(h)
            mask_file.append(m)
            hm_ok.append(bool(m.any()))
        grid = grid0 + DT * np.arange(n)
        tic = time.perf_counter()

        # --- pass 3: camera -----------------------------------------------------------------
        cam_ok, cam_counts = _camera_pass(
            bag,
            roles.get("camera"),
            tmp / "observation.images.front.npy",
            grid0,
            n,
            cam_size,
            t_end,
        )
        tic = _stage(stage, "camera", tic)
        sources = [{"file": p.name, "sha256": sha256(p)} for p in traj.paths]
        start_time = bag.start_time

    # --- labels on the grid -----------------------------------------------------------------
    tic = time.perf_counter()
    gyro_base = gyro @ T_BI[:3, :3].T
    wheel = small["wheel_odometry"]
    bad_scan, fail_counts = scan_failures(
        stamps_a, poses_a, imu_t, gyro_base, wheel[:, 0], wheel[:, 1], profile["odometry"]
    )
    label_poses, fusion_quality, rejected = label_trajectory(
        stamps_a, poses_a, imu_t, gyro_base, acc @ T_BI[:3, :3].T, profile["labels"]
    )
    bad_scan |= rejected
    P = interpolate_poses(stamps_a, label_poses, grid)
    lin, ang = velocity_labels(P, DT)
    vel_ok = velocity_available(stamps_a, bad_scan, grid, lidar_timeout)
    acc_base = acc @ T_BI[:3, :3].T
    imu_mean, imu_ok = window_mean(imu_t, acc_base, grid, DT)
    imu_ok &= np.isfinite(imu_mean).all(axis=1)
    cmd = small["command"]
    action = hold_command(cmd[:, 0], cmd[:, 1:3], grid, float(profile["command_timeout"]))
    lidar_ok = np.asarray(hm_ok[:n], dtype=bool)
    available = np.stack([vel_ok, vel_ok, imu_ok, lidar_ok, cam_ok], axis=1)
    _stage(stage, "labels", tic)

    frames = {
        "action": action.astype(np.float32),
        "observation.velocity.linear": lin.astype(np.float32),
        "observation.velocity.angular": ang.astype(np.float32),
        "observation.imu.linear_acceleration": np.nan_to_num(imu_mean).astype(np.float32),
        "observation.available": available,
        "pose.position": P[:, :3, 3].astype(np.float32),
        "pose.orientation": matrix_to_quat(P[:, :3, :3]).astype(np.float32),
    }
    quality = {
        "label_trajectory": fusion_quality,
        "odometry_failures": fail_counts,
        "odometry_failed_frames": int((~vel_ok[1:]).sum()),
        "gravity_method": gravity_method,
        "input": {"lidar": lidar_counts, "camera": cam_counts, **small["counts"]},
        "duration_s": float(grid[-1] - grid[0]),
        "distance_m": float(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum()),
    }
    gt = small["ground_truth"]
    if len(gt) >= 2:
        frames.update(_truth_frames(gt, small["terrain"], grid, profile["terrain_classes"]))
        quality["truth"] = label_errors(frames, available)
    for k, v in frames.items():
        np.save(tmp / f"{k}.npy", v)
    hm_file.to_npy(tmp / "observation.lidar.heightmap.npy", n)
    mask_file.to_npy(tmp / "observation.lidar.heightmap_mask.npy", n)
    stage["total"] = sum(stage.values())
    quality["timing_s"] = {k: round(v, 3) for k, v in stage.items()}
    quality["lidar_scans"] = int(len(stamps_a))
    meta = {
        "trajectory": trajectory,
        "site": site,
        "sources": sources,
        "start_time": float(start_time),
        "grid_start": float(grid0),
        "num_frames": n,
        "profile": profile.name,
        "settings": {
            "grid_start": float(grid0),
            "source_paths": [str(p.absolute()) for p in traj.paths],
            "assume_serialization": options.assume_serialization,
            "roles": roles,
            "role_matching": notes,
            "extrinsics": ext_how,
            "T_base_lidar": T_BL.tolist(),
            "refine": options.refine,
            "odometry": profile["odometry"],
            "refinement": profile["refinement"] if options.refine else None,
            "heightmap": profile["heightmap"],
            "command_timeout": profile["command_timeout"],
            "image_size": cam_size,
        },
        "quality": quality,
        "timing_s": stage,
        "lidar_scans": int(len(stamps_a)),
        "has_truth": bool(len(gt) >= 2),
        "terrain_classes": list(profile["terrain_classes"]),
    }
    (tmp / "episode.json").write_text(json.dumps(meta, indent=1))
    np.save(tmp / "scan_poses.npy", poses_a)
    np.save(tmp / "scan_stamps.npy", stamps_a)
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    return final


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


def label_trajectory(stamps, poses, imu_t, gyro_base, acc_base, settings: dict):
    """The base poses at the scan stamps that the labels are computed from.

    With an IMU (and ``settings['fusion']``): lidar-inertial smoothing (``fusion``): fused
    attitude, RTS-smoothed positions; scans the innovation gate rejects are returned as a mask.
    Without: positions smoothed by ``smooth_positions`` over ``smooth_scans`` scans.
    Returns ``(poses (K, 4, 4), quality dict, rejected (K,) bool)``.
    """
    from forestdata.conversion.fusion import fuse_attitude, smooth_positions_imu

    k = len(stamps)
    if settings.get("fusion", True) and len(imu_t) > 10 and k > 5:
        R, bias = fuse_attitude(stamps, poses, imu_t, gyro_base, float(settings["tau"]))
        p, _, rejected = smooth_positions_imu(
            stamps,
            poses[:, :3, 3],
            imu_t,
            acc_base,
            R,
            sigma_lidar=float(settings["sigma_lidar"]),
            sigma_acc=float(settings["sigma_acc"]),
            sigma_bias=float(settings["sigma_bias"]),
            gate=float(settings["gate"]),
        )
        # mean specific force in the map frame: +g up when the map is level (check)
        f_map = np.einsum("nij,nj->ni", R, _at(stamps, imu_t, acc_base))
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
    out = smooth_positions(stamps, poses, int(settings["smooth_scans"]))
    return (
        out,
        {"method": "savgol", "smooth_scans": int(settings["smooth_scans"])},
        np.zeros(k, dtype=bool),
    )


def _at(tq, t, y):
    return np.stack([np.interp(tq, t, y[:, i]) for i in range(y.shape[1])], axis=1)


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


def _camera_pass(bag, topic, out: Path, grid0: float, n: int, size: int, t_end):
    """Pass 3: the latest image in ``(t - dt, t]`` of each grid frame, resized to ``size``,
    written to a memory-mapped ``.npy`` (N, 3, size, size) uint8; returns (available, counts)."""
    images = np.lib.format.open_memmap(out, mode="w+", dtype=np.uint8, shape=(n, 3, size, size))
    ok = np.zeros(n, dtype=bool)
    counts = {"images": 0, "corrupt": 0}
    if topic is not None:
        import cv2

        bag.corrupt = 0
        for _, lt, msg in bag.messages({"camera": topic}):
            if t_end is not None and lt > t_end:
                break
            k = math.ceil((stamp_of(msg, lt) - grid0) / DT - 1e-9)  # frame whose window holds it
            if k < 0 or k >= n:
                continue
            img = _decode_image(msg, cv2)
            if img is None:
                counts["corrupt"] += 1
                continue
            images[k] = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA).transpose(
                2, 0, 1
            )
            ok[k] = True
            counts["images"] += 1
        counts["corrupt"] += bag.corrupt
    images.flush()
    del images
    return ok, counts


def _decode_image(msg, cv2) -> np.ndarray | None:
    """RGB uint8 (H, W, 3) from a CompressedImage or Image message, ``None`` if undecodable."""
    try:
        if hasattr(msg, "format"):  # CompressedImage
            bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
            return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        a = np.asarray(msg.data, dtype=np.uint8)
        enc = msg.encoding.lower()
        ch = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}.get(enc)
        if ch is None:
            return None
        a = a.reshape(msg.height, msg.step)[:, : msg.width * ch].reshape(msg.height, msg.width, ch)
        if enc == "mono8":
            return np.repeat(a, 3, axis=2)
        if enc.startswith("bgr"):
            return a[..., 2::-1].copy()
        return a[..., :3].copy()
    except Exception:
        return None


def _truth_frames(gt: np.ndarray, terrain, grid: np.ndarray, classes: list[str]) -> dict:
    """truth.* on the grid: the true base pose in a map frame that shares the episode's origin
    (base at the first grid time) and heading, and keeps the world's gravity-aligned z."""
    Tw = transform_from_quat(gt[:, 4:8], gt[:, 1:4])
    P = interpolate_poses(gt[:, 0], Tw, grid)
    yaw0 = float(yaw_of(P[0, :3, :3]))
    T_map_w = make_transform(rot_z(-yaw0), -(rot_z(-yaw0) @ P[0, :3, 3]))
    P = T_map_w @ P
    lin, ang = velocity_labels(P, DT)
    t_terr, names = terrain
    idx = np.full(len(grid), -1, dtype=np.int64)
    if len(t_terr):
        j = np.searchsorted(t_terr, grid, side="right") - 1
        lut = {c: i for i, c in enumerate(classes)}
        for k in np.flatnonzero(j >= 0):
            idx[k] = lut.get(names[j[k]], -1)
    return {
        "truth.velocity.linear": lin.astype(np.float32),
        "truth.velocity.angular": ang.astype(np.float32),
        "truth.pose.position": P[:, :3, 3].astype(np.float32),
        "truth.pose.orientation": matrix_to_quat(P[:, :3, :3]).astype(np.float32),
        "truth.terrain": idx[:, None],
    }


def label_errors(frames: dict, available: np.ndarray) -> dict:
    """Label error against truth over frames with available velocity labels: forward, lateral
    velocity RMSE (m/s), yaw-rate RMSE (rad/s), and end-point drift (% of true distance)."""
    ok = available[:, MODALITIES.index("velocity_linear")]
    v, vt = frames["observation.velocity.linear"], frames["truth.velocity.linear"]
    q, qt = frames["observation.velocity.angular"], frames["truth.velocity.angular"]

    def yaw_rate(a):
        return 2 * np.arctan2(a[:, 3], a[:, 0]) / DT

    def rmse(x):
        return float(np.sqrt(np.mean(x[ok] ** 2))) if ok.any() else float("nan")

    p, pt = frames["pose.position"], frames["truth.pose.position"]
    dist = float(np.linalg.norm(np.diff(pt, axis=0), axis=1).sum())
    drift = float(np.linalg.norm(p[-1] - pt[-1]))
    return {
        "forward_velocity_rmse": rmse(v[:, 0] - vt[:, 0]),
        "forward_velocity_bias": float(np.mean((v[:, 0] - vt[:, 0])[ok])) if ok.any() else None,
        "lateral_velocity_rmse": rmse(v[:, 1] - vt[:, 1]),
        "vertical_velocity_rmse": rmse(v[:, 2] - vt[:, 2]),
        "yaw_rate_rmse": rmse(yaw_rate(q) - yaw_rate(qt)),
        "endpoint_drift_m": drift,
        "endpoint_drift_pct": 100.0 * drift / dist if dist > 0 else None,
        "true_distance_m": dist,
        "frames_compared": int(ok.sum()),
    }


class NpyFile:
    """A ``.npy`` file read slice by slice: each ``[a:b]`` maps the file, copies the slice and
    unmaps it again, so that the pages of a long episode read once by the writer do not stay
    in this process's memory (as they would through one long-lived ``np.load(mmap_mode)``)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        m = np.load(self.path, mmap_mode="r")
        self.shape, self.dtype = m.shape, m.dtype
        del m

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key) -> np.ndarray:
        m = np.load(self.path, mmap_mode="r")
        out = np.array(m[key])
        del m
        return out


def load_cache(folder: Path, schema: Schema):
    """The ``Episode`` of a finished cache folder (arrays read part by part: ``NpyFile``)."""
    from forestdata.dataset import Episode

    folder = Path(folder)
    meta = json.loads((folder / "episode.json").read_text())
    frames = {k: NpyFile(folder / f"{k}.npy") for k in schema.keys}
    if not schema.with_truth:
        frames = {k: v for k, v in frames.items() if not k.startswith("truth.")}
    keep = ("trajectory", "site", "sources", "start_time", "profile", "settings", "quality")
    return Episode(frames=frames, meta={k: meta[k] for k in keep})
