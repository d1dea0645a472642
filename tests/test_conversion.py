"""Conversion units: profiles, bag reading, inspect, lidar decoding, heightmaps, resampling."""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from forestdata.conversion.bag import (
    BagError,
    BagSet,
    DamagedBagWarning,
    MissingTopicError,
    Trajectory,
    find_trajectories,
)
from forestdata.conversion.heightmap import RollingMap, heightmap
from forestdata.conversion.inspect import inspect_bag
from forestdata.conversion.lidar import PacketDecoder, PointCloud2Decoder, pointcloud2_array
from forestdata.conversion.profile import ProfileError, load_profile, shipped_profiles
from forestdata.conversion.resample import (
    clean_stamps,
    grid_index,
    grid_length,
    hold_command,
    window_mean,
)
from test_conversion_synthetic import Motion, write_bag

# shared/ lies beside the repository (for developers and CI alike)
NEBULA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "velodyne-nebula"
VLP16 = NEBULA / "vlp16" / "1673400471837873222"
VLP32 = NEBULA / "vlp32" / "1713492677464078412"
VLS128 = NEBULA / "vls128" / "1614315746471294674"
#: the real Velodyne bags sit in the workspace's shared/ beside the project (CI's clone has it)
needs_nebula = pytest.mark.skipif(not NEBULA.is_dir(), reason=f"no real Velodyne bags in {NEBULA}")


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bags") / "run_00.bag", Motion(duration=2.0))


# --- profiles ---------------------------------------------------------------------------------


def test_shipped_profiles_load():
    assert {"montmorency", "simulator"} <= set(shipped_profiles())
    p = load_profile("montmorency")
    assert p.topics["lidar"].types == ["velodyne_msgs/msg/VelodyneScan"]
    assert p.lidar.model == "HDL32E"
    assert load_profile("simulator").terrain_classes[0] == "packed_soil"


def test_profile_errors(tmp_path):
    with pytest.raises(ProfileError, match="no shipped profile 'nope'"):
        load_profile("nope")
    bad = tmp_path / "bad.yaml"
    bad.write_text("topics:\n  sonar: {types: [x/msg/Y]}\n")
    with pytest.raises(ProfileError, match="unknown topic role 'sonar'"):
        load_profile(bad)
    bad.write_text("topics:\n  imu: {types: [sensor_msgs/msg/Imu]}\n")
    with pytest.raises(ProfileError, match="topics.lidar is required"):
        load_profile(bad)


def test_user_profile_overrides_defaults(tmp_path):
    f = tmp_path / "robot.yaml"
    f.write_text(
        "name: myrobot\ntopics:\n  lidar: {topic: /points, types: [sensor_msgs/msg/PointCloud2]}\n"
        "odometry: {voxel_size: 0.3}\n"
    )
    p = load_profile(f)
    assert p.name == "myrobot"
    assert p.odometry.voxel_size == 0.3
    assert p.odometry.max_range == 40.0  # default kept


# --- bags ---------------------------------------------------------------------------------------


def test_roles_by_name_and_by_type(small_bag):
    prof = load_profile("simulator")  # expects /velodyne_packets: the bag has /velodyne_points
    with BagSet([small_bag]) as bag:
        roles, notes = bag.resolve_roles(prof)
    assert roles["lidar"] == "/velodyne_points"
    assert "by type" in notes["lidar"] and "set topics.lidar.topic" in notes["lidar"]
    assert roles["imu"] == "/imu/data" and notes["imu"] == "by name"
    assert roles["ground_truth"] == "/ground_truth/odom"
    assert "terrain" not in roles


def test_missing_required_topic_lists_bag_and_profile(tmp_path):
    bag = write_bag(tmp_path / "noimu.bag", Motion(duration=1.0), drop_topics=("/imu/data",))
    with BagSet([bag]) as b, pytest.raises(MissingTopicError) as e:
        b.resolve_roles(load_profile("simulator"))
    msg = str(e.value)
    assert "['imu']" in msg and "/velodyne_points  [sensor_msgs/msg/PointCloud2]" in msg
    assert "imu: topic '/imu/data' of type ['sensor_msgs/msg/Imu']" in msg
    assert str(bag) in msg


def test_inspect_reports_topics_rates_and_roles(small_bag):
    text = inspect_bag(Trajectory("run_00", [small_bag]), load_profile("simulator"))
    line = next(ln for ln in text.splitlines() if ln.startswith("/imu/data"))
    assert "sensor_msgs/msg/Imu" in line and " 200 " in line and "100.00" in line
    assert line.rstrip().endswith("imu")
    assert "set topics.lidar.topic: /velodyne_points" in text


def test_truncated_and_missing_bags_give_clear_errors(tmp_path, small_bag, monkeypatch):
    scratch = tmp_path / "scratch"  # where the repaired copies go: empty again after each bag
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    cut = tmp_path / "cut.bag"
    data = small_bag.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # read up to its last complete record, with a warning
    with pytest.warns(DamagedBagWarning, match="cut.bag: damaged bag, cut short"):
        with BagSet([cut]) as b:
            assert 0 < sum(1 for _ in b.messages({"imu": "/imu/data"})) < 200
    stub = tmp_path / "stub.bag"  # cut before its first message: nothing to recover
    stub.write_bytes(data[:4200])
    with pytest.raises(BagError, match="stub.bag: cannot open bag: .*nothing to recover"):
        with BagSet([stub]):
            pass
    assert list(scratch.iterdir()) == []  # a failed open leaves no temporary copy behind
    with pytest.raises(BagError, match="no such bag"):
        with BagSet([tmp_path / "nothing.bag"]):
            pass
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(BagError, match="junk.bag: cannot open bag"):
        with BagSet([junk]):
            pass


def test_find_trajectories_groups_split_bags(tmp_path):
    # split parts of one run: contiguous in time
    write_bag(tmp_path / "a_01_0.bag", Motion(duration=1.0), t0=1000.0, with_camera=False)
    write_bag(tmp_path / "a_01_1.bag", Motion(duration=1.0), t0=1001.0, with_camera=False)
    # two different runs named like split parts, far apart in time: not grouped
    write_bag(tmp_path / "b_00.bag", Motion(duration=1.0), t0=5000.0, with_camera=False)
    write_bag(tmp_path / "b_01.bag", Motion(duration=1.0), t0=9000.0, with_camera=False)
    trajs = {t.name: [p.name for p in t.paths] for t in find_trajectories(tmp_path)}
    assert trajs == {
        "a_01": ["a_01_0.bag", "a_01_1.bag"],
        "b_00": ["b_00.bag"],
        "b_01": ["b_01.bag"],
    }
    # sites.yaml naming the file stems overrides the grouping
    trajs = find_trajectories(tmp_path, sites={"a_01_0": {}, "a_01_1": {}})
    assert {t.name for t in trajs} >= {"a_01_0", "a_01_1"}


# --- lidar --------------------------------------------------------------------------------------


@needs_nebula
@pytest.mark.parametrize(
    "path, model, topic, fmt, min_points",
    [
        (VLP16, "VLP16", "/velodyne_packets", None, 10000),
        (VLP32, "VLP32C", "/sensing/lidar/front/velodyne_packets", None, 20000),
        (VLS128, "VLS128", "/velodyne_packets", "cdr", 100000),
    ],
)
def test_real_velodyne_packets_decode(path, model, topic, fmt, min_points):
    dec = PacketDecoder(model, min_range=0.3, max_range=200.0)
    with BagSet([path], assume_serialization=fmt) as bag:
        scans = [dec.decode(m) for _, _, m in bag.messages({"lidar": topic})]
    scans = [s for s in scans if s is not None]
    assert len(scans) >= 3
    for s in scans:
        assert s.points.shape[0] > min_points
        assert np.isfinite(s.points).all()
        span = s.times.max() - s.times.min()
        assert 0.03 < span < 0.11  # one turn at 10 Hz (the VLS-128 bag: a partial turn)
        assert s.stamp == s.times.max()
    # indoors: returns within a room-sized range, some above and some below the sensor
    r = np.linalg.norm(scans[0].points, axis=1)
    assert np.median(r) < 30
    assert (scans[0].points[:, 2] > 0).any() and (scans[0].points[:, 2] < 0).any()


@needs_nebula
def test_vls128_bag_refused_with_clear_error_without_fallback():
    with pytest.raises(BagError, match="--assume-serialization cdr"):
        with BagSet([VLS128]):
            pass


def test_unknown_velodyne_model():
    with pytest.raises(ValueError, match="unknown Velodyne model 'HDL99'"):
        PacketDecoder("HDL99")


def _pc2(ts, rec: np.ndarray, bigendian=False, extra_pad=0):
    PF = ts.types["sensor_msgs/msg/PointField"]
    code = {"f4": 7, "f8": 8, "u2": 4, "u4": 6}
    fields, off = [], 0
    for name in rec.dtype.names:
        fields.append(
            PF(
                name=name,
                offset=rec.dtype.fields[name][1],
                datatype=code[rec.dtype[name].str[1:]],
                count=1,
            )
        )
        off += 1
    data = rec.tobytes()
    step = rec.dtype.itemsize
    H = ts.types["std_msgs/msg/Header"]
    hdr = H(
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=100, nanosec=500_000_000), frame_id="l"
    )
    return ts.types["sensor_msgs/msg/PointCloud2"](
        header=hdr,
        height=1,
        width=len(rec),
        fields=fields,
        is_bigendian=bigendian,
        point_step=step,
        row_step=step * len(rec),
        data=np.frombuffer(data, np.uint8),
        is_dense=True,
    )


@pytest.mark.parametrize("endian", ["<", ">"])
def test_pointcloud2_fields_offsets_endianness_time(endian):
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.LATEST)
    # padded layout: x y z at 0/4/8, 4 pad bytes, intensity float64 at 16, ring u2, time f4
    dt = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": [endian + "f4"] * 3 + [endian + "f8", endian + "u2", endian + "f4"],
            "offsets": [0, 4, 8, 16, 24, 28],
            "itemsize": 36,
        }
    )
    rec = np.zeros(5, dtype=dt)
    rec["x"] = [1, 2, 3, 4, np.nan]
    rec["y"], rec["z"] = 2.0, 0.5
    rec["intensity"] = [10, 20, 30, 40, 50]
    rec["time"] = [0.0, 0.01, 0.02, 0.03, 0.04]
    msg = _pc2(ts, rec, bigendian=endian == ">")
    a = pointcloud2_array(msg)
    np.testing.assert_array_equal(a["ring"], 0)
    scan = PointCloud2Decoder(min_range=0.1, max_range=100).decode(msg)
    assert len(scan.points) == 4  # the NaN point is dropped
    np.testing.assert_allclose(scan.points[:, 0], [1, 2, 3, 4])
    np.testing.assert_allclose(scan.intensity, [10, 20, 30, 40])
    np.testing.assert_allclose(scan.times, 100.5 + np.array([0, 0.01, 0.02, 0.03]), atol=1e-6)
    assert scan.stamp == pytest.approx(100.53)


def test_pointcloud2_integer_ns_times_and_all_nan():
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.LATEST)
    rec = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("t", "<u4")])
    rec["x"] = 5.0
    rec["t"] = [0, 50_000_000, 99_000_000]  # Ouster style: ns relative to header.stamp
    scan = PointCloud2Decoder().decode(_pc2(ts, rec))
    np.testing.assert_allclose(scan.times - 100.5, [0, 0.05, 0.099], atol=1e-6)
    rec["x"] = np.nan
    assert PointCloud2Decoder().decode(_pc2(ts, rec)) is None


# --- heightmap ------------------------------------------------------------------------------------


def test_heightmap_closed_form_plane_and_orientation():
    # a plane z = 0.1 * x in the map frame, dense points
    g = np.arange(-1.5, 1.5, 0.01)
    X, Y = np.meshgrid(g, g)
    pts = np.stack([X.ravel(), Y.ravel(), 0.1 * X.ravel()], 1)
    inten = np.where(pts[:, 1] > 0, 50.0, 10.0)
    pos = np.array([0.0, 0.0, -0.3])
    h, m = heightmap(pts, inten, pos, yaw=0.0, cells=8, size_m=2.0)
    assert m.all()
    # row 0 = front (x = +0.875 m), col 0 = left (y > 0)
    assert h[0, 0, 3] == pytest.approx(0.1 * 0.875 + 0.3, abs=2e-3)
    assert h[0, 7, 3] == pytest.approx(0.1 * -0.875 + 0.3, abs=2e-3)
    assert h[2, 3, 0] == pytest.approx(50.0) and h[2, 3, 7] == pytest.approx(10.0)
    assert h[1].max() < 0.01  # std within a 25 cm cell of a 10 % slope
    # turned left by 90 degrees: front is +y, left is -x
    h90, _ = heightmap(pts, inten, pos, yaw=np.pi / 2, cells=8, size_m=2.0)
    assert h90[0, 0, 0] == pytest.approx(0.1 * -0.875 + 0.3, abs=2e-3)
    assert h90[2, 0, 4] == pytest.approx(50.0)  # front row: +y side


def test_heightmap_empty_cells_are_masked_with_fill():
    pts = np.array([[0.05, 0.05, 0.2], [0.06, 0.04, 0.4]])
    h, m = heightmap(pts, np.array([1.0, 3.0]), np.zeros(3), 0.0, cells=4, size_m=2.0)
    assert m.sum() == 1
    r, c = np.argwhere(m)[0]
    assert (r, c) == (1, 1)
    assert h[0, r, c] == pytest.approx(0.3) and h[1, r, c] == pytest.approx(0.1)
    assert h[2, r, c] == pytest.approx(2.0)
    assert (h[:, ~m] == 0).all()


def test_rolling_map_is_bounded():
    rm = RollingMap(max_scans=3, radius=1.0)
    n = []
    for k in range(10):
        pts = np.random.default_rng(k).uniform(-5, 5, (1000, 3))
        rm.add(pts, np.ones(1000), np.zeros(3))
        n.append(int((np.linalg.norm(pts[:, :2], axis=1) <= 1.0).sum()))
    assert len(rm.scans) == 3
    assert rm.stats[:, 0].sum() == pytest.approx(sum(n[-3:]))  # older scans subtracted


def test_rolling_map_matches_heightmap_of_its_scans_while_driving_far():
    """Over 50 m the wrapped grid is reused many times: the heightmap of the rolling map must
    equal that of the last scans' points (fine cells nested in heightmap cells: exact)."""
    rng = np.random.default_rng(0)
    rm = RollingMap(max_scans=4, radius=2.5, fine=1 / 64, window=10.0)
    scans = []
    for k in range(101):
        c = np.array([0.5 * k, 0.0, 0.0])
        xy = c[:2] + rng.uniform(-3, 3, (30000, 2))
        z = 0.2 * np.sin(xy[:, 0]) + 0.05 * xy[:, 1] + rng.normal(0, 0.01, 30000)
        pts, inten = np.column_stack([xy, z]), rng.uniform(0, 100, 30000)
        rm.add(pts, inten, c)
        near = np.linalg.norm(xy - c[:2], axis=1) <= 2.5
        scans.append((pts[near], inten[near]))
    pos = np.array([50.0, 0.0, 0.1])
    h, m = rm.query(pos, 0.0, 64, 2.0)
    ref_h, ref_m = heightmap(
        np.concatenate([p for p, _ in scans[-4:]]),
        np.concatenate([i for _, i in scans[-4:]]),
        pos,
        0.0,
        64,
        2.0,
    )
    assert m.mean() > 0.8
    np.testing.assert_array_equal(m, ref_m)
    np.testing.assert_allclose(h, ref_h, atol=1e-6)
    # a jump beyond half the window: the old scans leave, only the new one remains
    far = np.array([[70.0, 0.0, 1.0], [70.01, 0.0, 3.0]])
    rm.add(far, np.ones(2), np.array([70.0, 0.0, 0.0]))
    assert len(rm.scans) == 1
    h, m = rm.query(np.array([70.0, 0.0, 0.0]), 0.0, 64, 2.0)
    assert m.sum() == 1 and h[0][m][0] == pytest.approx(2.0)


# --- resampling -----------------------------------------------------------------------------------


def test_window_mean():
    t = np.array([0.01, 0.05, 0.12, 0.31])
    v = np.array([[1.0], [3.0], [5.0], [7.0]])
    grid = np.array([0.1, 0.2, 0.3, 0.4])
    mean, ok = window_mean(t, v, grid, 0.1)
    np.testing.assert_allclose(mean[:2, 0], [2.0, 5.0])
    assert ok.tolist() == [True, True, False, True]


def test_grid_index_is_the_frame_whose_window_holds_the_time():
    grid0 = 100.0  # s
    assert grid_index(grid0, grid0) == 0  # on the grid: that frame
    assert grid_index(grid0 + 0.3, grid0) == 3
    assert grid_index(grid0 + 0.30001, grid0) == 4  # (0.3, 0.4]
    assert grid_index(grid0 + 0.29999, grid0) == 3
    assert grid_index(grid0 - 0.05, grid0) == 0 and grid_index(grid0 - 0.15, grid0) == -1
    assert grid_length(grid0 + 0.3, grid0) == 4  # grid times 0, 0.1, 0.2, 0.3
    assert grid_length(grid0 + 0.35, grid0) == 4


def test_hold_command_with_timeout():
    t = np.array([0.0, 0.05])
    cmd = np.array([[1.0, 0.1], [0.5, 0.2]])
    out = hold_command(t, cmd, np.array([-0.1, 0.0, 0.1, 0.5, 0.6]), timeout=0.5)
    np.testing.assert_allclose(out, [[0, 0], [1.0, 0.1], [0.5, 0.2], [0.5, 0.2], [0, 0]])


def test_clean_stamps_sorts_and_drops_duplicates():
    order, c = clean_stamps(np.array([1.0, 0.5, 0.5, np.nan, 2.0, 20.0]))
    assert order.tolist() == [1, 0, 4, 5]
    assert c == {"out_of_order": 1, "duplicate": 1, "non_finite": 1, "clock_jumps": 1}


@needs_nebula
@pytest.mark.parametrize("folder, model", [(VLP16, "VLP16"), (VLP32, "VLP32C")])
def test_real_packet_bag_converts_with_a_user_profile(tmp_path, folder, model):
    """A lidar-only profile (no IMU, no camera): the sensor stood still indoors."""
    from forestdata.conversion.pipeline import Options, process_trajectory

    prof = tmp_path / "nebula.yaml"
    prof.write_text(
        "name: nebula\ntopics:\n  lidar: {topic: /velodyne_packets, "
        "types: [velodyne_msgs/msg/VelodyneScan]}\n"
        f"lidar: {{model: {model}, min_range: 0.5, max_range: 100.0}}\n"
        "odometry: {min_range: 0.5, subsample: 1}\n"
    )
    out = process_trajectory(
        Trajectory(folder.name, [folder]),
        load_profile(prof),
        tmp_path,
        "lab",
        "nebula",
        Options(progress=False, refine=False),
    )
    v = np.load(out / "observation.velocity.linear.npy")
    avail = np.load(out / "observation.available.npy")
    assert len(v) >= 3 and avail[1:, 0].all()
    assert np.abs(v[1:]).max() < 0.2  # standing still
    assert not avail[:, 2].any() and not avail[:, 4].any()  # no IMU, no camera
    assert avail[1:, 3].all()  # heightmaps from the real scans


def test_simulator_profile_terrain_classes_match_the_simulator_list():
    listing = Path(__file__).resolve().parents[1] / "simulator" / "TERRAIN_CLASSES.txt"
    names = [ln.strip() for ln in listing.read_text().splitlines() if ln.strip()]
    assert load_profile("simulator").terrain_classes == names


def test_scan_failures_flag_jumps_gyro_and_wheel_disagreement():
    from forestdata.conversion.odometry import scan_failures
    from forestdata.conversion.profile import OdometryConfig

    from forestdata.geometry import make_transform, rot_z

    k = 20
    stamps = 100.0 + 0.1 * np.arange(k)
    x = 0.05 * np.arange(k)  # 0.5 m/s forward
    x[8:] += 0.6  # a jump of 0.6 m into scan 8: 6.5 m/s
    yaw = np.zeros(k)
    yaw[14:] += 0.1  # a 0.1 rad turn in one scan that the gyro does not see: 1 rad/s
    poses = make_transform(rot_z(yaw), np.stack([x, 0 * x, 0 * x], 1))
    gyro_t = 99.0 + 0.01 * np.arange(400)
    wheel_t = gyro_t.copy()
    reasons = scan_failures(
        stamps, poses, gyro_t, np.zeros((400, 3)), wheel_t, np.full(400, 0.5), OdometryConfig()
    )
    bad = reasons["jump"] | reasons["gyro"] | reasons["wheel"]
    assert bad[8] and bad[14]
    assert reasons["jump"][8] and reasons["wheel"][8]
    assert reasons["gyro"].sum() == 1 and reasons["gyro"][14]
    assert bad.sum() == 2
    # slipping wheels (reading high) are no odometry failure
    reasons2 = scan_failures(
        stamps[:8],
        poses[:8],
        gyro_t,
        np.zeros((400, 3)),
        wheel_t,
        np.full(400, 3.0),
        OdometryConfig(),
    )
    assert not any(mask.any() for mask in reasons2.values())


def test_scan_failures_ignore_roll_and_pitch_the_gyro_does_not_see():
    """On rough ground the registration's pitch and roll disagree with the gyro while the
    labels (attitude from the gyro) stay good: only the yaw disagreement is a failure."""
    from forestdata.conversion.odometry import scan_failures
    from forestdata.conversion.profile import OdometryConfig

    from forestdata.geometry import make_transform, so3_exp

    k = 20
    stamps = 100.0 + 0.1 * np.arange(k)
    tilt = np.zeros((k, 3))
    tilt[8:, 1] = 0.1  # a 0.1 rad pitch in one scan that the gyro does not see: 1 rad/s
    tilt[14:, 0] = 0.1  # and a roll
    x = 0.05 * np.arange(k)
    poses = make_transform(so3_exp(tilt), np.stack([x, 0 * x, 0 * x], 1))
    gyro_t = 99.0 + 0.01 * np.arange(400)
    reasons = scan_failures(
        stamps, poses, gyro_t, np.zeros((400, 3)), gyro_t, np.full(400, 0.5), OdometryConfig()
    )
    assert not any(mask.any() for mask in reasons.values())


def _turning_drive() -> tuple:
    """30 s at 2 m/s +- 0.5 m/s along map x while yawing at 0.3 rad/s: scan stamps (10 Hz),
    a 100 Hz IMU (gyro with a 0.01 rad/s bias), lidar poses with 3 cm and 0.5 degree noise,
    and the true forward position and speed (functions of t)."""
    from forestdata.geometry import make_transform, rot_z

    rng = np.random.default_rng(0)
    stamps = 0.1 * np.arange(300)
    imu_t = 0.01 * np.arange(-10, 3010)
    w = 0.3  # rad/s yaw rate, constant
    x_t = lambda t: 2.0 * t + 0.5 * np.sin(t)  # noqa: E731 - forward position along x (map)
    v_t = lambda t: 2.0 + 0.5 * np.cos(t)  # noqa: E731
    a_t = lambda t: -0.5 * np.sin(t)  # noqa: E731
    # attitude: yaw w t; acceleration along map x; IMU = specific force in base + gyro + bias
    R_imu = rot_z(w * imu_t)
    f_map = np.stack([a_t(imu_t), 0 * imu_t, np.full_like(imu_t, 9.81)], 1)
    acc_base = np.einsum("nji,nj->ni", R_imu, f_map)
    gyro = np.tile([0.0, 0.0, w + 0.01], (len(imu_t), 1))  # 0.01 rad/s bias
    # lidar: positions with 3 cm noise, yaw with 0.5 deg noise
    yaw_l = w * stamps + np.deg2rad(0.5) * rng.normal(size=len(stamps))
    p_l = np.stack([x_t(stamps), 0 * stamps, 0 * stamps], 1) + 0.03 * rng.normal(size=(300, 3))
    poses = make_transform(rot_z(yaw_l), p_l)
    return stamps, poses, imu_t, gyro, acc_base, x_t, v_t


def test_lidar_imu_smoother_recovers_velocity_and_gyro_bias():
    from forestdata.conversion.fusion import fuse_attitude, smooth_positions_imu

    from forestdata.geometry import yaw_of

    stamps, poses, imu_t, gyro, acc_base, x_t, v_t = _turning_drive()
    p_l = poses[:, :3, 3]
    R, bias = fuse_attitude(stamps, poses, imu_t, gyro, tau=1.0)
    assert bias[2] == pytest.approx(0.01, abs=0.002)
    rate = np.diff(np.unwrap(yaw_of(R))) / 0.1
    assert np.sqrt(np.mean((rate - 0.3) ** 2)) < 0.01  # raw lidar: ~0.12 rad/s
    p, v, rejected = smooth_positions_imu(
        stamps, p_l, imu_t, acc_base, R, sigma_lidar=0.03, sigma_acc=0.05
    )
    v_label = np.diff(p[:, 0]) / 0.1
    v_true = np.diff(x_t(stamps)) / 0.1
    v_raw = np.diff(p_l[:, 0]) / 0.1
    assert np.sqrt(np.mean((v_raw - v_true) ** 2)) > 0.3
    assert np.sqrt(np.mean((v_label - v_true)[5:-5] ** 2)) < 0.03
    assert np.sqrt(np.mean((v[5:-5, 0] - v_t(stamps[5:-5])) ** 2)) < 0.03
    assert not rejected.any()


def test_lidar_imu_smoother_starts_from_the_first_usable_scan():
    """A run whose first scans have no lidar position (failed by ``scan_failures``: NaN, as
    ``label_trajectory`` passes them; the first scan after a relocalised gap, in CI): the
    smoother starts at the first usable one and the IMU carries the state back over the
    others (before, the NaN start made the whole run's positions NaN)."""
    from forestdata.conversion.fusion import fuse_attitude, smooth_positions_imu

    stamps, poses, imu_t, gyro, acc_base, x_t, _ = _turning_drive()
    R, _ = fuse_attitude(stamps, poses, imu_t, gyro, tau=1.0)
    positions = poses[:, :3, 3].copy()
    positions[:3] = np.nan
    p, _, rejected = smooth_positions_imu(
        stamps, positions, imu_t, acc_base, R, sigma_lidar=0.03, sigma_acc=0.05
    )
    assert np.isfinite(p).all()
    assert np.abs(p[:, 0] - x_t(stamps)).max() < 0.05  # m, the three carried scans included
    assert rejected[:3].all() and not rejected[3:].any()
    with pytest.raises(ValueError, match="no finite lidar position"):
        smooth_positions_imu(stamps, np.full_like(positions, np.nan), imu_t, acc_base, R)


def test_velocity_available_marks_failed_intervals_and_gaps():
    from forestdata.conversion.labels import velocity_available

    stamps = np.array([0.0, 0.1, 0.2, 0.3, 0.7, 0.8, 0.9])  # a 0.4 s gap after 0.3
    bad = np.zeros(7, dtype=bool)
    bad[2] = True  # interval (0.1, 0.2]
    grid = np.round(np.arange(0.0, 0.95, 0.1), 10)
    ok = velocity_available(stamps, bad, grid, lidar_timeout=0.25)
    # frame t covers (t-0.1, t]: 0 never; 0.2 touches the failed interval; 0.4..0.7 the gap
    assert ok.tolist() == [False, True, False, True, False, False, False, False, True, True]


def _straight_drive(glitches: list[int]) -> tuple:
    """A 10 Hz scan trajectory at 0.6 m/s along x with a perfect 100 Hz IMU, and scans
    ``glitches`` registered 0.4 m off to the side (a registration that slid)."""
    from forestdata.conversion.streams import Imu

    stamps = np.arange(120) * 0.1
    poses = np.repeat(np.eye(4)[None], len(stamps), axis=0)
    poses[:, 0, 3] = 0.6 * stamps
    poses[glitches, 1, 3] += 0.4
    t = np.arange(0, stamps[-1] + 0.005, 0.01)
    acc = np.tile([0.0, 0.0, 9.80665], (len(t), 1))
    imu = Imu(t, acc, np.zeros((len(t), 3)), np.tile([1.0, 0, 0, 0], (len(t), 1)), np.eye(3),
              np.zeros(3))  # fmt: skip
    wheel = np.stack([t, np.full(len(t), 0.6)], axis=1)
    return stamps, poses, imu, wheel


def test_a_single_failed_scan_is_bridged_and_a_long_failure_masked():
    """A scan that the rules or the gate fail is left out of the smoother: one glitch keeps
    its labels (the IMU carries the state across 0.2 s) and they are right; a run of failed
    scans longer than ``labels.bridge_s`` loses them."""
    import dataclasses

    from forestdata.conversion.labels import _label_trajectory_checked
    from forestdata.conversion.profile import load_profile

    profile = load_profile("simulator")
    # one glitch at 40; from 80 to 87 every other scan slides out and back (a failing match)
    stamps, poses, imu, wheel = _straight_drive([40, 80, 82, 84, 86])
    segments = np.zeros(len(stamps), dtype=np.int64)
    label_poses, masked, quality, _ = _label_trajectory_checked(
        stamps, poses, segments, imu, wheel, profile
    )
    assert not masked[38:43].any()  # the glitch at 40 is bridged
    assert masked[80:88].all() and not masked[:80].any() and not masked[89:].any()
    assert quality["bridged_scans"] >= 1
    assert np.abs(label_poses[35:46, 1, 3]).max() < 0.02  # m: the glitch does not leak in
    speed = np.diff(label_poses[:, 0, 3]) / 0.1
    assert np.abs(speed[35:46] - 0.6).max() < 0.01  # m/s
    no_bridge = dataclasses.replace(profile, labels=dataclasses.replace(profile.labels, bridge_s=0))
    _, masked0, _, _ = _label_trajectory_checked(stamps, poses, segments, imu, wheel, no_bridge)
    assert masked0[40] and masked0[41]  # out and back: both intervals fail without the bridge
