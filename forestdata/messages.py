"""``RawMessage``: one sensor message as a bag stores it, the unit the simulator's stepper
emits and the online front end consumes (the core module both wings share)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RawMessage:
    """``topic``; ``stamp_ns`` its log (arrival) time, unix ns; ``msgtype`` as rosbags names it
    (``sensor_msgs/msg/Imu``); ``data`` serialized with the bag's typestore (ROS 1:
    ``serialize_ros1``, what the online front end reads; ROS 2: CDR)."""

    topic: str
    stamp_ns: int
    msgtype: str
    data: bytes
