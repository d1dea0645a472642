"""Small synthetic bags for the conversion tests, written with rosbags (ROS 1 or ROS 2).

A robot drives over a gently undulating ground with tree trunks; a 16-beam lidar (PointCloud2
with per-point times, ray-cast against the ground and the trunks while the robot moves), an
IMU (specific force incl. gravity, gyro), commands, wheel odometry, a JPEG camera, static
transforms and ground truth. Kept small (a few thousand points a scan) so tests stay fast.
The tests in this file check the writer itself; other test files import ``write_bag``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forestdata.geometry import make_transform, matrix_to_quat, so3_exp

LIDAR_IN_BASE = np.array([0.1, 0.0, 0.6])  # m, lidar 0.6 m above base, 0.1 m forward
IMU_IN_BASE = np.array([-0.1, 0.05, 0.2])
# IMU mounted yawed by 90 degrees: the converter must rotate its data into base
IMU_ROT = so3_exp(np.array([0.0, 0.0, np.pi / 2]))
_rng = np.random.default_rng(7)
TREES = np.concatenate([_rng.uniform([-20, -20], [35, 20], size=(70, 2))])
TREES = TREES[np.linalg.norm(TREES, axis=1) > 2.0]  # none on the start position


def ground(x, y):
    return 0.15 * np.sin(0.35 * x) + 0.1 * np.cos(0.5 * y) + 0.02 * x


@dataclass
class Motion:
    """Base trajectory: forward speed v(t) (m/s) and yaw rate w(t) (rad/s) on the ground."""

    v: float = 0.8
    w: float = 0.15
    still: float = 1.0  # s standing still at the start
    duration: float = 6.0
    rate: float = 200.0  # integration rate, Hz
    t: np.ndarray = field(init=False)
    T: np.ndarray = field(init=False)  # (K, 4, 4) world <- base

    def __post_init__(self) -> None:
        self.t = np.arange(0.0, self.duration + 1e-9, 1.0 / self.rate)
        moving = self.t >= self.still
        ramp = np.clip((self.t - self.still) / 0.5, 0, 1)
        v, w = self.v * ramp * moving, self.w * ramp * moving
        yaw = np.concatenate([[0.0], np.cumsum(w[:-1]) / self.rate])
        x = np.concatenate([[0.0], np.cumsum(v[:-1] * np.cos(yaw[:-1])) / self.rate])
        y = np.concatenate([[0.0], np.cumsum(v[:-1] * np.sin(yaw[:-1])) / self.rate])
        z = ground(x, y)
        # pitch from the slope along the heading, roll from the slope across
        e = 0.05
        hx = (ground(x + e * np.cos(yaw), y + e * np.sin(yaw)) - ground(x, y)) / e
        hy = (ground(x - e * np.sin(yaw), y + e * np.cos(yaw)) - ground(x, y)) / e
        pitch, roll = -np.arctan(hx), np.arctan(hy)
        Rz, Ry, Rx = (
            so3_exp(np.stack([0 * yaw, 0 * yaw, yaw], 1)),
            so3_exp(np.stack([0 * yaw, pitch, 0 * yaw], 1)),
            so3_exp(np.stack([roll, 0 * yaw, 0 * yaw], 1)),
        )
        self.T = make_transform(Rz @ Ry @ Rx, np.stack([x, y, z], 1))
        self.v_cmd, self.w_cmd = v, w

    def pose(self, t: np.ndarray) -> np.ndarray:
        from forestdata.geometry import interpolate_poses

        return interpolate_poses(self.t, self.T, np.atleast_1d(t))


def lidar_scan(
    motion: Motion,
    t_start: float,
    beams: int = 16,
    azimuths: int = 360,
    period: float = 0.1,
    equal_times: bool = False,
):
    """Ray-cast one turn starting at ``t_start``; returns points in the lidar frame at each
    point's own time (not deskewed), intensity, relative times (s from ``t_start``)."""
    el = np.deg2rad(np.linspace(-30.0, 10.0, beams))
    az = np.linspace(0, 2 * np.pi, azimuths, endpoint=False)
    A, E = np.meshgrid(az, el, indexing="ij")  # (azimuths, beams)
    trel = np.repeat((np.arange(azimuths) / azimuths * period)[:, None], beams, 1)
    if equal_times:
        trel = np.zeros_like(trel)
    d_l = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    trel = trel.reshape(-1)
    T_wb = motion.pose(t_start + trel)  # per-point base pose
    T_bl = make_transform(np.eye(3), LIDAR_IN_BASE)
    T_wl = T_wb @ T_bl
    o = T_wl[:, :3, 3]
    d = np.einsum("nij,nj->ni", T_wl[:, :3, :3], d_l)
    rng = np.full(len(d), np.inf)
    down = d[:, 2] < -1e-3
    tg = np.where(down, (o[:, 2] - ground(o[:, 0], o[:, 1])) / np.maximum(-d[:, 2], 1e-3), np.inf)
    for _ in range(8):  # fixed-point iteration onto the height field
        p = o + np.where(np.isfinite(tg), tg, 0.0)[:, None] * d
        tg = np.where(
            down, (o[:, 2] - ground(p[:, 0], p[:, 1])) / np.maximum(-d[:, 2], 1e-3), np.inf
        )
    rng = np.minimum(rng, np.where(down & (tg > 0), tg, np.inf))
    inten = np.full(len(d), 20.0)
    for cx, cy in TREES:  # trunks: vertical cylinders of radius 0.2 m
        ox, oy = o[:, 0] - cx, o[:, 1] - cy
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (ox * d[:, 0] + oy * d[:, 1])
        c = ox**2 + oy**2 - 0.2**2
        disc = b * b - 4 * a * c
        tt = np.where(
            disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, 1e-9)), np.inf
        )
        hit = (tt > 0) & (tt < rng)
        rng = np.where(hit, tt, rng)
        inten = np.where(hit, 60.0, inten)
    ok = np.isfinite(rng) & (rng < 40.0)
    pts = d_l[ok] * rng[ok, None]
    return pts.astype(np.float32), inten[ok].astype(np.float32), trel[ok].astype(np.float32)


def _stamp(ts, t):
    sec = int(np.floor(t))
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))


def _header(ts, t, frame):
    H = ts.types["std_msgs/msg/Header"]
    if "seq" in H.__dataclass_fields__:  # ROS 1
        return H(seq=0, stamp=_stamp(ts, t), frame_id=frame)
    return H(stamp=_stamp(ts, t), frame_id=frame)


def write_bag(
    path: Path,
    motion: Motion | None = None,
    ros2: bool = False,
    t0: float = 1_700_000_000.0,
    with_camera: bool = True,
    with_truth: bool = True,
    lidar_topic: str = "/velodyne_points",
    imu_topic: str = "/imu/data",
    drop_topics: tuple[str, ...] = (),
    equal_time_scans: tuple[int, ...] = (),
    nan_scans: tuple[int, ...] = (),
    duplicate_imu: bool = False,
    nan_imu: tuple[int, ...] = (),
    corrupt_scans: tuple[int, ...] = (),
    clock_jump: tuple[float, float] | None = None,
) -> Path:
    """Write a synthetic bag (ROS 1 ``.bag`` file or ROS 2 MCAP folder) and return its path."""
    import cv2
    from rosbags.typesys import Stores, get_typestore

    motion = motion or Motion()
    ts = get_typestore(Stores.ROS1_NOETIC if not ros2 else Stores.LATEST)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    T = ts.types
    if ros2:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        ser = ts.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        ser = ts.serialize_ros1
    msgs: list[tuple[float, str, object, str]] = []  # (log time, topic, msg, type)

    def add(t, topic, msg, typ):
        if topic not in drop_topics:
            msgs.append((t, topic, msg, typ))

    # static transforms
    def tfs(child, p, R):
        q = matrix_to_quat(R)
        return T["geometry_msgs/msg/TransformStamped"](
            header=_header(ts, t0, "base_link"),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](w=q[0], x=q[1], y=q[2], z=q[3]),
            ),
        )

    add(
        t0,
        "/tf_static",
        T["tf2_msgs/msg/TFMessage"](
            transforms=[
                tfs("velodyne", LIDAR_IN_BASE, np.eye(3)),
                tfs("imu_link", IMU_IN_BASE, IMU_ROT),
                tfs("camera_link", np.array([0.3, 0, 0.4]), np.eye(3)),
            ]
        ),
        "tf2_msgs/msg/TFMessage",
    )
    # lidar at 10 Hz: header.stamp = scan start, field time relative to it
    PF = T["sensor_msgs/msg/PointField"]
    fields = [
        PF(name="x", offset=0, datatype=7, count=1),
        PF(name="y", offset=4, datatype=7, count=1),
        PF(name="z", offset=8, datatype=7, count=1),
        PF(name="intensity", offset=12, datatype=7, count=1),
        PF(name="time", offset=16, datatype=7, count=1),
    ]
    for k, ts_scan in enumerate(np.arange(0.0, motion.duration - 0.1, 0.1)):
        pts, inten, trel = lidar_scan(motion, ts_scan, equal_times=k in equal_time_scans)
        if k in nan_scans:
            pts[:] = np.nan
        rec = np.zeros(
            len(pts),
            dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("time", "<f4")],
        )
        rec["x"], rec["y"], rec["z"], rec["intensity"], rec["time"] = (*pts.T, inten, trel)
        msg = T["sensor_msgs/msg/PointCloud2"](
            header=_header(ts, t0 + ts_scan, "velodyne"),
            height=1,
            width=len(rec),
            fields=fields,
            is_bigendian=False,
            point_step=20,
            row_step=20 * len(rec),
            data=np.frombuffer(rec.tobytes(), np.uint8),
            is_dense=True,
        )
        add(t0 + ts_scan + 0.1, lidar_topic, msg, "sensor_msgs/msg/PointCloud2")
    # IMU at 100 Hz from the trajectory: finite differences
    ti = np.arange(0.0, motion.duration, 0.01)
    Tm, Tp = motion.pose(ti - 0.005), motion.pose(ti + 0.005)
    Tc = motion.pose(ti)
    Tmm, Tpp = motion.pose(ti - 0.01), motion.pose(ti + 0.01)
    R_wi = Tc[:, :3, :3] @ IMU_ROT
    p_imu = lambda P: P[:, :3, 3] + np.einsum("nij,j->ni", P[:, :3, :3], IMU_IN_BASE)  # noqa: E731
    a_w = (p_imu(Tpp) - 2 * p_imu(Tc) + p_imu(Tmm)) / 0.01**2
    f_i = np.einsum("nji,nj->ni", R_wi, a_w + np.array([0, 0, 9.81]))
    from forestdata.geometry import so3_log

    w_b = so3_log(np.swapaxes(Tm[:, :3, :3], 1, 2) @ Tp[:, :3, :3]) / 0.01
    w_i = w_b @ IMU_ROT  # = IMU_ROT^T w_b
    Q = matrix_to_quat(R_wi)
    w_i[list(nan_imu)] = np.nan  # an IMU driver's NaN samples (rate and acceleration)
    f_i[list(nan_imu)] = np.nan
    V3, Qm = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    for j, t in enumerate(ti):
        msg = T["sensor_msgs/msg/Imu"](
            header=_header(ts, t0 + t, "imu_link"),
            orientation=Qm(w=Q[j, 0], x=Q[j, 1], y=Q[j, 2], z=Q[j, 3]),
            orientation_covariance=np.zeros(9),
            angular_velocity=V3(x=w_i[j, 0], y=w_i[j, 1], z=w_i[j, 2]),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=V3(x=f_i[j, 0], y=f_i[j, 1], z=f_i[j, 2]),
            linear_acceleration_covariance=np.zeros(9),
        )
        add(t0 + t, imu_topic, msg, "sensor_msgs/msg/Imu")
        if duplicate_imu and j % 10 == 0:
            add(t0 + t, imu_topic, msg, "sensor_msgs/msg/Imu")
    # commands at 20 Hz (header-less: log time is the stamp), wheel odometry + truth at 50 Hz
    for t in np.arange(0.0, motion.duration, 0.05):
        i = min(int(round(t * motion.rate)), len(motion.t) - 1)
        add(
            t0 + t,
            "/cmd_vel",
            T["geometry_msgs/msg/Twist"](
                linear=V3(x=motion.v_cmd[i], y=0.0, z=0.0),
                angular=V3(x=0.0, y=0.0, z=motion.w_cmd[i]),
            ),
            "geometry_msgs/msg/Twist",
        )
    P = T["geometry_msgs/msg/Pose"]
    for t in np.arange(0.0, motion.duration, 0.02):
        Tg = motion.pose(t)[0]
        q = matrix_to_quat(Tg[:3, :3])
        i = min(int(round(t * motion.rate)), len(motion.t) - 1)
        for topic in ("/ground_truth/odom", "/husky_velocity_controller/odom"):
            if topic == "/ground_truth/odom" and not with_truth:
                continue
            odom = T["nav_msgs/msg/Odometry"](
                header=_header(ts, t0 + t, "world"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=P(
                        position=T["geometry_msgs/msg/Point"](x=Tg[0, 3], y=Tg[1, 3], z=Tg[2, 3]),
                        orientation=Qm(w=q[0], x=q[1], y=q[2], z=q[3]),
                    ),
                    covariance=np.zeros(36),
                ),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=V3(x=motion.v_cmd[i], y=0.0, z=0.0),
                        angular=V3(x=0.0, y=0.0, z=motion.w_cmd[i]),
                    ),
                    covariance=np.zeros(36),
                ),
            )
            add(t0 + t, topic, odom, "nav_msgs/msg/Odometry")
    if with_camera:
        rng = np.random.default_rng(0)
        for t in np.arange(0.0, motion.duration, 1 / 15):
            img = (rng.uniform(0, 255, (96, 128, 3))).astype(np.uint8)
            img[:, :, 0] = int(t * 40) % 255  # the red channel encodes time
            ok, buf = cv2.imencode(".jpg", img)
            add(
                t0 + t,
                "/camera/image_raw/compressed",
                T["sensor_msgs/msg/CompressedImage"](
                    header=_header(ts, t0 + t, "camera_link"),
                    format="jpeg",
                    data=np.frombuffer(buf.tobytes(), np.uint8),
                ),
                "sensor_msgs/msg/CompressedImage",
            )
    if clock_jump is not None:  # the sensor clocks jump by clock_jump[1] s after clock_jump[0]
        after, jump = clock_jump
        for _, _, msg, _ in msgs:
            h = getattr(msg, "header", None)
            if h is not None and h.stamp.sec + 1e-9 * h.stamp.nanosec > t0 + after:
                h.stamp.sec += int(jump)
    msgs.sort(key=lambda m: m[0])
    lidar_index = {id(m[2]): k for k, m in enumerate(x for x in msgs if x[1] == lidar_topic)}
    with writer:
        conns = {}
        for t, topic, msg, typ in msgs:
            if topic not in conns:
                kw = {"latching": 1} if (topic == "/tf_static" and not ros2) else {}
                conns[topic] = writer.add_connection(topic, typ, typestore=ts, **kw)
            raw = ser(msg, typ)
            if topic == lidar_topic and lidar_index[id(msg)] in corrupt_scans:
                raw = raw[:40]  # a message cut short: does not deserialise
            writer.write(conns[topic], int(round(t * 1e9)), raw)
    return Path(path)


# --- tests of the writer ----------------------------------------------------------------------


def test_synthetic_bag_reads_back(tmp_path):
    from rosbags.highlevel import AnyReader

    path = write_bag(tmp_path / "a.bag", Motion(duration=1.5))
    with AnyReader([path]) as r:
        counts = {t: i.msgcount for t, i in r.topics.items()}
    assert counts["/velodyne_points"] == 14
    assert counts["/imu/data"] == 150
    assert counts["/cmd_vel"] == 30


def test_synthetic_scan_hits_ground_and_trees():
    pts, inten, trel = lidar_scan(Motion(duration=1.0), 0.0)
    assert len(pts) > 2000
    assert (inten == 60).sum() > 20  # trunk returns
    assert 0 <= trel.min() and trel.max() < 0.1
