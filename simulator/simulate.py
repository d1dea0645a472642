"""Simulate trajectories of a site and write one bag per trajectory (the bag contract).

Per trajectory: the driver and the robot dynamics are integrated first (cheap, 200 Hz, kept in
memory), then every sensor message is generated in log-time order and streamed to the bag (a
lidar turn is cast, encoded and written before the next one is cast). Faults (``faults``) are
small objects whose hooks the message writers call at fixed points.

Time: trajectory time ``t`` starts at 0; bag stamps are ``t0 + t`` (unix seconds) with
``t0 = START_TIME + 3600 i + 1e5 (S mod 1000)`` for trajectory ``i`` of seed ``S``.
Random streams: the world depends only on the site preset; trajectory ``i`` of a run with seed
``S`` draws its start pose, driver and sensor noise from independent streams spawned from
``(S, crc32(site name), i)``, so runs are deterministic for a seed.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml
from forestdata.simulator import camera as cam
from forestdata.simulator import lidar as lid
from forestdata.simulator import terrain as T
from forestdata.simulator.bag import FORMATS, BagWriter
from forestdata.simulator.driver import TeleopDriver
from forestdata.simulator.faults import Fault, Streams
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
#: The message streams of a trajectory; messages at the same log time are written in this order.
STREAMS = ("tf", "lidar", "camera", "imu", "cmd", "odom", "truth", "terrain")


@dataclass
class SimSettings:
    """Output format and sensor settings of a run."""

    fmt: str = "ros1"  # "ros1", "ros2" (MCAP) or "ros2-sqlite3" (.db3)
    lidar_mode: str = "packets"  # "packets" or "pointcloud2"
    split_seconds: float | None = None
    lidar: lid.LidarSettings = field(default_factory=lid.LidarSettings)
    camera: cam.CameraSettings = field(default_factory=cam.CameraSettings)
    faults: list[Fault] = field(default_factory=list)  # their hooks apply in list order
    write_camera: bool = True
    write_lidar: bool = True

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise InputError(f"format must be one of {list(FORMATS)}, not {self.fmt!r}")
        if self.lidar_mode not in LIDAR_TOPICS:
            raise InputError(f"lidar must be one of {list(LIDAR_TOPICS)}, not {self.lidar_mode!r}")
        if self.split_seconds is not None and (self.fmt != "ros1" or self.split_seconds <= 0):
            raise InputError("--split-seconds needs --format ros1 and a positive value")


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


@dataclass
class ImuNoise:
    """The IMU's random terms for ``n`` messages (drawn before the values, ``imu_noise``):
    biases ``acc_bias`` (m/s^2) and ``gyro_bias`` (rad/s) with their random walks, white noise
    ``acc_white``, ``gyro_white``, unit normals ``acc_vib``, ``gyro_vib`` scaled by the vibration,
    AHRS errors ``roll``, ``pitch`` (rad) and the yaw drift ``yaw_walk`` (rad); (n, 3) or (n,)."""

    acc_bias: np.ndarray
    gyro_bias: np.ndarray
    acc_white: np.ndarray
    acc_vib: np.ndarray
    gyro_white: np.ndarray
    gyro_vib: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw_walk: np.ndarray

    def rows(self, rows: slice) -> ImuNoise:
        """The terms of messages ``rows``."""
        return ImuNoise(*(getattr(self, f.name)[rows] for f in fields(self)))


def imu_noise(rng: np.random.Generator, n: int) -> ImuNoise:
    """The random terms of ``n`` IMU messages from ``rng`` (always drawn in this order)."""
    dt = 1.0 / IMU_RATE
    acc_bias = 0.05 * rng.standard_normal(3) + np.cumsum(rng.normal(0, 2e-4, (n, 3)), axis=0)
    gyro_bias = 0.002 * rng.standard_normal(3) + np.cumsum(rng.normal(0, 2e-5, (n, 3)), axis=0)
    acc_white, acc_vib = rng.normal(0, 0.03, (n, 3)), rng.standard_normal((n, 3))
    gyro_white, gyro_vib = rng.normal(0, 0.004, (n, 3)), rng.standard_normal((n, 3))
    roll, pitch = rng.normal(0, 0.003, n), rng.normal(0, 0.003, n)
    yaw_walk = np.cumsum(rng.normal(0, 1e-4 * math.sqrt(dt), n))
    return ImuNoise(acc_bias, gyro_bias, acc_white, acc_vib, gyro_white, gyro_vib, roll, pitch,
                    yaw_walk)  # fmt: skip


def imu_values(traj: Trajectory, world: World, times: np.ndarray, noise: ImuNoise):
    """IMU orientation (w,x,y,z), gyro (rad/s) and specific force (m/s^2) in imu_link at
    ``times`` (s) with the random terms ``noise`` (one row per time) and vibration on rough
    ground. ``traj`` must cover ``times`` with 3 samples to spare on each side (central
    differences of central differences)."""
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
    f = f + noise.acc_bias + noise.acc_white + vib[:, None] * noise.acc_vib
    w = w + noise.gyro_bias + noise.gyro_white + 0.05 * vib[:, None] * noise.gyro_vib
    # Orientation from an AHRS: roll/pitch accurate, yaw drifts slowly.
    roll = np.interp(times, traj.t, traj.roll) + noise.roll
    pitch = np.interp(times, traj.t, traj.pitch) + noise.pitch
    yaw = np.interp(times, traj.t, traj.yaw) + noise.yaw_walk
    q = matrix_to_quat(euler_to_matrix(roll, pitch, yaw) @ IMU.rotation)
    return q, w, f


def imu_samples(traj: Trajectory, world: World, times: np.ndarray, rng: np.random.Generator):
    """``imu_values`` at ``times`` with random terms drawn from ``rng``."""
    return imu_values(traj, world, times, imu_noise(rng, len(times)))


@dataclass
class OdomNoise:
    """Wheel odometry's random terms: the wheel radius ``scale`` error and, per message, white
    noise on the forward speed ``v`` (m/s) and yaw rate ``w`` (rad/s)."""

    scale: float
    v: np.ndarray
    w: np.ndarray

    def rows(self, rows: slice) -> OdomNoise:
        return OdomNoise(self.scale, self.v[rows], self.w[rows])


def odom_noise(rng: np.random.Generator, n: int) -> OdomNoise:
    """The random terms of ``n`` wheel odometry messages from ``rng``."""
    scale = 1.0 + 0.01 * rng.standard_normal()
    return OdomNoise(scale, rng.normal(0, 0.005, n), rng.normal(0, 0.005, n))


def _wheel_twist(traj: Trajectory, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward speed (m/s) and yaw rate (rad/s) the wheel speeds say, with the radius error."""
    v = 0.5 * (traj.wheel_left + traj.wheel_right) * scale
    w = (traj.wheel_right - traj.wheel_left) / traj.params.b_eff * scale
    return v, w


def dead_reckoning(traj: Trajectory, scale: float, before: np.ndarray | None = None) -> np.ndarray:
    """Husky's odometry pose ``(x, y, yaw)`` (odom frame, m, rad) at each sample of ``traj``:
    planar dead reckoning from the wheel speeds (wrong under slip); ``before``: ``(t, x, y,
    yaw)`` at the sample before ``traj``'s first (None: ``traj`` starts the trajectory)."""
    v, w = _wheel_twist(traj, scale)
    if before is None:
        dt = np.diff(traj.t, prepend=traj.t[0])
        yaw = np.cumsum(w * dt)
        x = np.cumsum(v * np.cos(yaw) * dt)
        y = np.cumsum(v * np.sin(yaw) * dt)
        return np.stack([x, y, yaw], axis=1)
    dt = np.diff(traj.t, prepend=before[0])
    yaw = np.cumsum(np.concatenate([before[3:], w * dt]))[1:]  # sequential sums, as above
    x = np.cumsum(np.concatenate([before[1:2], v * np.cos(yaw) * dt]))[1:]
    y = np.cumsum(np.concatenate([before[2:3], v * np.sin(yaw) * dt]))[1:]
    return np.stack([x, y, yaw], axis=1)


def odometry_values(traj: Trajectory, track: np.ndarray, times: np.ndarray, noise: OdomNoise):
    """Husky-style wheel odometry at ``times`` from the dead-reckoned ``track`` (one row per
    sample of ``traj``, ``dead_reckoning``): positions (n, 3), quaternions (n, 4), forward
    speed (n,), yaw rate (n,)."""
    v, w = _wheel_twist(traj, noise.scale)
    xs, ys, yaws = (np.interp(times, traj.t, track[:, k]) for k in range(3))
    vs = np.interp(times, traj.t, v) + noise.v
    ws = np.interp(times, traj.t, w) + noise.w
    return np.stack([xs, ys, 0 * xs], axis=1), quat_from_yaw(yaws), vs, ws


def wheel_odometry(traj: Trajectory, times: np.ndarray, rng: np.random.Generator):
    """``odometry_values`` at ``times`` of the whole trajectory, random terms from ``rng``."""
    noise = odom_noise(rng, len(times))
    return odometry_values(traj, dead_reckoning(traj, noise.scale), times, noise)


def _times(duration: float, rate: float, offset: float = 0.0) -> np.ndarray:
    return offset + np.arange(0.0, duration - offset + 1e-9, 1.0 / rate)


def stream_times(duration: float, cmd_t: np.ndarray, s: SimSettings) -> dict[str, np.ndarray]:
    """The message times (trajectory s) of each stream of ``STREAMS`` (``cmd_t``: the commands'
    polls): a lidar scan's is the time of its start (it is logged at its end), every other
    message's is its log time."""
    n_scans = int((duration - 1e-6) // lid.SCAN_PERIOD) if s.write_lidar else 0
    return {
        "tf": np.zeros(1),
        "lidar": np.arange(n_scans) * lid.SCAN_PERIOD,
        "camera": _times(duration, cam.CAMERA_RATE, 0.02) if s.write_camera else np.zeros(0),
        "imu": _times(duration, IMU_RATE, 0.003),
        "cmd": cmd_t,
        "odom": _times(duration, ODOM_RATE, 0.007),
        "truth": _times(duration, TRUTH_RATE),
        "terrain": _times(duration, TERRAIN_RATE),
    }


def event_schedule(times: dict[str, np.ndarray]) -> list[tuple[float, int, str, int]]:
    """Every message of a trajectory as ``(log time s, stream order, stream, index)``, in log
    order; a lidar scan ``k`` is logged at its end, ``(k + 1) * SCAN_PERIOD``."""
    log = dict(times, lidar=(np.arange(len(times["lidar"])) + 1) * lid.SCAN_PERIOD)
    events = [
        (float(t), order, kind, i)
        for order, kind in enumerate(STREAMS)
        for i, t in enumerate(log[kind])
    ]
    events.sort()
    return events


def plan_faults(faults: list[Fault], times: dict[str, np.ndarray]) -> list[Fault]:
    """The faults for one trajectory with stream ``times`` (``Fault.plan``; the drops are the
    unplanned faults')."""

    def dropped(sensor: str, t: float) -> bool:
        return any(f.drops(sensor, t) for f in faults)

    streams = Streams(times, dropped)
    return [f.plan(streams) for f in faults]


@dataclass
class Signals:
    """The sensor values sampled from the true motion before the messages are written:
    ``imu_q`` (n, 4) w,x,y,z, ``imu_w`` (n, 3) rad/s, ``imu_f`` (n, 3) m/s^2 in imu_link;
    wheel odometry ``od_p`` (n, 3) m, ``od_q`` (n, 4), ``od_v`` m/s, ``od_w`` rad/s in odom;
    ground truth ``gt_p`` (n, 3) m and ``gt_q`` (n, 4) in world, ``gt_v`` (n, 3) m/s and
    ``gt_w`` (n, 3) rad/s in base_link; ``terrain``: the terrain class of each terrain message.
    ``first``: the stream index of each stream's row 0 (absent: 0)."""

    imu_q: np.ndarray
    imu_w: np.ndarray
    imu_f: np.ndarray
    od_p: np.ndarray
    od_q: np.ndarray
    od_v: np.ndarray
    od_w: np.ndarray
    gt_p: np.ndarray
    gt_q: np.ndarray
    gt_v: np.ndarray
    gt_w: np.ndarray
    terrain: np.ndarray
    first: dict[str, int] = field(default_factory=dict)

    def row(self, stream: str, i: int) -> int:
        """The row of message ``i`` of ``stream``."""
        return i - self.first.get(stream, 0)


@dataclass
class Noise:
    """The random terms of a trajectory's IMU and wheel odometry messages."""

    imu: ImuNoise
    odom: OdomNoise


def draw_noise(times: dict[str, np.ndarray], rngs: dict[str, np.random.Generator]) -> Noise:
    """The random terms of the IMU and odometry messages at ``times`` (from ``rngs["imu"]``,
    ``rngs["odom"]``)."""
    return Noise(
        imu_noise(rngs["imu"], len(times["imu"])), odom_noise(rngs["odom"], len(times["odom"]))
    )


def sample_signals(
    traj: Trajectory,
    world: World,
    times: dict[str, np.ndarray],
    noise: Noise,
    track: np.ndarray | None = None,
) -> Signals:
    """The IMU, wheel odometry and ground truth at their message ``times`` (one row of
    ``noise`` per time); ``track``: the odometry's dead reckoning at ``traj``'s samples
    (None: ``traj`` is the whole trajectory)."""
    imu_q, imu_w, imu_f = imu_values(traj, world, times["imu"], noise.imu)
    if track is None:
        track = dead_reckoning(traj, noise.odom.scale)
    od_p, od_q, od_v, od_w = odometry_values(traj, track, times["odom"], noise.odom)
    gt_t = times["truth"]
    gt_p, gt_r = traj.interp(gt_t)
    v_world = traj.velocity_world()
    v_gt = np.stack([np.interp(gt_t, traj.t, v_world[:, k]) for k in range(3)], axis=1)
    w_body = traj.body_rates()
    ter_t = times["terrain"]
    return Signals(
        imu_q=imu_q,
        imu_w=imu_w,
        imu_f=imu_f,
        od_p=od_p,
        od_q=od_q,
        od_v=od_v,
        od_w=od_w,
        gt_p=gt_p,
        gt_q=matrix_to_quat(gt_r),
        gt_v=np.einsum("nji,nj->ni", gt_r, v_gt),  # world -> base_link
        gt_w=np.stack([np.interp(gt_t, traj.t, w_body[:, k]) for k in range(3)], axis=1),
        terrain=traj.terrain[np.interp(ter_t, traj.t, np.arange(len(traj.t))).round().astype(int)],
    )


class MessageWriter:
    """Writes the messages of one trajectory to ``writer``: one method per stream of
    ``STREAMS``, called with the message's log time ``t`` (trajectory s) and index ``i``, that
    returns the bytes written or ``None`` when a fault drops it. Log stamps are ``t0 + t``
    (unix s); the faults' hooks apply as ``faults``' module docstring says."""

    def __init__(
        self,
        writer: BagWriter,
        world: World,
        traj: Trajectory,
        signals: Signals,
        rngs: dict[str, np.random.Generator],
        settings: SimSettings,
        faults: list[Fault],
        t0: float,
    ) -> None:
        self.writer, self.m = writer, writer.msgs
        self.world, self.traj, self.sig, self.rngs = world, traj, signals, rngs
        self.s, self.faults, self.t0 = settings, faults, t0
        self.lidar_topic, _ = LIDAR_TOPICS[settings.lidar_mode]

    def _dropped(self, sensor: str, t: float) -> bool:
        return any(f.drops(sensor, t) for f in self.faults)

    def _stamp(self, sensor: str, i: int, t: float, stamp: float) -> float:
        for f in self.faults:
            stamp = f.stamp(sensor, i, t, stamp)
        return stamp

    def _emit(self, sensor: str, i: int, topic: str, t: float, msg, latched: bool = False) -> int:
        data = self.writer.serialize(topic, msg)
        for f in self.faults:
            data = f.serialized(sensor, i, data)
        return self.writer.write(topic, self.t0 + t, msg, latched=latched, raw=data)

    def tf(self, t: float, i: int) -> int:
        msg = self.m.tf_static(self.t0 + t, EXTRINSICS, "/tf_static")
        return self._emit("tf", i, "/tf_static", t, msg, latched=True)

    def lidar(self, t: float, i: int) -> int | None:
        """Scan ``i``: cast over ``[i, i + 1) * SCAN_PERIOD`` (even if dropped: the random
        stream stays), logged at its end; its stamps are on its clock at its start."""
        t_start = i * lid.SCAN_PERIOD
        scan = lid.cast_scan(self.world, self.traj, i, self.rngs["lidar"], self.s.lidar)
        if self._dropped("lidar", t_start):
            return None
        t_clock = self._stamp("lidar", i, t_start, self.t0)  # the stamps' clock (unix s)
        topic = self.lidar_topic
        if self.s.lidar_mode == "packets":
            packets = lid.encode_packets(scan, t_clock)
            msg = self.m.velodyne_scan(t_clock + scan.stamp, packets, topic)
        else:
            msg = self.m.pointcloud2(t_clock + scan.stamp, scan.points(), topic)
        return self._emit("lidar", i, topic, t, msg)

    def camera(self, t: float, i: int) -> int | None:
        """Frame ``i``: rendered (even if dropped: the random stream stays), JPEG-encoded."""
        rng = self.rngs["camera"]
        night = any(f.dark(t) for f in self.faults)
        img, _ = cam.render(self.world, self.traj, t, rng, self.s.camera, night=night)
        for f in self.faults:
            img = f.image(img, t, rng)
        if self._dropped("camera", t):
            return None
        jpeg = cam.encode_jpeg(img, self.s.camera.jpeg_quality)
        for f in self.faults:
            jpeg = f.jpeg(jpeg, i, rng)
        topic = "/camera/image_raw/compressed"
        header = self._stamp("camera", i, t, self.t0 + t)
        return self._emit("camera", i, topic, t, self.m.compressed_image(header, jpeg, topic))

    def imu(self, t: float, i: int) -> int | None:
        if self._dropped("imu", t):
            return None
        header = self._stamp("imu", i, t, self.t0 + t)
        r = self.sig.row("imu", i)
        rate, force = self.sig.imu_w[r], self.sig.imu_f[r]
        for f in self.faults:
            rate, force = f.imu(rate, force, t)
        msg = self.m.imu(header, self.sig.imu_q[r], rate, force, "/imu/data")
        return self._emit("imu", i, "/imu/data", t, msg)

    def cmd(self, t: float, i: int) -> int | None:
        if self._dropped("cmd", t):
            return None
        return self._emit(
            "cmd", i, "/cmd_vel", t, self.m.twist(self.traj.cmd_v[i], self.traj.cmd_w[i])
        )

    def odom(self, t: float, i: int) -> int | None:
        if self._dropped("odom", t):
            return None
        topic, sig, r = "/husky_velocity_controller/odom", self.sig, self.sig.row("odom", i)
        header = self._stamp("odom", i, t, self.t0 + t)
        twist = ((sig.od_v[r], 0, 0), (0, 0, sig.od_w[r]))
        msg = self.m.odometry(
            header, "odom", "base_link", sig.od_p[r], sig.od_q[r], *twist, topic, 1e-3
        )
        return self._emit("odom", i, topic, t, msg)

    def truth(self, t: float, i: int) -> int:
        topic, sig, stamp, r = "/ground_truth/odom", self.sig, self.t0 + t, self.sig.row("truth", i)
        msg = self.m.odometry(
            stamp, "world", "base_link", sig.gt_p[r], sig.gt_q[r], sig.gt_v[r], sig.gt_w[r], topic
        )
        return self._emit("truth", i, topic, t, msg)

    def terrain(self, t: float, i: int) -> int:
        name = T.TERRAIN_NAMES[int(self.sig.terrain[self.sig.row("terrain", i)])]
        return self._emit("terrain", i, "/ground_truth/terrain", t, self.m.string(name))


def start_time(seed: int, index: int) -> float:
    """The unix time (s) of trajectory time 0 of trajectory ``index`` of a run with ``seed``."""
    return START_TIME + 3600.0 * index + 1e5 * (seed % 1000)


def bag_topics(s: SimSettings) -> dict[str, str]:
    """The topics (topic -> msgtype) of a trajectory's bag with settings ``s``."""
    lidar_topic, lidar_type = LIDAR_TOPICS[s.lidar_mode]
    return {lidar_topic: lidar_type, **TOPICS_COMMON} if s.write_lidar else dict(TOPICS_COMMON)


def _progress_bar(duration: float, desc: str, show: bool):
    """A bar of the seconds simulated (counts tenths of a second, shown as seconds)."""
    from tqdm import tqdm

    return tqdm(
        total=round(duration * 10),
        unit_scale=0.1,
        desc=desc,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s simulated "
        "[{elapsed}<{remaining}]",
        disable=not show,
    )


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
    s = settings or SimSettings()
    world = build_world(site)
    rngs = trajectory_rngs(seed, site.name, index)
    traj = simulate_drive(world, duration, seed, index)
    stem = f"{site.name}_{index:02d}"
    t0 = start_time(seed, index)
    writer = BagWriter(Path(out_dir), stem, s.fmt, bag_topics(s), s.split_seconds)
    times = stream_times(duration, traj.cmd_t, s)
    faults = plan_faults(s.faults, times)
    signals = sample_signals(traj, world, times, draw_noise(times, rngs))
    out = MessageWriter(writer, world, traj, signals, rngs, s, faults, t0)
    counts: dict[str, int] = {}
    total = 0
    bar = _progress_bar(duration, f"{stem}{label}", progress)
    for t, _, kind, i in event_schedule(times):
        if kind == "terrain":  # 10 Hz, always written
            bar.update(min(round(t * 10), bar.total) - bar.n)
        written = getattr(out, kind)(t, i)
        if written is not None:
            total += written
            counts[kind] = counts.get(kind, 0) + 1
    bar.update(bar.total - bar.n)
    bar.close()
    paths = writer.close()
    for f in faults:
        f.finish(paths, rngs["lidar"])
    return TrajectoryResult(
        name=f"{site.name}-{index:02d}",
        site=site.name,
        paths=paths,
        trajectory=traj,
        start_time=t0,
        bytes_written=total,
        counts=counts,
    )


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
