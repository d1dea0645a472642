"""The small streams (first pass): IMU, command, wheel odometry, ground truth, terrain.

``read_small_streams`` reads them in one streaming pass as time-sorted arrays (isolated
corrupt stamps, out-of-order samples sorted, duplicate and non-finite stamps dropped, all
counted) and rotates the IMU
into the base frame once, right after reading: every later stage (gravity, failures, the
label trajectory, the IMU feature) uses the base-frame ``Streams.imu``. Given the profile's
``clock`` settings, it also estimates each stream's header clock (``clocks.StreamClock``),
takes the reference clock from them, and shifts the streams on another clock onto it.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from forestdata.conversion.bag import BagSet, stamp_of
from forestdata.conversion.clocks import StreamClock
from forestdata.conversion.ouster import PACKET_TYPE as OUSTER_PACKET
from forestdata.conversion.ouster import imu_rows, read_metadata
from forestdata.conversion.profile import ClockConfig
from forestdata.conversion.resample import clean_stamps, drop_isolated_stamps

SMALL_ROLES = ("imu", "command", "wheel_odometry", "ground_truth", "terrain")


@dataclass
class Imu:
    """IMU samples in the base frame.

    ``t`` (K,) s; ``acc`` (K, 3) specific force (m/s^2) and ``gyro`` (K, 3) rate (rad/s),
    both rotated into base; ``orientation`` (K, 4) the messages' own estimate of the IMU's
    attitude (w, x, y, z, IMU frame in a gravity-aligned frame, as recorded); ``R_base_imu``
    (3, 3) the mounting rotation, for that estimate; ``p_base_imu`` (3,) m the IMU's position
    in base (its lever arm: ``acc`` is the force at that point, not at the base origin).
    Samples with non-finite values are kept (the IMU feature marks their frames unavailable).
    """

    t: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    orientation: np.ndarray
    R_base_imu: np.ndarray
    p_base_imu: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def in_base(cls, rows: np.ndarray, T_base_imu: np.ndarray) -> Imu:
        """From rows ``[t, acc (3), gyro (3), orientation (4)]`` in the IMU frame."""
        R_base_imu = T_base_imu[:3, :3]
        acc_base = rows[:, 1:4] @ R_base_imu.T
        gyro_base = rows[:, 4:7] @ R_base_imu.T
        p_base_imu = np.array(T_base_imu[:3, 3], dtype=np.float64)
        return cls(rows[:, 0], acc_base, gyro_base, rows[:, 7:11], R_base_imu, p_base_imu)

    def finite(self) -> Imu:
        """The samples whose specific force and rate are finite: what the dynamics integrate
        (the gyro prior, gravity, gap predictions, the attitude fusion and the smoother), which
        interpolate over the NaN samples an IMU driver may publish."""
        ok = np.isfinite(self.acc).all(axis=1) & np.isfinite(self.gyro).all(axis=1)
        if ok.all():
            return self
        return replace(
            self,
            t=self.t[ok],
            acc=self.acc[ok],
            gyro=self.gyro[ok],
            orientation=self.orientation[ok],
        )


@dataclass
class Streams:
    """The small streams of a trajectory, sorted by stamp (s)."""

    imu: Imu
    command: np.ndarray  # (K, 3): t, linear x (m/s), angular z (rad/s)
    wheel_odometry: np.ndarray  # (K, 2): t, forward speed (m/s)
    ground_truth: np.ndarray  # (K, 8): t, world position (m), orientation (w, x, y, z) of base
    terrain: tuple[np.ndarray, list[str]]  # stamps (K,), class names
    counts: dict  # per stream: sorting / dropping counts (``clean_stamps``) and corrupt messages
    # per role read: its header clock (stamps already shifted by ``StreamClock.shift``)
    clocks: dict[str, StreamClock] = field(default_factory=dict)
    reference_offset: float = 0.0  # s, stamp - log time of the reference clock (0: log time)

    @property
    def has_truth(self) -> bool:
        return len(self.ground_truth) >= 2


def _vec(v) -> list[float]:
    return [v.x, v.y, v.z]


def _imu_row(msg, t: float) -> list[float]:
    o = msg.orientation
    return [t, *_vec(msg.linear_acceleration), *_vec(msg.angular_velocity), o.w, o.x, o.y, o.z]


def _command_row(msg, t: float) -> list[float]:
    twist = getattr(msg, "twist", msg)  # Twist or TwistStamped
    return [t, twist.linear.x, twist.angular.z]


def _wheel_row(msg, t: float) -> list[float]:
    return [t, msg.twist.twist.linear.x]


def _truth_row(msg, t: float) -> list[float]:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return [t, p.x, p.y, p.z, q.w, q.x, q.y, q.z]


#: numeric stream -> (row of a message at its stamp, row width)
_ROWS = {
    "imu": (_imu_row, 11),
    "command": (_command_row, 3),
    "wheel_odometry": (_wheel_row, 2),
    "ground_truth": (_truth_row, 8),
}


def stream_row(role: str, msg, t: float) -> list[float]:
    """The row of a message of numeric stream ``role`` (imu, command, wheel_odometry,
    ground_truth) at its stamp ``t`` (s): what ``read_small_streams`` stacks."""
    return _ROWS[role][0](msg, t)


def read_small_streams(
    bag: BagSet,
    roles: dict[str, str],
    t_end: float | None,
    T_base_imu: np.ndarray,
    corrupt: Counter | None = None,
    max_jump: float | None = None,
    clock: ClockConfig | None = None,
    source: Path | None = None,
    ouster_metadata: str = "",
) -> Streams:
    """One pass over the small streams' topics (up to log time ``t_end`` s); undecodable
    messages are counted in ``corrupt`` (per role) as well as in ``Streams.counts``, and so
    are messages whose stamp jumps more than ``max_jump`` s (when given) while the stream's
    next stamps stay on its clock (``resample.drop_isolated_stamps``: dropped).

    With ``clock`` (the profile's settings; ``source`` names the bag in messages), each
    stream's header clock is estimated (``Streams.clocks``), the reference offset taken from
    ``clock.reference`` (0 without it: the log time), and a stream on another clock shifted
    onto it; a drifting clock is a ``clocks.ClockError``.

    An IMU topic of Ouster packets (``ouster_ros/msg/PacketMsg``) is decoded with its sensor
    metadata (``ouster.read_metadata``: the JSON file ``ouster_metadata``, else the bag's
    metadata topic beside it)."""
    corrupt = Counter() if corrupt is None else corrupt
    read: dict[str, list] = {r: [] for r in SMALL_ROLES}  # (log time s, row) per role
    topics = {r: roles[r] for r in SMALL_ROLES if r in roles}
    imu_packets = "imu" in topics and bag.reader.topics[topics["imu"]].msgtype == OUSTER_PACKET
    packets = []  # (log time s, msg) of an Ouster IMU topic
    for role, log_time, msg in bag.messages(topics, corrupt):
        if t_end is not None and log_time > t_end:
            break
        if role == "imu" and imu_packets:
            packets.append((log_time, msg))
            continue
        t = stamp_of(msg, log_time)
        row = (t, str(msg.data)) if role == "terrain" else _ROWS[role][0](msg, t)
        read[role].append((log_time, row))
    if imu_packets:
        metadata = read_metadata(bag, topics["imu"], ouster_metadata)
        rows, skipped = imu_rows(metadata, f"{source or bag.paths[0]}: {topics['imu']}", packets)
        read["imu"] = [(row[0], row) for row in rows]
        corrupt["imu"] += skipped
    if max_jump is not None:
        for role in SMALL_ROLES:
            dropped = []
            kept = drop_isolated_stamps(read[role], _read_stamp, max_jump, dropped.append)
            read[role] = list(kept)
            corrupt[role] += len(dropped)
    clocks, reference_offset = {}, 0.0
    if clock is not None:
        clocks, reference_offset = _align_clocks(read, topics, clock, source or bag.paths[0])
    rows = {role: [row for _, row in read[role]] for role in SMALL_ROLES}
    out, counts = {}, {}
    for role, (_, width) in _ROWS.items():
        a = np.asarray(rows[role], dtype=np.float64).reshape(-1, width)
        order, counts[role] = clean_stamps(a[:, 0])
        a = a[order]
        out[role] = a[np.isfinite(a[:, 1:]).all(axis=1) | (role == "imu")]
    t_terrain = np.array([x[0] for x in rows["terrain"]], dtype=np.float64)
    order, counts["terrain"] = clean_stamps(t_terrain)
    terrain = (t_terrain[order], [rows["terrain"][i][1] for i in order])
    for role in SMALL_ROLES:
        counts[role]["corrupt"] = corrupt[role]
    return Streams(
        Imu.in_base(out["imu"], T_base_imu),
        out["command"],
        out["wheel_odometry"],
        out["ground_truth"],
        terrain,
        counts,
        clocks,
        reference_offset,
    )


def _read_stamp(item: tuple) -> float:
    return item[1][0]


def _align_clocks(
    read: dict[str, list], topics: dict[str, str], clock: ClockConfig, source: Path
) -> tuple[dict[str, StreamClock], float]:
    """Each read stream's clock, the reference offset (s), and the rows of the streams on
    another clock shifted onto it (in place); ``ClockError`` for a drifting clock."""
    clocks = {}
    for role, topic in topics.items():
        clocks[role] = StreamClock(source, topic, role, 0.0, clock.max_offset_s)
        for log_time, row in read[role]:
            clocks[role].record(log_time, row[0])
    reference = clocks.get(clock.reference)
    reference_offset = reference.estimate if reference is not None else 0.0
    for role, stream_clock in clocks.items():
        stream_clock.reference_offset = reference_offset
        stream_clock.check()
        shift = stream_clock.decide()
        if shift:
            read[role] = [(log_time, (row[0] + shift, *row[1:])) for log_time, row in read[role]]
    return clocks, reference_offset
