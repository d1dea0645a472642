"""Simulate trajectories of a site and write one bag per trajectory (the bag contract).

Per trajectory: the driver and the robot dynamics are integrated first (cheap, 200 Hz, kept in
memory), then every sensor message is generated in log-time order and streamed to the bag (a
lidar turn is cast, encoded and written before the next one is cast).

Time: trajectory time ``t`` starts at 0; bag stamps are ``t0 + t`` (unix seconds) with
``t0 = START_TIME + 3600 i + 1e5 (S mod 1000)`` for trajectory ``i`` of seed ``S``.
Random streams: the world depends only on the site preset; trajectory ``i`` of a run with seed
``S`` draws its start pose, driver and sensor noise from independent streams spawned from
``(S, crc32(site name), i)``, so runs are deterministic for a seed.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from forestdata.simulator import camera as cam
from forestdata.simulator import lidar as lid
from forestdata.simulator import terrain as T
from forestdata.simulator.bag import FORMATS, BagWriter
from forestdata.simulator.driver import TeleopDriver
from forestdata.simulator.rig import EXTRINSICS, IMU
from forestdata.simulator.robot import (
    CommandSource,
    RobotParams,
    Trajectory,
    euler_to_matrix,
    free_start,
    simulate_motion,
)
from forestdata.simulator.world import SiteConfig, World, build_world, load_site

from forestdata.errors import InputError
from forestdata.geometry import matrix_to_quat, quat_from_yaw

IMU_RATE = 100.0
ODOM_RATE = 50.0
TRUTH_RATE = 100.0
TERRAIN_RATE = 10.0
START_TIME = 1_700_000_000.0  # unix s of trajectory 0 (a fixed date keeps runs deterministic)
ABSURD_OFFSET = 3e8  # s: the ``absurd_stamp`` fault (about 9.5 years ahead; fits int32 seconds)
CORRUPT_BLOCK = 4096  # bytes of one ``corrupt_blocks`` block

TOPICS_COMMON = {
    "/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/cmd_vel": "geometry_msgs/msg/Twist",
    "/husky_velocity_controller/odom": "nav_msgs/msg/Odometry",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/ground_truth/odom": "nav_msgs/msg/Odometry",
    "/ground_truth/terrain": "std_msgs/msg/String",
}
LIDAR_TOPICS = {
    "packets": ("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan"),
    "pointcloud2": ("/velodyne_points", "sensor_msgs/msg/PointCloud2"),
}
#: Sensors whose header stamps a ``clock_offset`` / ``clock_drift`` fault moves.
CLOCK_SENSORS = ("lidar", "camera", "imu", "odom")
#: Sensor names usable in dropout windows, and the topics they silence.
MODALITY_TOPICS = {
    "lidar": ("/velodyne_packets", "/velodyne_points"),
    "camera": ("/camera/image_raw/compressed",),
    "imu": ("/imu/data",),
    "odom": ("/husky_velocity_controller/odom",),
    "cmd": ("/cmd_vel",),
}


@dataclass(frozen=True)
class Window:
    """A time window ``[start, end)`` in trajectory seconds."""

    start: float
    end: float

    def __contains__(self, t: float) -> bool:
        return self.start <= t < self.end


@dataclass
class Faults:
    """Faults injected on demand (for testing the converter).

    ``dropouts``: modality name (a key of ``MODALITY_TOPICS``) -> windows without messages.
    ``night``: windows where the camera sees a dark, noisy scene; ``blackout``: windows of black
    frames (lens covered; the messages are still sent). ``truncate``: cut the last
    bag file short, as a power loss leaves it: a ROS 1 bag in the middle of the data of the
    chunk at 80 % of the file (the index at its end lost), a ROS 2 MCAP file at 80 % (its
    summary and footer lost). ``corrupt``: one lidar message with truncated serialized bytes
    and one camera message whose JPEG bytes are garbage, both near the middle of the
    trajectory. ``corrupt_blocks``: that many 4 KiB blocks of the first bag file overwritten by
    random bytes, spread over its middle (35 % to 65 % of the file; a disk fault).
    ``absurd_stamp``: one lidar scan (header and packet stamps) and one IMU message stamped
    ``ABSURD_OFFSET`` s ahead, the messages before and after them on the clock.
    ``nan_imu``: windows where the IMU's messages carry NaN rate and acceleration (a driver
    fault; the messages are still sent, their orientation kept).
    ``clock_offset``: sensor (a name of ``CLOCK_SENSORS``) -> s added to its header stamps (a
    sensor on its own clock; the log times stay); ``clock_drift``: sensor -> s per s of
    trajectory time added likewise (a drifting clock, 0 at the start). A lidar scan's shift
    is the one at its start, for all its stamps (header, packets, points).
    """

    dropouts: dict[str, list[Window]] = field(default_factory=dict)
    night: list[Window] = field(default_factory=list)
    blackout: list[Window] = field(default_factory=list)
    truncate: bool = False
    corrupt: bool = False
    corrupt_blocks: int = 0
    absurd_stamp: bool = False
    nan_imu: list[Window] = field(default_factory=list)
    clock_offset: dict[str, float] = field(default_factory=dict)
    clock_drift: dict[str, float] = field(default_factory=dict)

    def dropped(self, modality: str, t: float) -> bool:
        return any(t in w for w in self.dropouts.get(modality, ()))

    def clock(self, sensor: str, t: float) -> float:
        """s added to the header stamps of ``sensor`` at trajectory time ``t`` (s)."""
        return self.clock_offset.get(sensor, 0.0) + self.clock_drift.get(sensor, 0.0) * t


@dataclass
class SimSettings:
    """Output format and sensor settings of a run."""

    fmt: str = "ros1"  # "ros1", "ros2" (MCAP) or "ros2-sqlite3" (.db3)
    lidar_mode: str = "packets"  # "packets" or "pointcloud2"
    split_seconds: float | None = None
    lidar: lid.LidarSettings = field(default_factory=lid.LidarSettings)
    camera: cam.CameraSettings = field(default_factory=cam.CameraSettings)
    faults: Faults = field(default_factory=Faults)
    write_camera: bool = True
    write_lidar: bool = True

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise InputError(f"format must be one of {list(FORMATS)}, not {self.fmt!r}")
        if self.lidar_mode not in LIDAR_TOPICS:
            raise InputError(f"lidar must be one of {list(LIDAR_TOPICS)}, not {self.lidar_mode!r}")
        if self.split_seconds is not None and (self.fmt != "ros1" or self.split_seconds <= 0):
            raise InputError("--split-seconds needs --format ros1 and a positive value")
        for name in self.faults.dropouts:
            if name not in MODALITY_TOPICS:
                raise InputError(
                    f"unknown dropout modality {name!r}; known: {list(MODALITY_TOPICS)}"
                )
        for name in (*self.faults.clock_offset, *self.faults.clock_drift):
            if name not in CLOCK_SENSORS:
                raise InputError(f"unknown clock fault sensor {name!r}; known: {CLOCK_SENSORS}")


@dataclass
class TrajectoryResult:
    """What one simulated trajectory produced: bag files, the true motion, figures."""

    name: str
    site: str
    paths: list[Path]
    trajectory: Trajectory
    start_time: float
    bytes_written: int
    counts: dict[str, int]


def trajectory_rngs(seed: int, site: str, index: int) -> dict[str, np.random.Generator]:
    """Independent random streams of one trajectory (see the module docstring)."""
    ss = np.random.SeedSequence([int(seed), zlib.crc32(site.encode()), int(index)])
    names = ("start", "driver", "robot", "lidar", "camera", "imu", "odom")
    return {n: np.random.default_rng(s) for n, s in zip(names, ss.spawn(len(names)), strict=True)}


def simulate_drive(
    world: World, duration: float, seed: int, index: int, params: RobotParams | None = None
) -> Trajectory:
    """The true motion of trajectory ``index`` (driver + dynamics, no sensors)."""
    rngs = trajectory_rngs(seed, world.site.name, index)
    start = free_start(world, rngs["start"])
    driver = TeleopDriver(world, rngs["driver"])
    return simulate_motion(world, duration, start, CommandSource(driver), rngs["robot"], params)


def imu_samples(traj: Trajectory, world: World, times: np.ndarray, rng: np.random.Generator):
    """IMU orientation (w,x,y,z), gyro (rad/s) and specific force (m/s^2) in imu_link at
    ``times`` (s), with white noise, slowly wandering biases and vibration on rough ground."""
    rot = traj.rotations()
    pos = traj.position() + rot @ np.asarray(IMU.translation)
    vel = np.gradient(pos, traj.t, axis=0)
    acc = np.gradient(vel, traj.t, axis=0)
    f_world = acc + np.array([0.0, 0.0, 9.81])
    f_body = np.einsum("nji,nj->ni", rot, f_world)  # R^T f
    w_body = traj.body_rates()
    idx = np.clip(np.searchsorted(traj.t, times), 0, len(traj.t) - 1)
    f = np.stack([np.interp(times, traj.t, f_body[:, k]) for k in range(3)], axis=1)
    w = np.stack([np.interp(times, traj.t, w_body[:, k]) for k in range(3)], axis=1)
    speed = np.hypot(np.gradient(traj.x, traj.t), np.gradient(traj.y, traj.t))[idx]
    rough = world.bump.ravel()[world.cell_index(traj.x[idx], traj.y[idx])]
    vib = (0.15 + 2.0 * np.clip(rough / 0.1, 0, 1)) * speed
    n = len(times)
    dt = 1.0 / IMU_RATE
    acc_bias = 0.05 * rng.standard_normal(3) + np.cumsum(rng.normal(0, 2e-4, (n, 3)), axis=0)
    gyro_bias = 0.002 * rng.standard_normal(3) + np.cumsum(rng.normal(0, 2e-5, (n, 3)), axis=0)
    f = f + acc_bias + rng.normal(0, 0.03, (n, 3)) + vib[:, None] * rng.standard_normal((n, 3))
    w = (
        w
        + gyro_bias
        + rng.normal(0, 0.004, (n, 3))
        + 0.05 * vib[:, None] * rng.standard_normal((n, 3))
    )
    # Orientation from an AHRS: roll/pitch accurate, yaw drifts slowly.
    roll = np.interp(times, traj.t, traj.roll) + rng.normal(0, 0.003, n)
    pitch = np.interp(times, traj.t, traj.pitch) + rng.normal(0, 0.003, n)
    yaw = np.interp(times, traj.t, traj.yaw) + np.cumsum(rng.normal(0, 1e-4 * math.sqrt(dt), n))
    q = matrix_to_quat(euler_to_matrix(roll, pitch, yaw) @ IMU.rotation)
    return q, w, f


def wheel_odometry(traj: Trajectory, times: np.ndarray, rng: np.random.Generator):
    """Husky-style wheel odometry (planar dead reckoning from the wheel speeds; wrong under slip)
    at ``times``: positions (n, 3), quaternions (n, 4), forward speed (n,), yaw rate (n,)."""
    b_eff = traj.params.b_eff
    scale = 1.0 + 0.01 * rng.standard_normal()  # wheel radius error
    v = 0.5 * (traj.wheel_left + traj.wheel_right) * scale
    w = (traj.wheel_right - traj.wheel_left) / b_eff * scale
    dt = np.diff(traj.t, prepend=traj.t[0])
    yaw = np.cumsum(w * dt)
    x = np.cumsum(v * np.cos(yaw) * dt)
    y = np.cumsum(v * np.sin(yaw) * dt)
    xs, ys, yaws = (np.interp(times, traj.t, a) for a in (x, y, yaw))
    vs = np.interp(times, traj.t, v) + rng.normal(0, 0.005, len(times))
    ws = np.interp(times, traj.t, w) + rng.normal(0, 0.005, len(times))
    return np.stack([xs, ys, 0 * xs], axis=1), quat_from_yaw(yaws), vs, ws


def _first_kept(times: np.ndarray, modality: str, faults: Faults) -> int:
    """Index of the first message at or after the middle of ``times`` not in a dropout."""
    for i in range(len(times) // 2, len(times)):
        if not faults.dropped(modality, float(times[i])):
            return i
    return -1


def _times(duration: float, rate: float, offset: float = 0.0) -> np.ndarray:
    return offset + np.arange(0.0, duration - offset + 1e-9, 1.0 / rate)


def simulate_trajectory(
    out_dir: Path,
    site: SiteConfig,
    index: int,
    duration: float,
    seed: int,
    settings: SimSettings | None = None,
    progress: bool = False,
    label: str = "",
) -> TrajectoryResult:
    """Simulate trajectory ``index`` of ``site`` for ``duration`` s and write its bag(s).
    ``progress``: a bar of the seconds simulated on stderr (``label`` after the name)."""
    from tqdm import tqdm

    s = settings or SimSettings()
    world = build_world(site)
    rngs = trajectory_rngs(seed, site.name, index)
    traj = simulate_drive(world, duration, seed, index)
    stem = f"{site.name}_{index:02d}"
    t0 = START_TIME + 3600.0 * index + 1e5 * (seed % 1000)
    lidar_topic, lidar_type = LIDAR_TOPICS[s.lidar_mode]
    topics = dict(TOPICS_COMMON)
    if s.write_lidar:
        topics = {lidar_topic: lidar_type, **topics}
    writer = BagWriter(Path(out_dir), stem, s.fmt, topics, s.split_seconds)
    m = writer.msgs
    faults = s.faults

    # Event schedule: (log time, order, kind, payload). Lidar turns are logged at their end.
    events: list[tuple[float, int, str, int]] = [(0.0, 0, "tf", 0)]
    n_scans = int((duration - 1e-6) // lid.SCAN_PERIOD) if s.write_lidar else 0
    events += [((k + 1) * lid.SCAN_PERIOD, 1, "lidar", k) for k in range(n_scans)]
    cam_t = _times(duration, cam.CAMERA_RATE, 0.02) if s.write_camera else np.zeros(0)
    events += [(float(t), 2, "camera", i) for i, t in enumerate(cam_t)]
    imu_t = _times(duration, IMU_RATE, 0.003)
    events += [(float(t), 3, "imu", i) for i, t in enumerate(imu_t)]
    events += [(float(t), 4, "cmd", i) for i, t in enumerate(traj.cmd_t)]
    odom_t = _times(duration, ODOM_RATE, 0.007)
    events += [(float(t), 5, "odom", i) for i, t in enumerate(odom_t)]
    gt_t = _times(duration, TRUTH_RATE)
    events += [(float(t), 6, "truth", i) for i, t in enumerate(gt_t)]
    ter_t = _times(duration, TERRAIN_RATE)
    events += [(float(t), 7, "terrain", i) for i, t in enumerate(ter_t)]
    events.sort()

    imu_q, imu_w, imu_f = imu_samples(traj, world, imu_t, rngs["imu"])
    od_p, od_q, od_v, od_w = wheel_odometry(traj, odom_t, rngs["odom"])
    gt_p, gt_r = traj.interp(gt_t)
    gt_q = matrix_to_quat(gt_r)
    v_world = traj.velocity_world()
    v_gt = np.stack([np.interp(gt_t, traj.t, v_world[:, k]) for k in range(3)], axis=1)
    v_gt_body = np.einsum("nji,nj->ni", gt_r, v_gt)
    w_body = traj.body_rates()
    w_gt = np.stack([np.interp(gt_t, traj.t, w_body[:, k]) for k in range(3)], axis=1)
    ter_idx = np.interp(ter_t, traj.t, np.arange(len(traj.t))).round().astype(int)
    # the corrupted messages: the first ones written after the middle of the trajectory
    scan_starts = np.arange(n_scans) * lid.SCAN_PERIOD
    corrupt_scan = _first_kept(scan_starts, "lidar", faults) if faults.corrupt else -1
    corrupt_frame = _first_kept(cam_t, "camera", faults) if faults.corrupt else -1
    # the absurd stamps: a few messages later (not the corrupted ones)
    absurd_scan = _first_kept(scan_starts[3:], "lidar", faults) + 3 if faults.absurd_stamp else -1
    absurd_imu = _first_kept(imu_t[7:], "imu", faults) + 7 if faults.absurd_stamp else -1
    counts: dict[str, int] = {}
    total = 0
    bar = tqdm(  # counts tenths of a second, shown as seconds
        total=round(duration * 10),
        unit_scale=0.1,
        desc=f"{stem}{label}",
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s simulated "
        "[{elapsed}<{remaining}]",
        disable=not progress,
    )

    for t, _, kind, i in events:
        stamp = t0 + t
        if kind == "terrain":  # 10 Hz, always written
            bar.update(min(round(t * 10), bar.total) - bar.n)
        if kind == "tf":
            total += writer.write(
                "/tf_static", stamp, m.tf_static(stamp, EXTRINSICS, "/tf_static"), latched=True
            )
        elif kind == "lidar":
            t_start = i * lid.SCAN_PERIOD
            scan = lid.cast_scan(world, traj, i, rngs["lidar"], s.lidar)
            if faults.dropped("lidar", t_start):
                continue
            t_clock = t0 + (ABSURD_OFFSET if i == absurd_scan else 0.0)  # the stamps' clock
            t_clock += faults.clock("lidar", t_start)
            if s.lidar_mode == "packets":
                packets = lid.encode_packets(scan, t_clock)
                msg = m.velodyne_scan(t_clock + scan.stamp, packets, lidar_topic)
            else:
                msg = m.pointcloud2(t_clock + scan.stamp, scan.points(), lidar_topic)
            raw = None
            if i == corrupt_scan:
                raw = writer._serialize(msg, lidar_type)
                raw = raw[: len(raw) // 2]
            total += writer.write(lidar_topic, stamp, msg, raw=raw)
        elif kind == "camera":
            night = any(t in w for w in faults.night)
            img, _ = cam.render(world, traj, t, rngs["camera"], s.camera, night=night)
            if any(t in w for w in faults.blackout):
                img = (rngs["camera"].random(img.shape) < 0.01).astype(np.uint8) * 40
            if faults.dropped("camera", t):
                continue
            jpeg = cam.encode_jpeg(img, s.camera.jpeg_quality)
            if i == corrupt_frame:
                jpeg = bytes(rngs["camera"].integers(0, 256, len(jpeg), dtype=np.uint8))
            topic = "/camera/image_raw/compressed"
            header = stamp + faults.clock("camera", t)
            total += writer.write(topic, stamp, m.compressed_image(header, jpeg, topic))
        elif kind == "imu":
            if faults.dropped("imu", t):
                continue
            imu_stamp = stamp + (ABSURD_OFFSET if i == absurd_imu else 0.0)
            imu_stamp += faults.clock("imu", t)
            rate, force = imu_w[i], imu_f[i]
            if any(t in window for window in faults.nan_imu):
                rate, force = np.full(3, np.nan), np.full(3, np.nan)
            msg = m.imu(imu_stamp, imu_q[i], rate, force, "/imu/data")
            total += writer.write("/imu/data", stamp, msg)
        elif kind == "cmd":
            if faults.dropped("cmd", t):
                continue
            total += writer.write("/cmd_vel", stamp, m.twist(traj.cmd_v[i], traj.cmd_w[i]))
        elif kind == "odom":
            if faults.dropped("odom", t):
                continue
            topic = "/husky_velocity_controller/odom"
            msg = m.odometry(
                stamp + faults.clock("odom", t),
                "odom",
                "base_link",
                od_p[i],
                od_q[i],
                (od_v[i], 0, 0),
                (0, 0, od_w[i]),
                topic,
                1e-3,
            )
            total += writer.write(topic, stamp, msg)
        elif kind == "truth":
            topic = "/ground_truth/odom"
            msg = m.odometry(
                stamp, "world", "base_link", gt_p[i], gt_q[i], v_gt_body[i], w_gt[i], topic
            )
            total += writer.write(topic, stamp, msg)
        elif kind == "terrain":
            name = T.TERRAIN_NAMES[int(traj.terrain[ter_idx[i]])]
            total += writer.write("/ground_truth/terrain", stamp, m.string(name))
        counts[kind] = counts.get(kind, 0) + 1
    bar.update(bar.total - bar.n)
    bar.close()
    paths = writer.close()
    if faults.corrupt_blocks and paths:
        _overwrite_blocks(_data_file(paths[0]), faults.corrupt_blocks, rngs["lidar"])
    if faults.truncate and paths:
        _truncate(_data_file(paths[-1]))
    return TrajectoryResult(
        name=f"{site.name}-{index:02d}",
        site=site.name,
        paths=paths,
        trajectory=traj,
        start_time=t0,
        bytes_written=total,
        counts=counts,
    )


def _data_file(path: Path) -> Path:
    """The file holding a bag's messages: the ROS 1 bag, or a ROS 2 folder's last MCAP or
    sqlite3 file."""
    return path if path.is_file() else sorted([*path.glob("*.mcap"), *path.glob("*.db3")])[-1]


def _truncate(path: Path) -> None:
    """Cut a bag file short as a power loss leaves it: a ROS 1 bag in the middle of the data
    of the chunk at 80 % of the file (so its last chunk is incomplete and its index lost), any
    other file at 80 %."""
    size = path.stat().st_size
    cut = int(size * 0.8)
    if path.suffix == ".bag":
        from rosbags.rosbag1 import Reader

        with Reader(path) as reader:
            chunks = sorted(reader.chunks.values(), key=lambda c: c.datapos)
        before = [c for c in chunks if c.datapos <= cut] or chunks[:1]
        cut = before[-1].datapos + before[-1].datasize // 2
    with open(path, "r+b") as fh:
        fh.truncate(cut)


def _overwrite_blocks(path: Path, n: int, rng: np.random.Generator) -> None:
    """Overwrite ``n`` blocks of ``CORRUPT_BLOCK`` bytes of ``path`` with random bytes, at
    positions spread evenly over 35 % to 65 % of the file."""
    size = path.stat().st_size
    with open(path, "r+b") as fh:
        for f in np.linspace(0.35, 0.65, n):
            fh.seek(int(f * size))
            fh.write(rng.integers(0, 256, CORRUPT_BLOCK, dtype=np.uint8).tobytes())


def simulate_site(
    out_dir: str | Path,
    site: str | SiteConfig,
    n: int | None = None,
    minutes: float | None = None,
    seed: int = 0,
    settings: SimSettings | None = None,
    first_index: int = 0,
    jobs: int = 1,
    progress: bool = False,
) -> list[Path]:
    """Simulate ``n`` trajectories (default: the preset's) of ``minutes`` each (default: the
    preset's) and write their bags plus ``sites.yaml`` into ``out_dir``; returns the bag paths
    (files for ROS 1, folders for ROS 2). ``jobs`` > 1 simulates trajectories in parallel
    processes (same output: every trajectory has its own random streams). ``progress``: on
    stderr, the seconds simulated of each trajectory (one process) or the trajectories done
    (parallel processes)."""
    cfg = site if isinstance(site, SiteConfig) else load_site(site)
    n = cfg.trajectories if n is None else n
    minutes = cfg.minutes if minutes is None else minutes
    if n < 1 or minutes <= 0:
        raise InputError(
            f"need at least one trajectory of positive length, got n={n}, minutes={minutes}"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    index_file = out / "sites.yaml"
    entries = yaml.safe_load(index_file.read_text()) if index_file.exists() else {}
    entries = entries or {}
    indices = list(range(first_index, first_index + n))
    args = [(out, cfg, i, minutes * 60.0, seed, settings) for i in indices]
    if jobs > 1 and n > 1:
        from concurrent.futures import as_completed

        from tqdm import tqdm

        from forestdata.workers import worker_pool, worker_result

        bar = tqdm(total=n, desc=f"{cfg.name}: trajectories", unit="traj", disable=not progress)
        with worker_pool(min(jobs, n)) as pool:  # spawned: never a fork of a threaded process
            futures = {pool.submit(_simulate_one, a): k for k, a in enumerate(args)}
            done: dict[int, TrajectoryResult] = {}
            for fut in as_completed(futures):
                done[futures[fut]] = worker_result(fut, f"{cfg.name}: trajectory {futures[fut]}")
                bar.update(1)
        bar.close()
        results = [done[k] for k in range(n)]
    else:
        results = [
            simulate_trajectory(*a, progress=progress, label=f" ({k + 1}/{n})")
            for k, a in enumerate(args)
        ]
    paths: list[Path] = []
    for i, res in zip(indices, results, strict=True):
        paths += res.paths
        entries[f"{cfg.name}_{i:02d}"] = {"site": cfg.name, "trajectory": res.name}
    index_file.write_text(yaml.safe_dump(entries, sort_keys=True))
    return paths


def _simulate_one(args: tuple) -> TrajectoryResult:
    return simulate_trajectory(*args)
