"""End-to-end conversion of synthetic bags (ROS 1 and ROS 2, PointCloud2) to a dataset."""

import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from forestdata.conversion.bag import BagError, Trajectory
from forestdata.conversion.convert import convert, work_dir_for
from forestdata.conversion.odometry import OdometryError
from forestdata.conversion.pipeline import Options, process_trajectory
from forestdata.conversion.profile import load_profile
from test_conversion_synthetic import Motion, write_bag

from forestdata.errors import InputError
from forestdata.schema import MODALITIES


def _profile():
    p = load_profile("simulator")
    p.topics["lidar"] = replace(p.topics["lidar"], topic="/velodyne_points")
    return p


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """Two trajectories: a ROS 1 bag with faults, a ROS 2 MCAP bag; converted with --jobs 2."""
    d = tmp_path_factory.mktemp("bags")
    write_bag(
        d / "maple_00.bag",
        Motion(duration=5.0),
        nan_scans=(25,),
        equal_time_scans=(30,),
        duplicate_imu=True,
    )
    write_bag(d / "maple_01", Motion(duration=4.0, w=-0.2), ros2=True, t0=1_700_000_100.0)
    (d / "sites.yaml").write_text(
        yaml.safe_dump(
            {
                "maple_00": {"site": "maple-grove", "trajectory": "maple-grove-00"},
                "maple_01": {"site": "maple-grove", "trajectory": "maple-grove-01"},
            }
        )
    )
    out = tmp_path_factory.mktemp("out") / "ds"
    root = convert(d, out, _profile(), jobs=2, options=Options(progress=False), report=True)
    return d, root


def test_dataset_loads_with_lerobot_and_features_are_valid(converted):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _, root = converted
    ds = LeRobotDataset("local/forestdata", root=root)
    assert ds.num_episodes == 2
    keys = set(ds.features)
    for k in (
        "action",
        "observation.velocity.linear",
        "observation.velocity.angular",
        "observation.imu.linear_acceleration",
        "observation.lidar.heightmap",
        "observation.lidar.heightmap_mask",
        "observation.images.front",
        "observation.available",
        "pose.position",
        "pose.orientation",
        "truth.velocity.linear",
        "truth.pose.position",
        "truth.terrain",
    ):
        assert k in keys
    item = ds[20]
    # lerobot holds a feature of several axes flat or shaped (forestdata.dataset's layout)
    assert _shaped(item["observation.lidar.heightmap"].numpy(), (3, 64, 64)).shape == (3, 64, 64)
    assert tuple(item["observation.images.front"].shape) == (3, 64, 64)
    q = item["observation.velocity.angular"].numpy()
    assert abs(np.linalg.norm(q) - 1) < 1e-4 and q[0] >= 0
    assert item["observation.available"].numpy().all()
    assert (root / "reports" / "maple-grove-00.png").is_file()
    assert not work_dir_for(root).exists()


def test_dataset_loads_with_project_loader(converted):
    from forestdata.loader import load_episodes

    _, root = converted
    fd = load_episodes(root)
    assert [e["trajectory"] for e in fd.episodes] == ["maple-grove-00", "maple-grove-01"]
    a = fd.arrays(0)
    assert a["observation.lidar.heightmap"].shape[1:] == (3, 64, 64)
    w = fd.windows([0, 1], length=8)
    assert w[0]["lidar"].shape == (8, 3, 64, 64)


def test_labels_close_to_truth_and_quality_recorded(converted):
    from forestdata.dataset import read_episode_meta

    _, root = converted
    meta = read_episode_meta(root)
    for ep in meta["episodes"]:
        q = ep["quality"]
        t = q["truth"]
        # loose bounds on a sparse 16-beam synthetic scan (BENCHMARKS.md has the real figures)
        assert t["forward_velocity_rmse"] < 0.12, t
        assert t["yaw_rate_rmse"] < 0.05, t
        assert t["endpoint_drift_pct"] < 8.0, t
        assert q["heightmap_coverage"] > 0.3  # 16 beams: sparse near field
        assert q["gravity_method"] == "still_imu"
        assert ep["settings"]["extrinsics"]["imu"] == "tf_static"
    faulty = meta["episodes"][0]["quality"]["input"]
    assert faulty["lidar"]["empty"] == 1  # the all-NaN scan
    assert faulty["lidar"]["equal_time_scans"] == 1
    assert faulty["imu"]["duplicate"] == 50


def _shaped(value, shape: tuple[int, ...]) -> np.ndarray:
    """A stored value of a feature (nested lists, or flat) as an array of its ``shape``."""
    a = np.asarray(value)
    if a.dtype == object:
        a = np.stack([_shaped(v, shape[1:]) for v in value])
    return a.reshape(shape)


def test_imu_rotated_into_base_and_heightmap_levelled(converted):
    import pyarrow.parquet as pq

    _, root = converted
    t = pq.read_table(next((root / "data").rglob("*.parquet")))
    ep = t.column("episode_index").to_numpy()
    acc = np.stack(t.column("observation.imu.linear_acceleration").to_numpy(zero_copy_only=False))
    still = acc[(ep == 0)][:8]  # the first 0.8 s the robot stands still on a slope
    # specific force at rest in base: +g mostly along base z (the IMU is mounted yawed by 90 deg)
    assert np.all(still[:, 2] > 9.5)
    assert np.all(np.abs(still[:, :2]) < 1.5)
    hm = t.column("observation.lidar.heightmap").to_numpy(zero_copy_only=False)
    mask = t.column("observation.lidar.heightmap_mask").to_numpy(zero_copy_only=False)
    z = np.stack([_shaped(h, (3, 64, 64))[0] for h in hm[:40]])
    m = np.stack([_shaped(x, (64, 64)) for x in mask[:40]])
    # the base sits on the ground: mean z of the cells near the robot is close to 0
    assert abs(np.median(z[:, 24:40, 24:40][m[:, 24:40, 24:40]])) < 0.06


#: m/s: the causal velocity of a robot standing still (the forward filter has no zero-velocity
#: updates: the registration's noise passes through)
CAUSAL_STILL = 0.05


def test_stationary_robot_gives_zero_velocity(tmp_path):
    bag = write_bag(tmp_path / "still.bag", Motion(v=0.0, w=0.0, duration=3.0), with_camera=False)
    folder = process_trajectory(
        Trajectory("still", [bag]),
        _profile(),
        tmp_path / "work",
        "s",
        "still",
        Options(progress=False),
    )
    v = np.load(folder / "label.velocity.linear.npy")
    causal = np.load(folder / "observation.velocity.linear.npy")
    avail = np.load(folder / "observation.available.npy")
    assert avail[1:, 0].all()
    assert np.abs(v).max() < 0.02  # the label: zero-velocity updates of the smoother
    assert np.abs(causal).max() < CAUSAL_STILL
    assert not avail[:, MODALITIES.index("camera")].any()  # no camera topic: never available


def test_interrupted_run_leaves_no_dataset_and_resume_skips_finished(tmp_path):
    d = tmp_path / "bags"
    d.mkdir()
    write_bag(d / "r_00.bag", Motion(duration=2.5), with_camera=False)
    (d / "r_01.bag").write_bytes(b"garbage: an interrupted copy")
    out = tmp_path / "ds"
    with pytest.raises(BagError, match="r_01.bag"):
        convert(d, out, _profile(), site="s", options=Options(progress=False))
    assert not out.exists()  # nothing half-written is taken for a dataset
    cache = work_dir_for(out) / "r_00" / "episode.json"
    assert cache.is_file()
    stamp = cache.stat().st_mtime_ns
    write_bag(d / "r_01.bag.tmp", Motion(duration=2.5), with_camera=False).rename(d / "r_01.bag")
    root = convert(
        d, out, _profile(), site="s", resume=True, options=Options(progress=False), keep_work=True
    )
    assert (
        len(json.loads((root / "meta" / "forestdata_episodes.json").read_text())["episodes"]) == 2
    )
    assert cache.stat().st_mtime_ns == stamp  # r_00 was not converted again


def test_truncated_cache_file_is_a_clear_error(tmp_path):
    """A finished cache whose array file is empty (a second writer, a full disk) names the file
    and what to do, instead of numpy's EOFError (which the command line shows as 'Aborted.')."""
    d = tmp_path / "bags"
    d.mkdir()
    write_bag(d / "t_00.bag", Motion(duration=2.0), with_camera=False)
    out = tmp_path / "ds"
    convert(d, out, _profile(), site="s", options=Options(progress=False), keep_work=True)
    damaged = work_dir_for(out) / "t_00" / "observation.velocity.linear.npy"
    damaged.write_bytes(b"")
    shutil.rmtree(out)
    with pytest.raises(InputError, match=r"observation.velocity.linear.npy is truncated.*delete"):
        convert(d, out, _profile(), site="s", resume=True, options=Options(progress=False))


def test_missing_site_is_an_error(tmp_path):
    write_bag(tmp_path / "x_00.bag", Motion(duration=1.0), with_camera=False)
    with pytest.raises(BagError, match="no site for bag 'x_00'"):
        convert(tmp_path, tmp_path / "ds", _profile(), options=Options(progress=False))


def test_refinement_without_open3d_fails_clearly(tmp_path, monkeypatch):
    bag = write_bag(tmp_path / "o.bag", Motion(duration=1.0), with_camera=False)
    monkeypatch.setitem(sys.modules, "open3d", None)  # makes `import open3d` fail
    with pytest.raises(OdometryError, match="--no-refine"):
        process_trajectory(
            Trajectory("o", [bag]), _profile(), tmp_path / "w", "s", "o", Options(progress=False)
        )
    folder = process_trajectory(
        Trajectory("o", [bag]),
        _profile(),
        tmp_path / "w",
        "s",
        "o",
        Options(progress=False, refine=False),
    )
    assert (folder / "episode.json").is_file()


def test_cli_inspect_and_convert(tmp_path, forestdata_cli):
    from typer.testing import CliRunner

    from forestdata.cli import app

    bag = write_bag(tmp_path / "c_00.bag", Motion(duration=2.0), with_camera=False)
    r = CliRunner().invoke(app, ["inspect", str(bag)])
    assert r.exit_code == 0, r.output
    assert "/velodyne_points" in r.output and "lidar" in r.output
    prof = tmp_path / "p.yaml"
    prof.write_text(
        yaml.safe_dump(
            {
                "name": "p",
                "topics": {
                    "lidar": {
                        "topic": "/velodyne_points",
                        "types": ["sensor_msgs/msg/PointCloud2"],
                    },
                    "imu": {
                        "topic": "/imu/data",
                        "types": ["sensor_msgs/msg/Imu"],
                        "required": True,
                    },
                    "command": {"topic": "/cmd_vel", "types": ["geometry_msgs/msg/Twist"]},
                    "tf_static": {"topic": "/tf_static", "types": ["tf2_msgs/msg/TFMessage"]},
                },
            }
        )
    )
    r = CliRunner().invoke(
        app,
        [
            "convert",
            str(tmp_path),
            str(tmp_path / "ds"),
            "--profile",
            str(prof),
            "--site",
            "here",
            "--no-report",
            "--max-episode-frames",
            "8",
        ],
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "ds" / "meta" / "info.json").is_file()
    # the trajectory (~20 frames) is written as parts of <= 8 frames and joined on loading
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from forestdata.loader import load_episodes

    fd = load_episodes(tmp_path / "ds")
    n = fd.episodes[0]["num_frames"]
    assert len(fd.episodes) == 1 and n >= 16
    assert LeRobotDataset("local/forestdata", root=tmp_path / "ds").num_episodes == -(-n // 8)
    assert len(fd.arrays(0)["action"]) == n
    r = CliRunner().invoke(
        app,
        ["map", str(tmp_path / "ds"), "0", str(tmp_path / "m.ply"), "--profile", str(prof)]
        + ["--bag-dir", str(tmp_path)],  # the bags are recorded by name, relative to BAG_DIR
    )
    assert r.exit_code == 0, r.output
    assert Path(tmp_path / "m.ply").stat().st_size > 1000
    code, _, err = forestdata_cli("convert", tmp_path / "nothing", tmp_path / "d2")
    assert code == 2 and err.startswith("error: ") and "no such bag" in err, err


def test_corrupt_scan_is_skipped_and_counted(tmp_path):
    bag = write_bag(
        tmp_path / "bad.bag", Motion(duration=2.5), with_camera=False, corrupt_scans=(10,)
    )
    folder = process_trajectory(
        Trajectory("bad", [bag]), _profile(), tmp_path / "w", "s", "bad", Options(progress=False)
    )
    q = json.loads((folder / "episode.json").read_text())["quality"]
    assert q["input"]["lidar"]["corrupt"] == 1
    assert q["input"]["lidar"]["scans"] == 23
    assert q["input"]["imu"]["corrupt"] == 0 and q["input"]["tf_static"]["corrupt"] == 0
    # each pass counts into its own counter: reading another topic changes no other count
    from collections import Counter

    from forestdata.conversion.bag import BagSet

    with BagSet([bag]) as b:
        lidar, imu = Counter(), Counter()
        n = sum(1 for _ in b.messages({"lidar": "/velodyne_points"}, lidar))
        sum(1 for _ in b.messages({"imu": "/imu/data"}, imu))
    assert n == 23 and lidar == {"lidar": 1} and imu == {}


def test_clock_jump_is_a_clear_error(tmp_path):
    """The sensors' header clocks jump 3600 s ahead after 1.2 s (the log times do not): the
    IMU's clock check refuses it first, naming the topic and where; with that check wide
    open, the lidar pass's gap check still does."""
    from forestdata.conversion.clocks import ClockError
    from forestdata.conversion.pipeline import ConversionError
    from forestdata.conversion.profile import ClockConfig

    bag = write_bag(
        tmp_path / "jump.bag", Motion(duration=2.5), with_camera=False, clock_jump=(1.2, 3600.0)
    )
    traj = Trajectory("jump", [bag])
    options = Options(progress=False)
    match = r"jump.bag: topic /imu/data \(imu\): .* \+3600.000 s at 1.2 s into the topic"
    with pytest.raises(ClockError, match=match):
        process_trajectory(traj, _profile(), tmp_path / "w", "s", "jump", options)
    profile = replace(_profile(), clock=ClockConfig(max_offset_s=1e4))
    with pytest.raises(ConversionError, match="jump forward by 3600"):
        process_trajectory(traj, profile, tmp_path / "w", "s", "jump", options)


@pytest.mark.parametrize("seed", ["constant_velocity", "kiss_icp"])
def test_odometry_tracks_the_motion_with_either_seed(seed):
    """Scans of a turning, pitching drive (points at their own times): both refinement seeds
    follow the true lidar motion to a few centimetres."""
    from forestdata.conversion.lidar import Scan
    from forestdata.conversion.odometry import LidarOdometry
    from test_conversion_synthetic import LIDAR_IN_BASE, lidar_scan

    from forestdata.geometry import invert_transform, make_transform

    prof = load_profile("simulator")
    motion = Motion(v=0.8, w=0.3, still=0.3, duration=3.0)
    odo = LidarOdometry(prof.odometry, replace(prof.refinement, seed=seed))
    T_bl = make_transform(np.eye(3), LIDAR_IN_BASE)
    poses, truth = [], []
    for k in range(25):
        pts, inten, trel = lidar_scan(motion, 0.1 * k, beams=32, azimuths=720)
        times = 0.1 * k + trel.astype(np.float64)
        scan = Scan(pts.astype(np.float64), inten, times, float(times.max()))
        poses.append(odo.register(scan))
        truth.append(motion.pose(scan.stamp)[0] @ T_bl)
    rel_true = invert_transform(truth[0]) @ truth[-1]
    assert np.linalg.norm(rel_true[:3, 3]) > 1.5
    np.testing.assert_allclose(poses[-1][:3, 3], rel_true[:3, 3], atol=0.05)
    assert (odo.kiss is None) == (seed == "constant_velocity")


def test_odometry_refuses_a_non_finite_pose_and_keeps_its_state():
    """A motion prior that is not finite (predicted across a lidar gap, or the gyro's rotation,
    from NaN samples) makes the scan an ``OdometryError`` (counted as a failed scan), not a NaN
    pose in the trajectory or the map; the odometry's state stays the last scan's, and the
    next scan registers."""
    from forestdata.conversion.lidar import Scan
    from forestdata.conversion.odometry import GapPrediction, LidarOdometry, OdometryError
    from test_conversion_synthetic import lidar_scan

    prof = load_profile("simulator")
    motion = Motion(v=0.8, w=0.3, still=0.3, duration=3.0)
    odo = LidarOdometry(prof.odometry, prof.refinement)

    def scan(k: int) -> Scan:
        pts, inten, trel = lidar_scan(motion, 0.1 * k, beams=32, azimuths=720)
        times = 0.1 * k + trel.astype(np.float64)
        return Scan(pts.astype(np.float64), inten, times, float(times.max()))

    for k in range(8):
        odo.register(scan(k))
    last = odo.pose.copy()
    nan = np.full((4, 4), np.nan)
    with pytest.raises(OdometryError, match="motion prior is not finite"):
        odo.register(scan(8), GapPrediction(motion=nan, scan_motion=nan, seconds=0.3))
    with pytest.raises(OdometryError, match="motion prior is not finite"):
        odo.register(scan(8), rotation=nan[:3, :3])
    np.testing.assert_array_equal(odo.pose, last)
    pose = odo.register(scan(9))
    assert np.isfinite(pose).all() and np.linalg.norm(pose[:3, 3] - last[:3, 3]) < 0.3


def test_nan_imu_samples_leave_the_labels_finite(tmp_path):
    """An IMU that publishes NaN rate and acceleration (0.3 s of them while turning, and a few
    single samples): the gyro prior of the odometry, the attitude fusion and the lidar-IMU
    smoother skip them; the labels stay finite and close to the truth, and only the frames
    whose IMU window holds a NaN lose their IMU flag."""
    from forestdata.conversion.cache import feature_path, read_meta
    from test_conversion_synthetic import Motion, write_bag

    nan_imu = (*range(150, 180), 250, 320, 401)  # IMU samples, 100 Hz from the start
    bag = write_bag(tmp_path / "nan_imu.bag", Motion(duration=5.0), nan_imu=nan_imu)
    traj = Trajectory("nan_imu", [bag])
    folder = process_trajectory(
        traj, _profile(), tmp_path / "w", "s", "nan_imu", Options(progress=False)
    )
    t = read_meta(folder)["quality"]["truth"]
    assert t["forward_velocity_rmse"] < 0.12 and t["yaw_rate_rmse"] < 0.05, t
    for name in ("observation.velocity.linear", "observation.velocity.angular"):
        assert np.isfinite(np.load(feature_path(folder, name))).all(), name
    imu_ok = np.load(feature_path(folder, "observation.available"))[:, MODALITIES.index("imu")]
    grid = read_meta(folder)["grid_start"] - 1_700_000_000.0 + 0.1 * np.arange(len(imu_ok))  # s
    t_nan = 0.01 * np.array(nan_imu)  # s, as written
    holds_nan = ((t_nan > grid[:, None] - 0.1) & (t_nan <= grid[:, None])).any(axis=1)
    assert holds_nan.sum() == 6  # 3 frames over the run of NaNs, 1 per single sample
    np.testing.assert_array_equal(imu_ok, ~holds_nan)  # before, every frame after the first NaN


def test_causal_trajectory_reads_only_the_past():
    """``labels.causal_trajectory`` (the poses of ``observation.velocity.*``): its pose at a scan
    is the same when the scans and IMU samples after it are cut off, and it follows a 0.5 m/s
    drive; the smoother's label poses (``label.velocity.*``) are not causal."""
    from forestdata.conversion.labels import causal_trajectory, label_trajectory
    from forestdata.conversion.streams import Imu

    profile = load_profile("simulator")
    rng = np.random.default_rng(0)
    stamps = np.arange(0.0, 10.0, 0.1)  # s, 10 Hz scans
    poses = np.tile(np.eye(4), (len(stamps), 1, 1))
    poses[:, 0, 3] = 0.5 * stamps + rng.normal(0.0, 0.005, len(stamps))  # m, 5 mm noise
    t = np.arange(-0.1, 10.1, 0.005)  # s, 200 Hz IMU at rest but for the drive's noise-free 0
    imu = Imu(
        t,
        np.tile([0.0, 0.0, 9.81], (len(t), 1)),
        np.zeros((len(t), 3)),
        np.tile([1.0, 0, 0, 0], (len(t), 1)),
        np.eye(3),
    )
    segments, exclude = np.zeros(len(stamps), np.int64), np.zeros(len(stamps), bool)
    full, bias = causal_trajectory(stamps, poses, segments, imu, exclude, profile)
    k = 50
    early = t <= stamps[k - 1] + 0.005  # the IMU up to the sample after scan k-1
    cut = Imu(t[early], imu.acc[early], imu.gyro[early], imu.orientation[early], np.eye(3))
    part, _ = causal_trajectory(stamps[:k], poses[:k], segments[:k], cut, exclude[:k], profile)
    np.testing.assert_allclose(part, full[:k], atol=1e-12)
    speed = np.diff(full[:, 0, 3]) / 0.1
    assert abs(speed[20:].mean() - 0.5) < 0.01 and bias.shape == (len(stamps), 3)
    smoothed, _, _ = label_trajectory(stamps, poses, t, imu.gyro, imu.acc, profile.labels)
    smoothed_part, _, _ = label_trajectory(
        stamps[:k], poses[:k], t[early], imu.gyro[early], imu.acc[early], profile.labels
    )
    assert np.abs(smoothed_part[:, 0, 3] - smoothed[:k, 0, 3]).max() > 1e-4
