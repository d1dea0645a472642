"""Ouster packets without real data: ouster-sdk encodes scans of a known scene (a box room: a
flat floor, four walls and a ceiling) seen by a sensor driving at a constant velocity into
ouster-ros ``PacketMsg`` lidar packets, written with the sensor metadata into a ROS 1 bag, and
``forestdata convert`` (a lidar-only profile) turns them into points on the room's planes and
velocity labels of the known motion."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from forestdata.conversion.bag import BagSet, typestore
from forestdata.conversion.decoders import make_decoder
from forestdata.conversion.lidar import LidarError
from forestdata.conversion.ouster import METADATA_TYPE, PACKET_TYPE
from forestdata.conversion.profile import LidarConfig
from ouster.sdk import core

LIDAR_TOPIC, METADATA_TOPIC = "/ouster/lidar_packets", "/ouster/metadata"
SPEED = 1.0  # m/s, along the sensor's x axis, no rotation
N_SCANS = 20  # 10 Hz: 2 s
SENSOR_T0 = 100.0  # s, the sensor clock (since boot) at the first column
LOG_T0 = 1_700_000_000.0  # s, the log time of the first column
DELAY = 0.002  # s, log time - sensor time of a packet's last column (receive delay)
# the room in the world frame (the sensor's frame at the first column): planes a.x = b
ROOM = [((0, 0, 1), -1.2), ((0, 0, 1), 2.5), ((1, 0, 0), -7.0), ((1, 0, 0), 11.0)]
ROOM += [((0, 1, 0), -4.0), ((0, 1, 0), 5.0)]
PROFILE = f"""name: os1
topics:
  lidar: {{topic: {LIDAR_TOPIC}, types: [{PACKET_TYPE}]}}
lidar: {{min_range: 0.3, max_range: 50.0}}
odometry: {{min_range: 0.3, max_range: 50.0}}
"""


def _ranges(info, lut, position: np.ndarray) -> np.ndarray:
    """Range (mm, uint32, H x W) of each beam to the nearest plane of ``ROOM`` from the sensor
    at ``position`` (W x 3, m, world frame, one per column)."""
    p1 = lut(np.full((info.h, info.w), 1000, np.uint32))  # m, the points at 1 m and 2 m
    d = lut(np.full((info.h, info.w), 2000, np.uint32)) - p1  # per m of range
    origin = p1 - d + position[None, :, :]  # the beam's point at range 0, world frame
    best = np.full((info.h, info.w), np.inf)
    for normal, offset in ROOM:
        a = np.asarray(normal, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = (offset - origin @ a) / (d @ a)
        best = np.where((r > 0) & (r < best), r, best)
    return np.round(1000 * best).astype(np.uint32)


def sensor_metadata() -> str:
    """The JSON of an OS-1-64 of ouster-sdk's design values, 512x10, the LEGACY packet
    profile, with the UDP ports a running sensor has (ouster-sdk reads a lidar port 0 as
    lidar output off)."""
    meta = json.loads(core.SensorInfo.from_default(core.LidarMode._512x10).to_json_string())
    meta["config_params"].update(udp_port_lidar=7502, udp_port_imu=7503)
    return json.dumps(meta)


def _column_times(info, k: int) -> np.ndarray:
    """Sensor time (s) of each column of scan ``k``: one turn of 0.1 s, 10 Hz."""
    return SENSOR_T0 + 0.1 * k + 0.1 * np.arange(info.w) / info.w


def _position(t: np.ndarray) -> np.ndarray:
    """Sensor position (m, world frame) at sensor times ``t`` (s)."""
    return np.stack([SPEED * (t - SENSOR_T0), 0 * t, 0 * t], axis=-1)


def write_ouster_bag(path: Path, with_metadata: bool = True) -> Path:
    """A ROS 1 bag of ``N_SCANS`` encoded lidar frames of the sensor ``sensor_metadata`` and,
    ``with_metadata``, its JSON on ``METADATA_TOPIC``."""
    from rosbags.rosbag1 import Writer

    info = core.SensorInfo(sensor_metadata())
    fmt, lut = core.PacketFormat(info), core.XYZLut(info)
    ts = typestore()
    packet, string = ts.types[PACKET_TYPE], ts.types[METADATA_TYPE]
    with Writer(path) as writer:
        lidar = writer.add_connection(LIDAR_TOPIC, PACKET_TYPE, typestore=ts)
        if with_metadata:
            meta = writer.add_connection(METADATA_TOPIC, METADATA_TYPE, typestore=ts)
            raw = ts.serialize_ros1(string(data=sensor_metadata()), METADATA_TYPE)
            writer.write(meta, int(LOG_T0 * 1e9) - 10**6, raw)
        for k in range(N_SCANS):
            t = _column_times(info, k)
            frame = core.LidarFrame(info)
            frame.field("RANGE")[:] = _ranges(info, lut, _position(t))
            frame.timestamp[:] = np.round(t * 1e9).astype(np.uint64)
            frame.measurement_id[:] = np.arange(info.w)
            frame.status[:] = 0xFFFFFFFF  # every column valid
            frame.frame_id = k
            for p in core.frame_to_packets(frame, fmt, info.init_id, info.sn):
                last = fmt.packet_header(core.ColHeader.TIMESTAMP, p.buf).max() * 1e-9
                log_ns = int(round((last - SENSOR_T0 + LOG_T0 + DELAY) * 1e9))
                raw = ts.serialize_ros1(packet(buf=np.asarray(p.buf)), PACKET_TYPE)
                writer.write(lidar, log_ns, raw)
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    return write_ouster_bag(tmp_path_factory.mktemp("ouster") / "os1.bag")


def test_encoded_packets_decode_onto_the_rooms_planes_at_their_column_times(bag):
    with BagSet([bag]) as bags:
        decoder = make_decoder(bags, LIDAR_TOPIC, LidarConfig(min_range=0.3, max_range=50.0))
        frames = list(decoder.frames(bags.messages({"lidar": LIDAR_TOPIC})))
    assert [len(f.bufs) for _, f in frames] == [32] * N_SCANS  # 512 columns, 16 a packet
    for k, (_, frame) in enumerate(frames):
        scan = decoder.decode(frame)
        assert scan.points.shape == (64 * 512, 3)  # every beam hits the room
        # the columns' sensor times on the log time, by the receive delay
        sensor_t = scan.times - (LOG_T0 + DELAY) + SENSOR_T0
        assert np.allclose(np.unique(sensor_t), _column_times(decoder.info, k), atol=1e-6)
        world = scan.points + _position(sensor_t)
        off_plane = np.min([np.abs(world @ np.asarray(a, float) - b) for a, b in ROOM], axis=0)
        assert off_plane.max() < 0.002  # m: the 1 mm range resolution, rounded


def test_convert_labels_the_known_velocity(bag, tmp_path, forestdata_cli):
    prof = tmp_path / "os1.yaml"
    prof.write_text(PROFILE)
    out = tmp_path / "dataset"
    code, _, err = forestdata_cli(
        "convert", bag, out, "--profile", prof, "--site", "lab", "--quiet"
    )
    assert code == 0, err
    table = pq.read_table(next((out / "data").rglob("*.parquet")))
    v = np.stack(table.column("label.velocity.linear").to_numpy(zero_copy_only=False))
    # the relative rotation over each frame interval, a unit quaternion (w, x, y, z)
    q = np.stack(table.column("label.velocity.angular").to_numpy(zero_copy_only=False))
    assert len(v) == N_SCANS
    # m/s in base (= the sensor frame): straight ahead along x, no rotation. The bag starts
    # in motion: the first scan is not deskewed (no motion yet) and each scan is deskewed by
    # the last interval's motion, so the labels of the first second swing about the speed
    # (up to 0.37 m/s off, the error halving every few scans) before they settle onto it
    assert np.abs(v[1:, 0] - SPEED).max() < 0.45
    assert np.abs(v[-8:, 0] - SPEED).max() < 0.04
    assert np.abs(v[1:, 1:]).max() < 0.05
    assert np.abs(q[1:, 1:]).max() < 0.002  # rad/2: under 0.03 degrees a frame


def test_packets_without_metadata_are_one_error_naming_the_topic(tmp_path, forestdata_cli):
    bare = write_ouster_bag(tmp_path / "bare.bag", with_metadata=False)
    prof = tmp_path / "os1.yaml"
    prof.write_text(PROFILE)
    out = tmp_path / "dataset"
    code, _, err = forestdata_cli(
        "convert", bare, out, "--profile", prof, "--site", "lab", "--quiet"
    )
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith(f"error: {bare}: {LIDAR_TOPIC}: Ouster packets without sensor")
    assert f"no {METADATA_TOPIC} message" in line and "lidar.metadata" in line
    assert not out.exists() or not any(out.rglob("*.parquet"))


def test_without_ouster_sdk_the_packets_are_one_error_saying_how_to_install_it(bag, monkeypatch):
    for name in [m for m in sys.modules if m == "ouster" or m.startswith("ouster.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "ouster", None)  # import ouster: ImportError
    with BagSet([bag]) as bags:
        with pytest.raises(
            LidarError,
            match=rf"os1.bag: {LIDAR_TOPIC}: Ouster packets need ouster-sdk: "
            r"pip install --no-deps 'ouster-sdk==1\.0\.1'",
        ):
            make_decoder(bags, LIDAR_TOPIC, LidarConfig())
