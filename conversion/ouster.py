"""Ouster packets (``ouster_ros/msg/PacketMsg``, as ouster-ros records them) to ``Scan``s and
IMU rows, decoded with ouster-sdk from the sensor's metadata.

- The metadata (the sensor's JSON, ``SensorInfo``): the JSON file the profile names
  (``lidar.metadata``), else the bag's ``std_msgs/String`` topic beside the lidar topic
  (``/ouster/lidar_packets`` -> ``/ouster/metadata``; ouster-ros publishes it latched).
  A packet stream without it is a ``LidarError`` naming the topic.
- Lidar: ``OusterPacketDecoder.frames`` groups the bag's packets into one message per lidar
  frame (consecutive packets of one frame id); ``decode`` batches a frame's packets into a
  ``LidarFrame`` and returns its points in the sensor frame (``os_sensor``, m; the frame
  ouster-ros publishes its point clouds in), every return of dual-return profiles, each at
  its column's time.
- Times: a ``PacketMsg`` has no header. The column times are the sensor's clock (ns; since
  boot unless the sensor is on PTP or GPS time); they are put on the bag's log time by the
  smallest receive delay in the frame (the log time of a packet minus its last column's time),
  so the scan's points keep the sensor's own spacing (what deskewing needs) and the scan
  stamps follow the log time.
- IMU: ``imu_rows`` turns ``PacketMsg`` IMU packets into rows ``[t, acc (3) m/s^2, gyro (3)
  rad/s, orientation (4, NaN: the packets carry none)]`` in the IMU frame (``os_imu``), on the
  log time the same way (the smallest receive delay of each second of packets).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from forestdata.conversion.lidar import LidarError, Scan, finish_scan

PACKET_TYPE = "ouster_ros/msg/PacketMsg"
METADATA_TYPE = "std_msgs/msg/String"
#: the ROS definition of ``ouster_ros/msg/PacketMsg`` (not in rosbags' typestores)
PACKET_MSG = "uint8[] buf\n"
#: the lidar-frame range fields ouster-sdk decodes, first and second return
RANGE_FIELDS = ("RANGE", "RANGE2")
#: installed without its dependencies (its decoding needs only numpy and rosbags): Makefile
OUSTER_SDK = "ouster-sdk==1.0.1"
INTENSITY_FIELDS = ("REFLECTIVITY", "SIGNAL", "REFLECTIVITY2", "SIGNAL2")


def metadata_topic(lidar_topic: str) -> str:
    """The metadata topic beside a packet topic: same namespace, name ``metadata``."""
    namespace = lidar_topic.rsplit("/", 1)[0]
    return f"{namespace}/metadata"


def read_metadata(bag, topic: str, json_file: str = "") -> str:
    """The sensor metadata JSON for the packet topic ``topic``: the file ``json_file`` when
    given, else the last message of the metadata topic beside it (``metadata_topic``).
    ``LidarError`` naming the topic (or the file) when there is none."""
    if json_file:
        path = Path(json_file)
        if not path.is_file():
            raise LidarError(f"{path}: no such Ouster metadata file (lidar.metadata)")
        return path.read_text()
    meta_topic = metadata_topic(topic)
    text = None
    if meta_topic in bag.reader.topics:
        for _, _, msg in bag.messages({"metadata": meta_topic}):
            text = str(msg.data)
    if not text:
        bags = ", ".join(str(p) for p in bag.paths)
        raise LidarError(
            f"{bags}: {topic}: Ouster packets without sensor metadata: no {meta_topic} "
            "message (std_msgs/String, as ouster-ros publishes it); name the sensor's JSON "
            "file in the profile as lidar.metadata"
        )
    return text


def ouster_core(source: str):
    """The ``ouster.sdk.core`` module; ``LidarError`` naming ``source`` (the bag and topic)
    when ouster-sdk is not installed."""
    try:
        from ouster.sdk import core
    except ImportError as e:
        raise LidarError(
            f"{source}: Ouster packets need ouster-sdk: pip install --no-deps '{OUSTER_SDK}' "
            f"(without its dependencies: it pins rosbags 0.9; {e})"
        ) from e
    return core


def sensor_info(text: str, source: str):
    """``ouster.sdk.core.SensorInfo`` of a metadata JSON text; ``LidarError`` if unreadable."""
    core = ouster_core(source)
    try:
        json.loads(text)
        return core.SensorInfo(text)
    except (ValueError, RuntimeError) as e:
        raise LidarError(f"{source}: unreadable Ouster sensor metadata: {e}") from e


@dataclass
class PacketFrame:
    """The packets of one lidar frame: their payloads and log times (s)."""

    frame_id: int
    bufs: list[np.ndarray]
    log_times: list[float]
    damaged: int = 0  # packets of the wrong size among them


class OusterPacketDecoder:
    """``ouster_ros/msg/PacketMsg`` lidar packets to scans, for one sensor's metadata."""

    def __init__(
        self, metadata: str, source: str, min_range: float = 1.0, max_range: float = 100.0
    ) -> None:
        self.core = core = ouster_core(source)
        self.info = sensor_info(metadata, source)
        self.format = core.PacketFormat(self.info)
        self.size = self.format.lidar_packet_size
        self.xyz = core.XYZLut(self.info)  # range (mm) -> sensor-frame points (m)
        self.min_range, self.max_range = min_range, max_range
        self.source = source

    def frames(self, messages) -> Iterator[tuple[float, PacketFrame]]:
        """``(log time s, frame)`` per lidar frame of ``(role, log time s, msg)`` packets:
        consecutive packets of one frame id. A first packet of another size than the
        metadata's packet profile raises ``LidarError`` (the metadata is another sensor's);
        a later one marks its frame undecodable (``decode``: corrupt)."""
        frame: PacketFrame | None = None
        for _, log_time, msg in messages:
            buf = np.asarray(msg.buf, dtype=np.uint8)
            if buf.size != self.size:
                if frame is None:
                    raise LidarError(
                        f"{self.source}: an Ouster lidar packet of {buf.size} bytes; the "
                        f"metadata's profile ({self.info.format.udp_profile_lidar}) has "
                        f"{self.size}"
                    )
                frame.damaged += 1
                continue
            fid = int(self.format.frame_id(buf))
            if frame is not None and fid != frame.frame_id:
                yield frame.log_times[-1], frame
            if frame is None or fid != frame.frame_id:
                frame = PacketFrame(fid, [], [])
            frame.bufs.append(buf)
            frame.log_times.append(log_time)
        if frame is not None:
            yield frame.log_times[-1], frame

    def decode(self, frame: PacketFrame) -> Scan | None:
        """The frame's scan (sensor frame ``os_sensor``), ``None`` without a point;
        ``LidarError`` for a frame with damaged packets."""
        if frame.damaged:
            raise LidarError(f"{self.source}: {frame.damaged} damaged Ouster lidar packets")
        core = self.core
        scan = core.LidarFrame(self.info)
        batcher = core.FrameBatcher(self.info)
        delays = []  # s, log time - sensor time of each packet's last column
        for buf, log_time in zip(frame.bufs, frame.log_times, strict=True):
            packet = core.LidarPacket(self.format)
            packet.buf[:] = buf
            batcher.batch(packet, scan)
            ts = self.format.packet_header(core.ColHeader.TIMESTAMP, buf)
            if ts.max() > 0:
                delays.append(log_time - 1e-9 * float(ts.max()))
        col_t = scan.timestamp.astype(np.float64)  # ns, sensor clock; 0: column not received
        if not delays or not (col_t > 0).any():
            return None
        col_times = 1e-9 * col_t + min(delays)  # s, on the log time
        names = {str(f) for f in scan.fields}
        xyz, intensity, times = [], [], []
        for k, rng in enumerate(RANGE_FIELDS):
            if rng not in names:
                continue
            ranges = scan.field(rng)
            ok = (ranges > 0) & (col_t > 0)[None, :]
            xyz.append(self.xyz(ranges)[ok])
            field = next((f for f in INTENSITY_FIELDS[k::2] if f in names), None)
            value = scan.field(field) if field else np.zeros_like(ranges)
            intensity.append(value[ok].astype(np.float32))
            times.append(np.broadcast_to(col_times[None, :], ranges.shape)[ok])
        return finish_scan(
            np.concatenate(xyz),
            np.concatenate(intensity),
            np.concatenate(times),
            float(col_times[col_t > 0].max()),
            self.min_range,
            self.max_range,
        )


def imu_rows(
    metadata: str, source: str, packets: list[tuple[float, object]], window_s: float = 1.0
) -> tuple[list[list], int]:
    """Rows ``[t, acc (3), gyro (3), orientation (4)]`` (IMU frame ``os_imu``; m/s^2, rad/s,
    orientation NaN) of ``(log time s, PacketMsg)`` IMU packets, one per measurement, and how
    many packets were of the wrong size (skipped). ``t`` is the measurement's sensor time put
    on the log time by the smallest receive delay of the packets of its ``window_s`` of log
    time (windows, so that a sensor clock drifting against the log's stays on it)."""
    core = ouster_core(source)
    info = sensor_info(metadata, source)
    fmt = core.PacketFormat(info)
    read = []  # (log time s, sensor time s, acc m/s^2 (3), gyro rad/s (3))
    skipped = 0
    for log_time, msg in packets:
        buf = np.asarray(msg.buf, dtype=np.uint8)
        if buf.size != fmt.imu_packet_size:
            skipped += 1
            continue
        packet = core.ImuPacket(fmt)
        packet.buf[:] = buf
        stamps = np.asarray(packet.timestamp(), dtype=np.float64)  # ns, sensor clock
        for t, a, g in zip(stamps, packet.accel(), packet.gyro(), strict=True):
            read.append((log_time, 1e-9 * t, a.astype(np.float64), g.astype(np.float64)))
    if not read:
        return [], skipped
    log_times = np.array([r[0] for r in read])
    window = np.floor((log_times - log_times[0]) / window_s).astype(np.int64)
    delay = log_times - np.array([r[1] for r in read])
    offset = {w: delay[window == w].min() for w in np.unique(window)}
    nan = [math.nan] * 4
    rows = [[t + offset[w], *a, *g, *nan] for (_, t, a, g), w in zip(read, window, strict=True)]
    return rows, skipped
