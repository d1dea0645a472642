"""A simulated bag made into one of a faster robot: every length scaled by ``factor``.

The simulator drives a Husky (at most 1 m/s). Scaling every length of its world by ``factor``
and keeping the clock gives a robot ``factor`` times as fast and as large, with the same
turn rates and a consistent bag: lidar points (PointCloud2 x, y, z), the extrinsics
(``/tf_static`` translations), wheel odometry, ground truth and command speeds and positions
scale by ``factor``; the accelerometer's kinematic part too (its specific force ``f = a + g``
in the IMU frame becomes ``factor * (f - g) + g``, with ``g`` gravity in the IMU frame from
the message's own orientation); gyro rates, stamps, images and terrain stay. Scaling the
clock instead would run the lidar at ``factor`` times its rate.

Written with rosbags (ROS 1); ``drop`` leaves topics out (a lidar-only bag, say).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

GRAVITY = 9.81  # m/s^2


def _quat_rotate_inverse(q, v: np.ndarray) -> np.ndarray:
    """``R(q)^T v`` for a geometry_msgs Quaternion ``q`` (the frame's orientation)."""
    w, x, y, z = q.w, q.x, q.y, q.z
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return R.T @ v


def _scale_vector(v, factor: float) -> None:
    v.x, v.y, v.z = v.x * factor, v.y * factor, v.z * factor


def _scale_cloud(msg, factor: float) -> None:
    """The x, y, z fields of a PointCloud2 (little-endian float32) scaled in place."""
    offsets = {f.name: f.offset for f in msg.fields}
    data = np.array(msg.data, dtype=np.uint8)
    n = msg.width * msg.height
    for name in ("x", "y", "z"):
        view = np.ndarray((n,), "<f4", data, offsets[name], (msg.point_step,))
        view *= factor
    msg.data = data


def _scale(msg, msgtype: str, factor: float) -> None:
    """Every length (and speed) of ``msg`` scaled by ``factor``, in place."""
    if msgtype == "sensor_msgs/msg/PointCloud2":
        _scale_cloud(msg, factor)
    elif msgtype == "sensor_msgs/msg/Imu":
        f = msg.linear_acceleration
        g = _quat_rotate_inverse(msg.orientation, np.array([0.0, 0.0, GRAVITY]))
        scaled = factor * (np.array([f.x, f.y, f.z]) - g) + g
        f.x, f.y, f.z = (float(c) for c in scaled)
    elif msgtype == "geometry_msgs/msg/Twist":
        _scale_vector(msg.linear, factor)
    elif msgtype == "nav_msgs/msg/Odometry":
        _scale_vector(msg.pose.pose.position, factor)
        _scale_vector(msg.twist.twist.linear, factor)
    elif msgtype == "tf2_msgs/msg/TFMessage":
        for t in msg.transforms:
            _scale_vector(t.transform.translation, factor)


def scale_bag(src: Path, dst: Path, factor: float, drop: tuple[str, ...] = ()) -> Path:
    """The ROS 1 bag ``src`` written to ``dst`` with every length scaled by ``factor`` (the
    module's docstring), without the topics in ``drop``; returns ``dst``."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag1 import Writer

    with AnyReader([Path(src)]) as reader:
        ts = reader.typestore
        writer = Writer(Path(dst))
        writer.open()
        out = {}
        for c in reader.connections:
            if c.topic not in drop:
                out[c.id] = writer.add_connection(
                    c.topic, c.msgtype, typestore=ts, latching=c.ext.latching
                )
        conns = [c for c in reader.connections if c.id in out]
        for c, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, c.msgtype)
            _scale(msg, c.msgtype, factor)
            writer.write(out[c.id], t, ts.serialize_ros1(msg, c.msgtype))
        writer.close()
    return Path(dst)
