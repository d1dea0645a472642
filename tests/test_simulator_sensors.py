"""Sensors and bags of the forest simulator: packet format, geometry, camera, topics, faults."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml
from forestdata.simulator import lidar as L
from forestdata.simulator import raycast
from forestdata.simulator import terrain as T
from forestdata.simulator.camera import CameraSettings, pixel_rays, render
from forestdata.simulator.faults import Fault, Window, fault_list
from forestdata.simulator.rig import CAMERA, VELODYNE, sensor_pose
from forestdata.simulator.robot import CommandSource, simulate_motion
from forestdata.simulator.simulate import (
    SimSettings,
    simulate_drive,
    simulate_site,
    simulate_trajectory,
)
from forestdata.simulator.world import build_world, load_site
from rosbags.highlevel import AnyReader
from rosbags.highlevel.anyreader import AnyReaderError

RATES = {
    "/velodyne_packets": ("velodyne_msgs/msg/VelodyneScan", 10.0),
    "/camera/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", 15.0),
    "/imu/data": ("sensor_msgs/msg/Imu", 100.0),
    "/cmd_vel": ("geometry_msgs/msg/Twist", 20.0),
    "/husky_velocity_controller/odom": ("nav_msgs/msg/Odometry", 50.0),
    "/ground_truth/odom": ("nav_msgs/msg/Odometry", 100.0),
    "/ground_truth/terrain": ("std_msgs/msg/String", 10.0),
    "/tf_static": ("tf2_msgs/msg/TFMessage", None),
}
HEADERLESS = {"/cmd_vel", "/ground_truth/terrain", "/tf_static"}


@pytest.fixture(scope="module")
def maple():
    site = load_site("maple-grove")
    return site, build_world(site)


@pytest.fixture(scope="module")
def full_res_bag(tmp_path_factory, maple):
    """A 3 s ROS 1 bag at full HDL-32E resolution."""
    out = tmp_path_factory.mktemp("sim")
    site, _ = maple
    res = simulate_trajectory(out, site, 0, 3.0, seed=2)
    return out, res


def _decode(packets_msg):
    import velodyne_decoder as vd

    dec = vd.ScanDecoder(vd.Config(model=vd.Model.HDL32E))
    pv = vd.PacketVector(
        [
            vd.VelodynePacket(p.stamp.sec + 1e-9 * p.stamp.nanosec, bytes(p.data))
            for p in packets_msg
        ]
    )
    return dec.decode(pv, as_pcl_structs=False)


def test_every_topic_reads_back_with_type_and_rate(full_res_bag):
    out, res = full_res_bag
    (path,) = res.paths
    assert path.name == "maple-grove_00.bag"
    with AnyReader([path]) as reader:
        assert set(reader.topics) == set(RATES)
        for topic, (msgtype, rate) in RATES.items():
            info = reader.topics[topic]
            assert info.msgtype == msgtype, topic
            conns = [c for c in reader.connections if c.topic == topic]
            stamps, logs = [], []
            for conn, log_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                logs.append(log_ns * 1e-9)
                if topic not in HEADERLESS:
                    stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
                if topic == "/tf_static":
                    children = {t.child_frame_id for t in msg.transforms}
                    assert children == {"velodyne", "camera_link", "imu_link"}
            if rate is None:
                assert len(logs) == 1
                continue
            times = np.asarray(stamps if stamps else logs)
            assert np.all(np.diff(times) > 0), topic
            measured = (len(times) - 1) / (times[-1] - times[0])
            assert measured == pytest.approx(rate, rel=0.05), topic


def test_packets_decode_with_velodyne_decoder_to_the_cast_points(maple):
    _, world = maple
    rng = np.random.default_rng(0)
    traj = simulate_drive(world, 2.0, seed=1, index=0)
    scan = L.cast_scan(world, traj, 3, rng, L.LidarSettings())  # full resolution
    packets = L.encode_packets(scan, 1_700_000_000.0)
    assert len(packets) == L.PACKETS_PER_SCAN
    assert all(len(d) == L.PACKET_SIZE for _, d in packets)
    assert packets[0][1][:2] == b"\xff\xee" and packets[0][1][-2:] == b"\x37\x21"
    import velodyne_decoder as vd

    dec = vd.ScanDecoder(vd.Config(model=vd.Model.HDL32E))
    pv = vd.PacketVector([vd.VelodynePacket(s, d) for s, d in packets])
    _, pts = dec.decode(pv, as_pcl_structs=False)
    mine = scan.points()
    assert len(pts) == len(mine["x"]) > 40_000
    cast = np.stack([mine["x"], mine["y"], mine["z"]], axis=1)
    err = np.linalg.norm(pts[:, :3] - cast, axis=1)
    # packet resolution: 2 mm range steps, 0.01 deg azimuth (5 mm at 30 m)
    assert (
        np.median(err) < 0.002
        and err.max() < 0.001 + np.radians(0.01) * np.linalg.norm(cast, axis=1).max()
    )
    np.testing.assert_array_equal(pts[:, 3], mine["intensity"])
    np.testing.assert_array_equal(pts[:, 6].astype(int), mine["ring"].astype(int))
    # firing times: decoder times are relative to its scan stamp; spacing must agree
    t_dec = pts[:, 4] - pts[0, 4]
    np.testing.assert_allclose(t_dec, mine["time"], atol=2e-6)


def test_cast_points_lie_on_world_surfaces(maple):
    _, world = maple
    rng = np.random.default_rng(1)
    start = (30.0, 30.0, 0.5)
    traj = simulate_motion(
        world, 3.0, start, CommandSource(fixed=lambda t: (1.0, 0.0)), np.random.default_rng(0)
    )
    settings = L.LidarSettings(range_noise=0.0, dropout=0.0, column_step=3)
    scan = L.cast_scan(world, traj, 20, rng, settings)
    valid = scan.distance > 0
    local = (L.firing_offsets(scan.azimuth) + scan.directions() * scan.distance[..., None])[valid]
    mat = scan.material[valid]
    ground, trunk = mat < 20, mat == 20
    assert ground.sum() > 5000 and trunk.sum() > 100

    def to_world(times):
        bp, br = traj.interp(times)
        sp, sr = sensor_pose(bp, br, VELODYNE)
        return sp + np.einsum("nij,nj->ni", sr, local)

    def trunk_error(pts):
        d = np.linalg.norm(pts[trunk, None, :2] - world.trunks[None, :, :2], axis=2)
        return np.abs(d - world.trunks[None, :, 2]).min(axis=1)

    firing_t = np.broadcast_to(scan.t_firing[:, None], valid.shape)[valid]
    pts = to_world(firing_t)
    dz = pts[ground, 2] - world.height_at(pts[ground, 0], pts[ground, 1])
    assert np.quantile(np.abs(dz), 0.99) < 0.03
    assert np.quantile(trunk_error(pts), 0.99) < 0.02
    # motion distortion: with one pose for the whole turn the robot's 0.1 m of travel shows
    frozen = to_world(np.full(len(firing_t), scan.t_firing[0]))
    assert np.quantile(trunk_error(frozen), 0.9) > 0.02


def test_intensity_depends_on_material(maple):
    _, world = maple
    traj = simulate_drive(world, 3.0, seed=4, index=2)
    scan = L.cast_scan(world, traj, 5, np.random.default_rng(0), L.LidarSettings(column_step=2))
    means = {}
    for k in np.unique(scan.material[scan.material >= 0]):
        sel = scan.material == k
        if sel.sum() > 200:
            means[int(k)] = scan.intensity[sel].astype(float).mean()
    soil, moss = T.terrain_index("packed_soil"), T.terrain_index("moss")
    if soil in means and moss in means:
        assert means[soil] > means[moss]
    assert max(means.values()) > 1.5 * min(means.values())


def _expected_class_in_view(world, traj, t, settings, rows):
    """Terrain class under the bottom-centre pixels, from geometry alone (ray vs a plane at the
    ground height under the robot), not from the renderer."""
    bp, br = traj.interp(np.array([t]))
    cp, cr = sensor_pose(bp, br, CAMERA)
    rays = pixel_rays(settings)[rows, settings.width // 2]
    dirs = rays @ cr[0].T
    h0 = world.height_at(bp[0, 0], bp[0, 1])
    tt = (h0 - cp[0, 2]) / dirs[:, 2]
    pts = cp[0] + tt[:, None] * dirs
    return world.terrain_at(pts[:, 0], pts[:, 1])


def test_camera_shows_the_terrain_class_under_the_view():
    site = load_site("terrain-transitions")
    world = build_world(site)
    settings = CameraSettings()
    traj = simulate_drive(world, 20.0, seed=0, index=1)
    rng = np.random.default_rng(0)
    agree, total = 0, 0
    classes = [T.terrain_index(name) for name in site.stripe_order]  # the site's classes
    rows = np.array([settings.height - 4])
    for t in np.arange(1.0, 20.0, 1.3):
        img, _ = render(world, traj, float(t), rng, settings)
        jpeg = cv2.imencode(".jpg", img[..., ::-1])[1]
        decoded = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)[..., ::-1] / 255.0
        r, c = rows[0], settings.width // 2
        patch = decoded[r - 2 : r + 2, c - 3 : c + 3].reshape(-1, 3).mean(axis=0)
        expected = _expected_class_in_view(world, traj, float(t), settings, rows)[0]
        nearest = classes[int(np.argmin(np.linalg.norm(T.COLOR[classes] - patch, axis=1)))]
        agree += nearest == expected
        total += 1
    assert agree >= 0.8 * total
    # sky at the top, trunks dark
    img, mat = render(world, traj, 5.0, rng, settings)
    assert (mat[0] == -1).mean() > 0.5 and img[0].mean() > 150


def test_pointcloud2_and_ros2_mcap(tmp_path):
    settings = SimSettings(
        fmt="ros2", lidar_mode="pointcloud2", lidar=L.LidarSettings(column_step=6)
    )
    paths = simulate_site(
        tmp_path, "terrain-transitions", n=1, minutes=1.0 / 60, seed=0, settings=settings
    )
    assert paths == [tmp_path / "terrain-transitions_00"] and paths[0].is_dir()
    assert list(paths[0].glob("*.mcap"))
    entries = yaml.safe_load((tmp_path / "sites.yaml").read_text())
    assert entries == {
        "terrain-transitions_00": {
            "site": "terrain-transitions",
            "trajectory": "terrain-transitions-00",
        }
    }
    with AnyReader(paths) as reader:
        assert reader.topics["/velodyne_points"].msgtype == "sensor_msgs/msg/PointCloud2"
        conns = [c for c in reader.connections if c.topic == "/velodyne_points"]
        conn, _, raw = next(iter(reader.messages(connections=conns)))
        msg = reader.deserialize(raw, conn.msgtype)
        names = [f.name for f in msg.fields]
        assert names == ["x", "y", "z", "intensity", "ring", "time"]
        formats = ["<f4"] * 4 + ["<u2", "<f4"]
        offsets = [f.offset for f in msg.fields]
        dt = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step}
        )
        arr = np.frombuffer(bytes(msg.data), dtype=dt)
        assert len(arr) == msg.width > 1000
        assert arr["ring"].max() <= 31 and 0 <= arr["time"].min() and arr["time"].max() < 0.101
        r = np.sqrt(arr["x"] ** 2 + arr["y"] ** 2 + arr["z"] ** 2)
        assert r.min() > 0.9 and r.max() < 70.5


def test_split_bags_and_determinism(tmp_path):
    fast = SimSettings(split_seconds=1.0, lidar=L.LidarSettings(column_step=12), write_camera=False)
    a = simulate_site(tmp_path / "a", "maple-grove", n=1, minutes=2.5 / 60, seed=3, settings=fast)
    assert [p.name for p in a] == [
        "maple-grove_00_0.bag",
        "maple-grove_00_1.bag",
        "maple-grove_00_2.bag",
    ]
    with AnyReader(a) as reader:
        assert reader.topics["/tf_static"].msgcount == 3  # latched: repeated in every file
        assert reader.topics["/imu/data"].msgcount == 250
    b = simulate_site(tmp_path / "b", "maple-grove", n=1, minutes=2.5 / 60, seed=3, settings=fast)
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
    with pytest.raises(FileExistsError):
        simulate_site(tmp_path / "a", "maple-grove", n=1, minutes=0.5 / 60, seed=3, settings=fast)


def test_faults_dropout_truncation_and_corruption(tmp_path):
    faults = fault_list(
        dropouts={"camera": [Window(0.5, 1.5)], "lidar": [Window(1.0, 1.3)]},
        night=[Window(1.6, 1.8)],
        blackout=[Window(1.8, 2.0)],
        corrupt=True,
    )
    settings = SimSettings(lidar=L.LidarSettings(column_step=8), faults=faults)
    (path,) = simulate_site(
        tmp_path / "f", "maple-grove", n=1, minutes=2.0 / 60, seed=0, settings=settings
    )
    bad_lidar = bad_jpeg = 0
    with AnyReader([path]) as reader:
        t0 = None
        for conn, log_ns, raw in reader.messages():
            t0 = log_ns * 1e-9 if t0 is None else t0
            t = log_ns * 1e-9 - t0
            if conn.topic == "/camera/image_raw/compressed":
                assert not (0.5 <= t < 1.5)
                msg = reader.deserialize(raw, conn.msgtype)
                img = cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_COLOR)
                if img is None:
                    bad_jpeg += 1
                elif 1.6 <= t < 1.8:
                    assert 0.5 < img.mean() < 40  # night: dark but not black
                elif 1.8 <= t < 2.0:
                    assert img.mean() < 2  # blackout
            if conn.topic == "/velodyne_packets":
                try:
                    reader.deserialize(raw, conn.msgtype)
                except Exception:
                    bad_lidar += 1
        counts = {k: v.msgcount for k, v in reader.topics.items()}
    assert bad_lidar == 1 and bad_jpeg == 1
    assert counts["/velodyne_packets"] == 19 - 3
    truncated = SimSettings(lidar=L.LidarSettings(column_step=8), faults=fault_list(truncate=True))
    (tpath,) = simulate_site(
        tmp_path / "t", "maple-grove", n=1, minutes=1.0 / 60, seed=0, settings=truncated
    )
    with pytest.raises(AnyReaderError, match="damaged"):
        with AnyReader([tpath]) as reader:
            for _ in reader.messages():
                pass


def test_a_new_fault_is_one_small_class(tmp_path):
    """A fault defined outside the simulator acts through its hooks alone: here the wheel
    odometry silenced from 0.5 s and the IMU's headers stamped 1.25 s late."""

    class LateImuNoOdom(Fault):
        def drops(self, sensor: str, t: float) -> bool:
            return sensor == "odom" and t >= 0.5

        def stamp(self, sensor: str, i: int, t: float, stamp: float) -> float:
            return stamp + 1.25 if sensor == "imu" else stamp

    settings = SimSettings(
        lidar=L.LidarSettings(column_step=12), write_camera=False, faults=[LateImuNoOdom()]
    )
    (path,) = simulate_site(
        tmp_path / "f", "maple-grove", n=1, minutes=1.0 / 60, seed=0, settings=settings
    )
    with AnyReader([path]) as reader:
        counts = {k: v.msgcount for k, v in reader.topics.items()}
        late = []
        for conn, log_ns, raw in reader.messages():
            if conn.topic == "/imu/data":
                stamp = reader.deserialize(raw, conn.msgtype).header.stamp
                late.append(stamp.sec + stamp.nanosec * 1e-9 - log_ns * 1e-9)
    assert counts["/husky_velocity_controller/odom"] == 25  # 50 Hz from 0.007 s, before 0.5 s
    assert counts["/imu/data"] == 100 and np.allclose(late, 1.25, atol=1e-6)


def test_kiss_icp_on_the_lidar_tracks_the_true_trajectory(maple):
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    _, world = maple
    x0, y0 = 30.0, 30.0
    traj = simulate_motion(
        world,
        5.0,
        (x0, y0, 0.3),
        CommandSource(fixed=lambda t: (0.8, 0.15)),
        np.random.default_rng(0),
    )
    cfg = load_config(None)
    cfg.data.max_range = 60.0
    cfg.data.deskew = True
    cfg.mapping.voxel_size = 1.0
    odom = KissICP(cfg)
    rng = np.random.default_rng(0)
    est, true_p, true_r = [], [], []
    for k in range(0, 45):
        scan = L.cast_scan(world, traj, k, rng, L.LidarSettings(column_step=3))
        p = scan.points()
        xyz = np.stack([p["x"], p["y"], p["z"]], axis=1).astype(np.float64)
        odom.register_frame(xyz, p["time"].astype(np.float64) / L.SCAN_PERIOD)
        est.append(odom.last_pose[:3, 3].copy())
        # kiss-icp deskews to the end of each scan; its frame is the first scan's sensor frame
        bp, br = traj.interp(np.array([scan.t_firing[-1]]))
        sp, sr = sensor_pose(bp, br, VELODYNE)
        true_p.append(sp[0])
        true_r.append(sr[0])
    true = (np.asarray(true_p) - true_p[0]) @ true_r[0]  # in the first sensor frame
    travelled = np.linalg.norm(np.diff(true, axis=0), axis=1).sum()
    assert travelled > 2.5
    err = np.linalg.norm(np.asarray(est) - true, axis=1)
    assert err[-1] < 0.05 * travelled + 0.1
    assert err.max() < 0.05 * travelled + 0.15


def test_raycast_against_a_trunk_closed_form(maple):
    _, world = maple
    j = 0
    tx, ty, tr = world.trunks[j]
    h = world.height_at(tx, ty)
    o = np.array([[tx - 5.0, ty, h + 1.0]])
    d = np.array([[1.0, 0.0, 0.0]])
    hits = raycast.cast(world, o, d, 0.1, 30.0)
    if hits.kind[0] == raycast.TRUNK and hits.trunk[0] == j:
        assert hits.distance[0] == pytest.approx(5.0 - tr, abs=1e-6)
    else:  # something else stands in between
        assert hits.distance[0] < 5.0 - tr


def _clear_spot(world) -> tuple[float, float]:
    """A point of the site at least 3 m from every trunk."""
    for x in np.arange(20.0, 40.0, 0.5):
        for y in np.arange(20.0, 40.0, 0.5):
            gap = np.hypot(world.trunks[:, 0] - x, world.trunks[:, 1] - y) - world.trunks[:, 2]
            if gap.min() > 3.0:
                return float(x), float(y)
    raise AssertionError("no clear spot")


def _lone_trunk(world) -> int:
    """A trunk inside the site with no other trunk within 5 m."""
    xy = world.trunks[:, :2]
    for j in range(len(xy)):
        others = np.delete(np.hypot(*(xy - xy[j]).T), j)
        if others.min() > 5.0 and (10.0 < xy[j]).all() and (xy[j] < world.size - 10.0).all():
            return j
    raise AssertionError("no lone trunk")


def _scan_rays(world, traj, k):
    """World origins and unit directions (N, 3) of every firing of lidar turn ``k``, as
    ``lidar.cast_scan`` casts them (full resolution)."""
    f = np.arange(k * L.FIRINGS_PER_SCAN, (k + 1) * L.FIRINGS_PER_SCAN)
    t = f * L.FIRING_CYCLE
    az = (np.round((L.DEG_PER_S * t % 360.0) * 100.0).astype(np.int64) % 36000).astype(np.uint16)
    bp, br = traj.interp(t)
    sp, sr = sensor_pose(bp, br, VELODYNE)
    srt = np.ascontiguousarray(sr.transpose(0, 2, 1))
    dirs = np.matmul(L.firing_directions(az), srt).reshape(-1, 3)
    origins = (sp[:, None, :] + np.matmul(L.firing_offsets(az), srt)).reshape(-1, 3)
    return origins, dirs


def test_mesh_cast_agrees_with_the_analytic_cast(maple):
    """The Embree caster against the former one on real lidar turns: the same surface for all
    but a few grazing rays, ground ranges within millimetres for most rays, trunks exact."""
    _, world = maple
    traj = simulate_drive(world, 3.0, seed=0, index=0)
    new, old = [], []
    for k in (2, 12, 22):
        o, d = _scan_rays(world, traj, k)
        new.append(raycast.cast(world, o, d, 1.0, 70.0))
        old.append(raycast.cast_analytic(world, o, d, 1.0, 70.0))
    kind_new = np.concatenate([h.kind for h in new])
    kind_old = np.concatenate([h.kind for h in old])
    dist_new = np.concatenate([h.distance for h in new])
    dist_old = np.concatenate([h.distance for h in old])
    assert (kind_new == kind_old).mean() > 0.99
    ground = (kind_new == raycast.GROUND) & (kind_old == raycast.GROUND)
    diff = np.abs(dist_new[ground] - dist_old[ground])
    # the former caster misses the first crossing of some grazing rays (the tail)
    assert np.median(diff) < 0.001 and np.quantile(diff, 0.9) < 0.01
    trunk = (kind_new == raycast.TRUNK) & (kind_old == raycast.TRUNK)
    assert trunk.sum() > 1000
    trunk_new = np.concatenate([h.trunk for h in new])[trunk]
    trunk_old = np.concatenate([h.trunk for h in old])[trunk]
    np.testing.assert_array_equal(trunk_new, trunk_old)
    np.testing.assert_allclose(dist_new[trunk], dist_old[trunk], rtol=0, atol=1e-9)


def test_mesh_cast_ground_points_lie_on_the_heightfield(maple):
    """Ground hits of a lidar turn against ``World.height_at`` (what the robot drives on)."""
    _, world = maple
    err = raycast.mesh_height_error(world)
    # the mesh leaves the bilinear patches only inside cells, by millimetres except at rims
    assert np.quantile(err, 0.99) < 0.003 and err.max() < 0.1
    traj = simulate_drive(world, 2.0, seed=1, index=1)
    o, d = _scan_rays(world, traj, 5)
    hits = raycast.cast(world, o, d, 1.0, 70.0)
    g = hits.kind == raycast.GROUND
    assert g.sum() > 30_000
    p = hits.points[g]
    dz = np.abs(p[:, 2] - world.height_at(p[:, 0], p[:, 1]))
    assert np.median(dz) < 0.001 and np.quantile(dz, 0.99) < 0.01
    # the points are the rays' origins plus distance along them
    np.testing.assert_allclose(hits.distance[g], np.linalg.norm(p - o[g], axis=1), atol=1e-9)


def test_mesh_cast_no_hits_ranges_and_edges(maple):
    """Sky, ``t_min`` / ``t_max``, a ray from under the ground, and the skirt outside the grid."""
    _, world = maple
    x, y = _clear_spot(world)
    h = float(world.height_at(x, y))
    o = np.array(
        [
            [x, y, h + 1.0],  # straight up: sky
            [x, y, h + 1.0],  # straight down: ground 1 m below
            [x, y, h + 1.0],  # down, but the ground is before t_min
            [x, y, h + 30.0],  # down, the ground beyond t_max
            [x, y, h - 0.5],  # from below the ground (crossed it before t_min): no hit
            [-5.0, -5.0, 50.0],  # outside the grid: the skirt continues the corner height
        ]
    )
    d = np.array([[0, 0, 1.0], [0, 0, -1.0], [0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0], [0, 0, -1]])
    t_min = np.array([0.1, 0.1, 1.5, 0.1, 0.1, 0.1])
    t_max = np.array([20.0, 20.0, 20.0, 20.0, 20.0, 60.0])
    hits = [raycast.cast(world, o[i : i + 1], d[i : i + 1], t_min[i], t_max[i]) for i in range(6)]
    kinds = [int(hh.kind[0]) for hh in hits]
    N, G = raycast.NO_HIT, raycast.GROUND
    assert kinds == [N, G, N, N, N, G]
    # the mesh stands at most mesh_height_error above / below the bilinear heights
    bound = float(raycast.mesh_height_error(world).max()) + 1e-4
    assert hits[1].distance[0] == pytest.approx(1.0, abs=bound)
    assert hits[5].distance[0] == pytest.approx(50.0 - float(world.height[0, 0]), abs=1e-4)
    for hh in (hits[0], hits[2], hits[3], hits[4]):
        assert np.isinf(hh.distance[0]) and hh.trunk[0] == -1 and np.isnan(hh.points[0]).all()


def test_mesh_cast_trunks_from_every_side_and_past_the_prism_corners(maple):
    """Horizontal rays at a lone trunk from 64 sides hit its cylinder exactly; rays through
    the corners of its prism (outside the cylinder) go on past it."""
    _, world = maple
    j = _lone_trunk(world)
    tx, ty, tr = world.trunks[j]
    h = float(world.height_at(tx, ty))
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    o = np.stack([tx - 4 * np.cos(ang), ty - 4 * np.sin(ang), np.full(64, h + 1.2)], axis=1)
    d = np.stack([np.cos(ang), np.sin(ang), np.zeros(64)], axis=1)
    hits = raycast.cast(world, o, d, 0.1, 30.0)
    on_j = (hits.kind == raycast.TRUNK) & (hits.trunk == j)
    assert on_j.all()
    np.testing.assert_allclose(hits.distance[on_j], 4.0 - tr, atol=1e-9)
    # rays through the prism's corners, between it and the cylinder: they miss the trunk
    corner = 2 * np.pi * np.arange(raycast.TRUNK_SIDES) / raycast.TRUNK_SIDES
    r_corner = tr / np.cos(np.pi / raycast.TRUNK_SIDES)
    pass_at = 0.5 * (tr + r_corner)  # closest approach to the axis
    side = np.stack([-np.sin(corner), np.cos(corner)], axis=1)  # unit, across the corner
    centre = np.array([tx, ty])
    through = centre + pass_at * np.stack([np.cos(corner), np.sin(corner)], axis=1)
    o = np.concatenate([through - 3 * side, np.full((len(corner), 1), h + 1.2)], axis=1)
    d = np.concatenate([side, np.zeros((len(corner), 1))], axis=1)
    hits = raycast.cast(world, o, d, 0.1, 30.0)
    assert not ((hits.kind == raycast.TRUNK) & (hits.trunk == j)).any()
    assert raycast.scene(world) is raycast.scene(world)  # built once per world
