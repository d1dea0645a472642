"""Lidar decoding: raw Velodyne packets (velodyne-decoder), PointCloud2 (numpy) or Ouster
packets (ouster-sdk, ``conversion/ouster.py``) to ``Scan``s.

Every decoder has ``frames(messages)``, the bag's ``(role, log time s, msg)`` lidar messages
as ``(log time s, frame)`` with one frame per scan (a VelodyneScan or PointCloud2 message is
one; Ouster packets are grouped), and ``decode(frame)``, which returns a ``Scan`` in the
lidar frame with absolute per-point times, or ``None`` for a frame with no usable point
(empty, all NaN, all out of range); the caller counts those as missing lidar frames.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from forestdata.errors import UserError

#: PointCloud2 ``PointField.datatype`` codes -> numpy type.
_PC2_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
#: Per-point time field names, in order of preference.
TIME_FIELDS = ("time", "t", "timestamp", "time_stamp", "offset_time")
INTENSITY_FIELDS = ("intensity", "reflectivity", "i")


class LidarError(UserError, ValueError):
    """A lidar message cannot be decoded with the profile's settings."""


@dataclass
class Scan:
    """One lidar turn, in the lidar frame.

    ``points`` (N, 3) float64 m; ``intensity`` (N,) float32; ``times`` (N,) float64 absolute s;
    ``stamp``: the scan's reference time, s (the latest point time: kiss-icp deskews to the
    end of the scan).
    """

    points: np.ndarray
    intensity: np.ndarray
    times: np.ndarray
    stamp: float


def finish_scan(xyz, intensity, times, stamp_fallback, min_range, max_range) -> Scan | None:
    """The ``Scan`` of the points (N, 3) m within ``min_range`` .. ``max_range`` with finite
    times (s); its stamp their latest time (``stamp_fallback`` s without one); ``None``
    if no point is left."""
    xyz, times = np.asarray(xyz), np.asarray(times, dtype=np.float64)
    if xyz.dtype not in (np.float32, np.float64):  # big-endian or integer fields
        xyz = xyz.astype(np.float64)
    r2 = np.einsum("ij,ij->i", xyz, xyz)  # NaN / inf coordinates fail the range test
    keep = (r2 >= min_range**2) & (r2 <= max_range**2) & np.isfinite(times)
    if not keep.any():
        return None
    times = times[keep]
    stamp = float(times.max()) if times.size else stamp_fallback
    return Scan(
        xyz[keep].astype(np.float64),
        np.asarray(intensity, dtype=np.float32)[keep],
        times,
        stamp,
    )


def _bytes(data) -> bytes:
    """A packet payload (numpy uint8 array from rosbags, or bytes) as bytes."""
    return data.tobytes() if isinstance(data, np.ndarray) else bytes(data)


class MessageFrames:
    """For decoders whose every message is one scan."""

    def frames(self, messages) -> Iterator[tuple[float, object]]:
        """``(log time s, msg)`` of ``(role, log time s, msg)``: each message is a frame."""
        for _, log_time, msg in messages:
            yield log_time, msg


class PacketDecoder(MessageFrames):
    """Raw ``velodyne_msgs/VelodyneScan`` messages to scans, for a velodyne-decoder model name
    (``HDL32E``, ``VLP16``, ``VLP32C``, ``VLS128``, ...). Keeps all returns of dual-return data."""

    def __init__(self, model: str, min_range: float = 1.0, max_range: float = 100.0) -> None:
        import velodyne_decoder as vd

        if not hasattr(vd.Model, model):
            names = [m for m in dir(vd.Model) if m[0].isupper()]
            raise LidarError(f"unknown Velodyne model '{model}' (velodyne-decoder knows {names})")
        self.vd = vd
        self.decoder = vd.ScanDecoder(vd.Config(model=getattr(vd.Model, model)))
        self.min_range, self.max_range = min_range, max_range

    def decode(self, msg) -> Scan | None:
        vd = self.vd
        if not msg.packets:
            return None
        pv = vd.PacketVector(
            [
                vd.VelodynePacket(p.stamp.sec + 1e-9 * p.stamp.nanosec, _bytes(p.data))
                for p in msg.packets
            ]
        )
        try:
            stamp, pts = self.decoder.decode(pv, as_pcl_structs=False)
        except RuntimeError as e:  # damaged packet bytes (wrong model id, bad block flags, ...)
            raise LidarError(f"undecodable Velodyne packets: {e}") from e
        if pts is None or len(pts) == 0:
            return None
        # columns: x y z intensity time(relative to stamp.host) column ring return_type
        return finish_scan(
            pts[:, :3],
            pts[:, 3],
            stamp.host + pts[:, 4].astype(np.float64),
            stamp.host,
            self.min_range,
            self.max_range,
        )


def pointcloud2_array(msg) -> np.ndarray:
    """A PointCloud2 message as a structured array (fields, offsets, point_step, endianness)."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in _PC2_TYPES:
            raise LidarError(f"PointCloud2 field '{f.name}' has unknown datatype {f.datatype}")
        names.append(f.name)
        formats.append(
            (order + _PC2_TYPES[f.datatype], (f.count,))
            if f.count > 1
            else order + _PC2_TYPES[f.datatype]
        )
        offsets.append(f.offset)
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step}
    )
    n = msg.width * msg.height
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.height > 1 and msg.row_step != msg.width * msg.point_step:  # padded rows
        data = data.reshape(msg.height, msg.row_step)[:, : msg.width * msg.point_step]
    if data.size < n * msg.point_step:
        raise LidarError(
            f"PointCloud2 data holds {data.size} bytes, expected {n * msg.point_step} "
            f"({n} points x {msg.point_step})"
        )
    return np.frombuffer(np.ascontiguousarray(data).tobytes()[: n * msg.point_step], dtype=dtype)


class PointCloud2Decoder(MessageFrames):
    """``sensor_msgs/PointCloud2`` to scans.

    Per-point times: the first field named one of ``TIME_FIELDS``. Values above 1e15 are
    absolute ns, above 1e8 absolute s; integer fields are ns relative to ``header.stamp``
    (Ouster ``t``, Livox ``offset_time``); float fields are s relative to ``header.stamp``
    (Velodyne ``time``). Without a time field all points get ``header.stamp`` (deskewing off).
    """

    def __init__(self, min_range: float = 1.0, max_range: float = 100.0) -> None:
        self.min_range, self.max_range = min_range, max_range

    def decode(self, msg) -> Scan | None:
        if msg.width * msg.height == 0:
            return None
        a = pointcloud2_array(msg)
        for k in "xyz":
            if k not in a.dtype.names:
                raise LidarError(f"PointCloud2 has no '{k}' field (fields: {a.dtype.names})")
        xyz = np.stack([a["x"], a["y"], a["z"]], axis=1)
        ik = next((k for k in INTENSITY_FIELDS if k in a.dtype.names), None)
        intensity = a[ik].astype(np.float32) if ik else np.zeros(len(a), np.float32)
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        tk = next((k for k in TIME_FIELDS if k in a.dtype.names), None)
        if tk is None:
            times = np.full(len(a), stamp)
        else:
            raw = a[tk].astype(np.float64)
            finite = raw[np.isfinite(raw)]
            peak = float(np.abs(finite).max()) if finite.size else 0.0
            if peak > 1e15:
                times = raw * 1e-9
            elif peak > 1e8:
                times = raw
            elif a.dtype[tk].kind in "iu":
                times = stamp + raw * 1e-9
            else:
                times = stamp + raw
        return finish_scan(xyz, intensity, times, stamp, self.min_range, self.max_range)
