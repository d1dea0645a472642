"""The lidar decoder of a topic, by its message type: Velodyne packets and PointCloud2
(``conversion/lidar.py``), Ouster packets (``conversion/ouster.py``). Each decoder turns the
topic's messages into frames (``frames``) and a frame into a deskew-ready ``lidar.Scan``
(``decode``)."""

from __future__ import annotations

from forestdata.conversion.lidar import LidarError, PacketDecoder, PointCloud2Decoder
from forestdata.conversion.ouster import PACKET_TYPE, OusterPacketDecoder, read_metadata
from forestdata.conversion.profile import LidarConfig


def make_decoder(bag, topic: str, lidar_settings: LidarConfig):
    """The decoder for the lidar topic ``topic`` of ``bag`` (a ``bag.BagSet``), by its
    message type; Ouster packets read the sensor metadata (``ouster.read_metadata``)."""
    msgtype = bag.reader.topics[topic].msgtype
    if msgtype == PACKET_TYPE:
        lo, hi = lidar_settings.min_range, lidar_settings.max_range
        source = f"{', '.join(str(p) for p in bag.paths)}: {topic}"
        metadata = read_metadata(bag, topic, lidar_settings.metadata)
        return OusterPacketDecoder(metadata, source, lo, hi)
    return message_decoder(msgtype, lidar_settings)


def message_decoder(msgtype: str, lidar_settings: LidarConfig):
    """The decoder of a lidar message type whose every message is one scan (Velodyne scans,
    PointCloud2); ``LidarError`` for any other type (Ouster packets need the bag's metadata
    and are grouped over messages: ``make_decoder``)."""
    lo, hi = lidar_settings.min_range, lidar_settings.max_range
    if msgtype == "velodyne_msgs/msg/VelodyneScan":
        return PacketDecoder(lidar_settings.model, lo, hi)
    if msgtype == "sensor_msgs/msg/PointCloud2":
        return PointCloud2Decoder(lo, hi)
    raise LidarError(f"no lidar decoder for message type {msgtype}")
