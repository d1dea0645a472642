"""Write ``kitti/kitti_raw_5scans.bag`` (ROS 1) from KITTI raw Velodyne HDL-64E scans.

Usage (the scans as KITTI ships them: ``NNNNNNNNNN.bin``, float32 x, y, z, reflectance):

    python tests/data/real/make_kitti_bag.py SCAN_DIR tests/data/real/kitti/kitti_raw_5scans.bag

Each scan becomes one ``sensor_msgs/PointCloud2`` on ``/kitti/velodyne_points`` (frame
``velodyne``; fields x, y, z, intensity as float32; no per-point time: KITTI's scans have none),
voxel-thinned to the first point (in the scan's order) of each ``VOXEL_M`` cube. The scans
are stamped 0.1 s apart (the HDL-64E's 10 Hz) from ``T0_S`` (the source has no timestamps
file), header stamp = log time.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

VOXEL_M = 0.2  # m, edge of the thinning voxel
T0_S = 1_317_000_000.0  # s, stamp of the first scan (nominal: 2011-09-26, a KITTI raw day)
PERIOD_S = 0.1  # s, the HDL-64E's turn
TOPIC = "/kitti/velodyne_points"


def thin(points: np.ndarray, voxel: float) -> np.ndarray:
    """The first row of ``points`` (N, 4) in each ``voxel``-m cube of its x, y, z, in order."""
    keys = np.floor(points[:, :3] / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def write_bag(scan_dir: Path, out: Path) -> list[int]:
    """Write the bag; returns the points per scan."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    PF = T["sensor_msgs/msg/PointField"]
    fields = [PF(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    fields.append(PF(name="intensity", offset=12, datatype=7, count=1))
    scans = sorted(Path(scan_dir).glob("*.bin"))
    if not scans:
        raise SystemExit(f"{scan_dir}: no .bin scans")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)
    counts = []
    with Writer(out) as writer:
        conn = writer.add_connection(TOPIC, "sensor_msgs/msg/PointCloud2", typestore=ts)
        for k, path in enumerate(scans):
            pts = thin(np.fromfile(path, dtype="<f4").reshape(-1, 4), VOXEL_M)
            t = T0_S + PERIOD_S * k
            sec, nsec = int(t), int(round((t - int(t)) * 1e9))
            header = T["std_msgs/msg/Header"](
                seq=k,
                stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                frame_id="velodyne",
            )
            msg = T["sensor_msgs/msg/PointCloud2"](
                header=header,
                height=1,
                width=len(pts),
                fields=fields,
                is_bigendian=False,
                point_step=16,
                row_step=16 * len(pts),
                data=np.frombuffer(pts.astype("<f4").tobytes(), np.uint8),
                is_dense=True,
            )
            writer.write(conn, sec * 1_000_000_000 + nsec, ts.serialize_ros1(msg, msg.__msgtype__))
            counts.append(len(pts))
    return counts


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    n = write_bag(Path(sys.argv[1]), Path(sys.argv[2]))
    print(f"wrote {sys.argv[2]}: {len(n)} scans, {n} points")
