"""Writing simulated messages to ROS 1 bags (optionally split) or a ROS 2 bag with rosbags (MCAP,
or sqlite3 ``.db3`` for ``ros2-sqlite3``).

The writer takes messages in time order and builds the rosbags message objects for either
typestore (ROS 1 headers carry a ``seq``; ROS 2 headers do not). ``velodyne_msgs`` is not in
rosbags' typestores and is registered here from its message definitions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

VELODYNE_PACKET_MSG = """builtin_interfaces/Time stamp
uint8[1206] data
"""
VELODYNE_SCAN_MSG = """std_msgs/Header header
velodyne_msgs/VelodynePacket[] packets
"""
TF_MESSAGE_MSG = """geometry_msgs/TransformStamped[] transforms
"""


def make_typestore(fmt: str):
    """The rosbags typestore for ``fmt`` ('ros1' or 'ros2') with velodyne_msgs registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if fmt not in ("ros1", "ros2"):
        raise ValueError(f"format must be 'ros1' or 'ros2', not {fmt!r}")
    ts = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.LATEST)
    types = {}
    types.update(get_types_from_msg(VELODYNE_PACKET_MSG, "velodyne_msgs/msg/VelodynePacket"))
    types.update(get_types_from_msg(VELODYNE_SCAN_MSG, "velodyne_msgs/msg/VelodyneScan"))
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # not in rosbags' ROS 1 store
        types.update(get_types_from_msg(TF_MESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
    ts.register(types)
    return ts


def _time(ts, t: float):
    sec = int(np.floor(t))
    nsec = int(round((t - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


class Messages:
    """Factories of the messages the simulator writes, for one typestore."""

    def __init__(self, ts, fmt: str) -> None:
        self.ts = ts
        self.fmt = fmt
        self.t = ts.types
        self._seq: dict[str, int] = {}

    def header(self, stamp: float, frame: str, topic: str):
        if self.fmt == "ros1":
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return self.t["std_msgs/msg/Header"](
                seq=seq, stamp=_time(self.ts, stamp), frame_id=frame
            )
        return self.t["std_msgs/msg/Header"](stamp=_time(self.ts, stamp), frame_id=frame)

    def vector3(self, v):
        return self.t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quaternion(self, q):  # q = (w, x, y, z)
        return self.t["geometry_msgs/msg/Quaternion"](
            x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])
        )

    def velodyne_scan(self, stamp: float, packets: list[tuple[float, bytes]], topic: str):
        pk = self.t["velodyne_msgs/msg/VelodynePacket"]
        return self.t["velodyne_msgs/msg/VelodyneScan"](
            header=self.header(stamp, "velodyne", topic),
            packets=[
                pk(stamp=_time(self.ts, s), data=np.frombuffer(d, np.uint8)) for s, d in packets
            ],
        )

    def pointcloud2(self, stamp: float, pts: dict[str, np.ndarray], topic: str):
        fields = [("x", 7), ("y", 7), ("z", 7), ("intensity", 7), ("ring", 4), ("time", 7)]
        dtype = np.dtype(
            {
                "names": ["x", "y", "z", "intensity", "ring", "time"],
                "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
                "offsets": [0, 4, 8, 12, 16, 20],
                "itemsize": 24,
            }
        )
        arr = np.zeros(len(pts["x"]), dtype=dtype)
        for name in dtype.names:
            arr[name] = pts[name]
        pf = self.t["sensor_msgs/msg/PointField"]
        return self.t["sensor_msgs/msg/PointCloud2"](
            header=self.header(stamp, "velodyne", topic),
            height=1,
            width=len(arr),
            fields=[
                pf(name=n, offset=int(dtype.fields[n][1]), datatype=d, count=1) for n, d in fields
            ],
            is_bigendian=False,
            point_step=24,
            row_step=24 * len(arr),
            data=np.frombuffer(arr.tobytes(), np.uint8),
            is_dense=True,
        )

    def compressed_image(self, stamp: float, jpeg: bytes, topic: str):
        return self.t["sensor_msgs/msg/CompressedImage"](
            header=self.header(stamp, "camera_link", topic),
            format="jpeg",
            data=np.frombuffer(jpeg, np.uint8),
        )

    def imu(self, stamp: float, q, gyro, accel, topic: str):
        cov = np.zeros(9)
        return self.t["sensor_msgs/msg/Imu"](
            header=self.header(stamp, "imu_link", topic),
            orientation=self.quaternion(q),
            orientation_covariance=np.diag([1e-4, 1e-4, 4e-4]).ravel(),
            angular_velocity=self.vector3(gyro),
            angular_velocity_covariance=np.diag([1e-5] * 3).ravel(),
            linear_acceleration=self.vector3(accel),
            linear_acceleration_covariance=cov + np.diag([1e-3] * 3).ravel(),
        )

    def twist(self, v: float, w: float):
        return self.t["geometry_msgs/msg/Twist"](
            linear=self.vector3((v, 0, 0)), angular=self.vector3((0, 0, w))
        )

    def odometry(self, stamp: float, frame: str, child: str, p, q, lin, ang, topic: str, cov=0.0):
        g = self.t
        pose_cov = np.eye(6).ravel() * cov
        return g["nav_msgs/msg/Odometry"](
            header=self.header(stamp, frame, topic),
            child_frame_id=child,
            pose=g["geometry_msgs/msg/PoseWithCovariance"](
                pose=g["geometry_msgs/msg/Pose"](
                    position=g["geometry_msgs/msg/Point"](
                        x=float(p[0]), y=float(p[1]), z=float(p[2])
                    ),
                    orientation=self.quaternion(q),
                ),
                covariance=pose_cov,
            ),
            twist=g["geometry_msgs/msg/TwistWithCovariance"](
                twist=g["geometry_msgs/msg/Twist"](
                    linear=self.vector3(lin), angular=self.vector3(ang)
                ),
                covariance=pose_cov.copy(),
            ),
        )

    def string(self, text: str):
        return self.t["std_msgs/msg/String"](data=text)

    def tf_static(self, stamp: float, extrinsics, topic: str):
        g = self.t
        transforms = []
        for e in extrinsics:
            transforms.append(
                g["geometry_msgs/msg/TransformStamped"](
                    header=self.header(stamp, e.parent, topic),
                    child_frame_id=e.child,
                    transform=g["geometry_msgs/msg/Transform"](
                        translation=self.vector3(e.translation),
                        rotation=self.quaternion(e.quaternion()),
                    ),
                )
            )
        return g["tf2_msgs/msg/TFMessage"](transforms=transforms)


#: the bag formats ``BagWriter`` writes: ROS 1, ROS 2 MCAP, ROS 2 sqlite3
FORMATS = ("ros1", "ros2", "ros2-sqlite3")


class MessageEncoder:
    """The messages of one bag format ``fmt`` (a name of ``FORMATS``) on ``topics`` (topic ->
    msgtype): their factories (``msgs``, one header ``seq`` counter per topic) and their bytes
    (``serialize``: ROS 1 or CDR, as the bag stores them)."""

    def __init__(self, fmt: str, topics: dict[str, str]) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, not {fmt!r}")
        self.fmt = "ros1" if fmt == "ros1" else "ros2"  # the messages' typestore
        self.ts = make_typestore(self.fmt)
        self.msgs = Messages(self.ts, self.fmt)
        self.topics = topics  # topic -> msgtype

    def _serialize(self, msg, msgtype: str) -> bytes:
        if self.fmt == "ros1":
            return self.ts.serialize_ros1(msg, msgtype)
        return self.ts.serialize_cdr(msg, msgtype)

    def serialize(self, topic: str, msg) -> bytes:
        """The bytes of ``msg`` as written on ``topic`` (ROS 1 or CDR serialization)."""
        return self._serialize(msg, self.topics[topic])


class BagWriter(MessageEncoder):
    """Writes messages in time order to ``<out_dir>/<stem>.bag`` (``fmt`` ros1), split into
    ``<stem>_<k>.bag`` every ``split_seconds`` s of log time if set, or to the ROS 2 folder
    ``<out_dir>/<stem>/`` (``ros2``: MCAP, ``ros2-sqlite3``: sqlite3 ``.db3``). ``latched``
    messages (``/tf_static``) are repeated at the start of every split file."""

    def __init__(
        self,
        out_dir: Path,
        stem: str,
        fmt: str,
        topics: dict[str, str],
        split_seconds: float | None,
    ) -> None:
        super().__init__(fmt, topics)
        self.out_dir = Path(out_dir)
        self.stem = stem
        self.storage = "sqlite3" if fmt == "ros2-sqlite3" else "mcap"  # of a ROS 2 bag
        self.split = split_seconds if fmt == "ros1" else None
        self.paths: list[Path] = []
        self._writer = None
        self._conns: dict[str, object] = {}
        self._t_file0: float | None = None
        self._latched: list[tuple[str, float, bytes]] = []

    @staticmethod
    def _refuse_existing(path: Path) -> None:
        if path.exists():
            raise FileExistsError(f"{path}: exists; choose an empty output folder")

    def _open(self, t: float) -> None:
        if self._writer is not None:
            self._writer.close()
        if self.fmt == "ros1":
            from rosbags.rosbag1 import Writer

            name = f"{self.stem}_{len(self.paths)}.bag" if self.split else f"{self.stem}.bag"
            path = self.out_dir / name
            self._refuse_existing(path)
            writer = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            path = self.out_dir / self.stem
            self._refuse_existing(path)
            plugin = StoragePlugin.SQLITE3 if self.storage == "sqlite3" else StoragePlugin.MCAP
            writer = Writer(path, version=9, storage_plugin=plugin)
        writer.open()
        self._conns = {}
        for topic, msgtype in self.topics.items():
            kw = {"latching": 1} if (self.fmt == "ros1" and topic == "/tf_static") else {}
            self._conns[topic] = writer.add_connection(topic, msgtype, typestore=self.ts, **kw)
        self._writer = writer
        self._t_file0 = t
        self.paths.append(path)
        for topic, tl, raw in self._latched:
            writer.write(self._conns[topic], int(round(max(tl, t) * 1e9)), raw)

    def write(
        self, topic: str, t: float, msg, latched: bool = False, raw: bytes | None = None
    ) -> int:
        """Write ``msg`` (or pre-serialized ``raw`` bytes) on ``topic`` at log time ``t`` (s).
        Returns the number of bytes written."""
        if self._writer is None or (self.split and t - self._t_file0 >= self.split):
            self._open(t)
        data = raw if raw is not None else self._serialize(msg, self.topics[topic])
        if latched:
            self._latched.append((topic, t, data))
        self._writer.write(self._conns[topic], int(round(t * 1e9)), data)
        return len(data)

    def close(self) -> list[Path]:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        return self.paths
