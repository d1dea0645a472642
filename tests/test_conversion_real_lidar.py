"""Real 3-D lidar logs (under shared/realdata beside the repository; what they are, where they
come from and how they are made: tests/data/real/README.md): KITTI HDL-64E scans as
PointCloud2, converted lidar-only and compared with kiss-icp's own pipeline, and a real Ouster
OS-0-128 capture as ouster-ros ``PacketMsg`` packets decoded with ouster-sdk. Each test is
skipped, naming the file, where its log is not there."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from forestdata.conversion.bag import BagSet, Trajectory, typestore
from forestdata.conversion.decoders import make_decoder
from forestdata.conversion.lidar import LidarError
from forestdata.conversion.ouster import imu_rows, read_metadata
from forestdata.conversion.profile import LidarConfig, load_profile
from forestdata.conversion.streams import read_small_streams

# shared/ lies beside the repository (for developers and CI alike); the project's owner
# places the files there
REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
KITTI_BAG = REALDATA / "kitti" / "kitti_raw_5scans.bag"
OUSTER_BAG = REALDATA / "ouster" / "512x10_raw.bag"
KITTI_TOPIC = "/kitti/velodyne_points"
LIDAR_TOPIC, IMU_TOPIC = "/os_node0/lidar_packets", "/os_node0/imu_packets"
METADATA_TOPIC = "/os_node0/metadata"

# kiss-icp's default settings (its pipeline's config), so that the conversion's odometry
# (kiss-icp's poses without the refinement) registers the same points; max_speed: the car
# drives faster than the default motion prior allows
KITTI_PROFILE = f"""name: kitti
topics:
  lidar: {{topic: {KITTI_TOPIC}, types: [sensor_msgs/msg/PointCloud2]}}
lidar: {{min_range: 0.0, max_range: 100.0}}
odometry: {{min_range: 0.0, max_range: 100.0, voxel_size: 1.0, subsample: 1, max_speed: 15.0}}
"""


def _needs(path: Path):
    """Skips the test where the real log ``path`` is missing (one line naming it)."""
    return pytest.mark.skipif(
        not path.is_file(), reason=f"real lidar log missing: {path} (tests/data/real/README.md)"
    )


needs_kitti, needs_ouster = _needs(KITTI_BAG), _needs(OUSTER_BAG)


def _forestdata(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "forestdata", *args], capture_output=True, text=True, timeout=300
    )


# --- KITTI ------------------------------------------------------------------------------------


@needs_kitti
def test_kitti_scans_convert_lidar_only_along_kiss_icps_trajectory(tmp_path, monkeypatch):
    from forestdata.conversion.pipeline import Options, process_trajectory
    from kiss_icp.datasets.rosbag import RosbagDataset
    from kiss_icp.pipeline import OdometryPipeline

    prof = tmp_path / "kitti.yaml"
    prof.write_text(KITTI_PROFILE)
    out = process_trajectory(
        Trajectory(KITTI_BAG.stem, [KITTI_BAG]),
        load_profile(prof),
        tmp_path / "out",
        "karlsruhe",
        "kitti",
        Options(progress=False, refine=False),
    )
    monkeypatch.chdir(tmp_path)  # kiss-icp's pipeline writes its results/ here
    kiss = OdometryPipeline(RosbagDataset(KITTI_BAG, topic=KITTI_TOPIC))
    kiss.run()
    # kiss-icp: T_lidar0_lidar per scan; the conversion: T_map_base (base = lidar here)
    ours = np.load(out / "scan_poses.npy")
    assert len(ours) == len(kiss.poses) == 5
    end = (np.linalg.inv(ours[0]) @ ours[-1])[:3, 3]
    travelled = np.linalg.norm(np.diff(kiss.poses[:, :3, 3], axis=0), axis=1).sum()
    assert travelled > 0.25  # m: the car moves
    assert np.linalg.norm(end - kiss.poses[-1][:3, 3]) < 0.01 * travelled
    avail = np.load(out / "observation.available.npy")
    assert len(avail) >= 4 and avail[1:, :2].all()  # every velocity label after the first
    assert np.load(out / "pose.valid.npy").all()
    v = np.load(out / "observation.velocity.linear.npy")
    assert np.isfinite(v).all() and 0.2 < np.abs(v[1:, 0]).mean() < 2.0  # m/s, forward


# --- Ouster -----------------------------------------------------------------------------------


def _without_metadata(src: Path, dst: Path) -> Path:
    """A copy of the Ouster bag without its metadata topic (raw messages copied as they are)."""
    from rosbags.rosbag1 import Reader, Writer

    ts = typestore()
    with Reader(src) as reader, Writer(dst) as writer:
        conns = {}
        for c in reader.connections:
            if c.topic != METADATA_TOPIC:
                conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=ts)
        for c, t, raw in reader.messages():
            if c.id in conns:
                writer.write(conns[c.id], t, raw)
    return dst


@needs_ouster
def test_a_real_ouster_capture_decodes_into_one_deskewable_scan():
    with BagSet([OUSTER_BAG]) as bag:
        decoder = make_decoder(bag, LIDAR_TOPIC, LidarConfig(min_range=0.3, max_range=100.0))
        frames = list(decoder.frames(bag.messages({"lidar": LIDAR_TOPIC})))
        last_packet = max(t for _, t, _ in bag.messages({"lidar": LIDAR_TOPIC}))
    assert [len(f.bufs) for _, f in frames] == [32]  # 512 columns, 16 a packet
    scan = decoder.decode(frames[0][1])
    assert scan.points.shape[0] > 10_000 and scan.points.shape[1] == 3
    r = np.linalg.norm(scan.points, axis=1)
    assert r.min() >= 0.3 and r.max() <= 100.0
    # the columns' own times: one 10 Hz turn (511 of 512 column steps), ending near the
    # log time of the last packet (the smallest receive delay of the frame sets the offset)
    assert 0.098 < scan.times.max() - scan.times.min() < 0.1
    assert scan.stamp == scan.times.max() and abs(scan.stamp - last_packet) < 0.005
    assert np.isfinite(scan.intensity).all() and scan.intensity.max() > 0


@needs_ouster
def test_ouster_imu_packets_are_decoded_into_base_frame_rows():
    with BagSet([OUSTER_BAG]) as bag:
        streams = read_small_streams(bag, {"imu": IMU_TOPIC}, None, np.eye(4))
        packets = [(t, m) for _, t, m in bag.messages({"imu": IMU_TOPIC})]
        rows, skipped = imu_rows(read_metadata(bag, IMU_TOPIC), IMU_TOPIC, packets)
        cut = [*packets[:3], (packets[3][0], type(packets[3][1])(buf=packets[3][1].buf[:20]))]
        assert len(imu_rows(read_metadata(bag, IMU_TOPIC), IMU_TOPIC, cut)[0]) == 3
    assert len(streams.imu.t) == len(rows) == 10 and skipped == 0  # 100 Hz for 0.1 s
    assert np.all(np.diff(streams.imu.t) > 0.009)
    g = np.linalg.norm(streams.imu.acc, axis=1)
    assert np.all(np.abs(g - 9.81) < 0.6)  # m/s^2: standing still
    assert np.abs(streams.imu.gyro).max() < 0.05  # rad/s


@needs_ouster
def test_ouster_metadata_from_a_json_file_named_in_the_profile(tmp_path):
    with BagSet([OUSTER_BAG]) as bag:
        text = read_metadata(bag, LIDAR_TOPIC)
    meta = tmp_path / "os0.json"
    meta.write_text(text)
    bare = _without_metadata(OUSTER_BAG, tmp_path / "bare.bag")
    with BagSet([bare]) as bag:
        with pytest.raises(
            LidarError, match=f"bare.bag: {LIDAR_TOPIC}: Ouster packets without sensor"
        ):
            make_decoder(bag, LIDAR_TOPIC, LidarConfig())
        decoder = make_decoder(bag, LIDAR_TOPIC, LidarConfig(metadata=str(meta)))
        (_, frame), *_ = decoder.frames(bag.messages({"lidar": LIDAR_TOPIC}))
        assert decoder.decode(frame).points.shape[0] > 10_000
    with pytest.raises(LidarError, match="nowhere.json: no such Ouster metadata file"):
        with BagSet([bare]) as bag:
            make_decoder(bag, LIDAR_TOPIC, LidarConfig(metadata=str(tmp_path / "nowhere.json")))


@needs_ouster
def test_inspect_writes_a_profile_for_ouster_packets(tmp_path):
    out = tmp_path / "os0.yaml"
    r = _forestdata("inspect", str(OUSTER_BAG), "--write-profile", str(out))
    assert r.returncode == 0, r.stderr
    prof = load_profile(out)
    assert prof.topics["lidar"].topic == LIDAR_TOPIC
    assert prof.topics["imu"].topic == IMU_TOPIC
    assert (prof.frames.lidar, prof.frames.imu) == ("os_sensor", "os_imu")
    assert METADATA_TOPIC in out.read_text()


@needs_ouster
def test_a_damaged_ouster_packet_makes_its_frame_corrupt_and_a_foreign_one_an_error():
    with BagSet([OUSTER_BAG]) as bag:
        decoder = make_decoder(bag, LIDAR_TOPIC, LidarConfig())
        packets = list(bag.messages({"lidar": LIDAR_TOPIC}))
    role, t, msg = packets[5]
    cut = (role, t, type(msg)(buf=msg.buf[:100]))  # a packet cut short
    (_, frame), *_ = decoder.frames([*packets[:5], cut, *packets[6:]])
    assert frame.damaged == 1
    with pytest.raises(LidarError, match="1 damaged Ouster lidar packets"):
        decoder.decode(frame)
    with pytest.raises(LidarError, match="an Ouster lidar packet of 100 bytes"):
        list(decoder.frames([cut, *packets]))
