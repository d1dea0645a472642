"""The failure detector's limits fit the robot, and label loss is loud (issue 28, items 1-2).

Bags of a faster robot: the simulator's Husky drive (PointCloud2, 6 s, seed 5, every 8th
firing column) with every length scaled by 6 (``scaled_bag``): 3.2 m/s median, 4.4 m/s at
the 95th percentile, like the issue's 4 m/s car, above the 3 m/s default limit. With its
command and wheel odometry the limits come from the bag and the labels stay; lidar only,
with the issue's four-line profile, the default holds, the labels go to ``jump``, and
``convert`` says so (``--strict``: an error, nothing written).
"""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from forestdata.conversion.limits import DEFAULT_MAX_SPEED, MARGIN, detector_limits
from forestdata.conversion.profile import ProfileError, load_profile, profile_from_dict
from scaled_bag import scale_bag

FACTOR = 6.0  # lengths and speeds of the simulated drive (0.5 m/s median) scaled by this
LIDAR_ONLY = ("/cmd_vel", "/husky_velocity_controller/odom", "/imu/data")
#: the issue's four-line profile: the lidar topic only
FOUR_LINES = """topics:
  lidar:
    topic: /velodyne_points
    types: [sensor_msgs/msg/PointCloud2]
"""


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    """``fast``: the scaled drive with every stream; ``lidar_only``: without command, wheel
    odometry and IMU. Each in a folder of its own."""
    tmp = tmp_path_factory.mktemp("limits")
    cmd = [sys.executable, "-m", "forestdata", "simulate", str(tmp / "sim"), "--quiet"]
    cmd += ["--seed", "5", "--trajectories", "1", "--minutes", "0.1", "--lidar-column-step", "8"]
    r = subprocess.run([*cmd, "--lidar", "pointcloud2"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    slow = Path(r.stdout.split()[0])
    out = {}
    for name, drop in (("fast", ()), ("lidar_only", LIDAR_ONLY)):
        (tmp / name).mkdir()
        out[name] = scale_bag(slow, tmp / name / f"{name}.bag", FACTOR, drop)
    return out


def _episode(bag: Path, work: Path, **odometry) -> tuple[dict, np.ndarray]:
    """``episode.json`` and ``pose.valid`` of the bag converted with the simulator profile
    (refined), its ``odometry`` settings changed by ``odometry``."""
    from forestdata.conversion.bag import find_trajectories
    from forestdata.conversion.pipeline import Options, process_trajectory

    (traj,) = find_trajectories(bag)
    profile = load_profile("simulator")
    profile = replace(profile, odometry=replace(profile.odometry, **odometry))
    folder = process_trajectory(traj, profile, work, "sim", "t", Options(progress=False))
    meta = json.loads((folder / "episode.json").read_text())
    return meta, np.load(folder / "pose.valid.npy")[:, 0]


def test_limits_come_from_the_profile_else_the_bag_else_the_defaults():
    command = np.array([[0.0, 4.0, 0.5], [1.0, -4.4, -2.6]])  # t, m/s, rad/s
    wheel = np.array([[0.0, 4.2], [1.0, 1.0]])
    gyro = np.zeros((3, 3))
    bag = detector_limits(None, None, command, wheel, gyro)
    assert bag.max_speed_from == "bag" and bag.max_speed == pytest.approx(MARGIN * 4.4, 0.01)
    assert bag.max_rate_from == "bag" and bag.max_rate == pytest.approx(MARGIN * 2.6, 0.01)
    assert bag.measured_speed_by == ("command", "wheel_odometry")
    given = detector_limits(2.0, 1.0, command, wheel, gyro)  # the profile's value wins
    assert (given.max_speed, given.max_rate, given.max_speed_from) == (2.0, 1.0, "profile")
    slow = detector_limits(None, None, np.array([[0.0, 1.0, 0.3]]), None, None)  # a Husky
    assert (slow.max_speed, slow.max_speed_from) == (DEFAULT_MAX_SPEED, "default")
    nothing = detector_limits(None, None)  # lidar only
    assert nothing.max_speed == DEFAULT_MAX_SPEED and nothing.measured_speed is None
    # a few glitched wheel samples (0.3 %) do not open the detector up
    glitchy = np.stack([np.arange(1000.0), np.r_[np.full(997, 2.0), [90.0] * 3]], 1)
    assert detector_limits(None, None, None, glitchy).max_speed == pytest.approx(3.0)


def test_profile_limits_are_null_by_default_and_checked():
    odometry = load_profile("simulator").odometry
    assert odometry.max_speed is None and odometry.max_rate is None
    topics = {"lidar": {"types": ["sensor_msgs/msg/PointCloud2"]}}
    p = profile_from_dict({"topics": topics, "odometry": {"max_speed": "5"}}, "r.yaml", "r")
    assert p.odometry.max_speed == 5.0
    with pytest.raises(ProfileError, match=r"r\.yaml: odometry\.max_rate: must be > 0"):
        profile_from_dict({"topics": topics, "odometry": {"max_rate": -1}}, "r.yaml", "r")


def test_a_fast_robot_keeps_its_labels_with_the_limits_of_its_bag(bags, tmp_path):
    meta, pose_valid = _episode(bags["fast"], tmp_path / "auto")
    q, limits = meta["quality"], meta["settings"]["failure_detector"]
    assert q["speed_m_s"]["median"] > DEFAULT_MAX_SPEED  # faster than the default limit
    assert limits["max_speed_from"] == "bag" and limits["max_speed"] > q["speed_m_s"]["p95"]
    assert q["velocity_kept_fraction"] >= 0.9, q["velocity_lost"]
    assert q["truth"]["forward_velocity_rmse"] < 0.1
    # the profile's value wins over the bag's: the old default loses most labels to 'jump',
    # and the frames that lost them have no valid pose either
    meta, pose_valid = _episode(bags["fast"], tmp_path / "given", max_speed=DEFAULT_MAX_SPEED)
    q = meta["quality"]
    assert meta["settings"]["failure_detector"]["max_speed_from"] == "profile"
    assert q["velocity_kept_fraction"] < 0.5 and q["velocity_lost"]["jump"] > 20
    assert q["pose_valid_fraction"] == pytest.approx(pose_valid.mean())
    assert pose_valid.mean() < 0.5


def test_label_loss_is_a_warning_naming_the_file_reason_and_setting(bags, tmp_path, forestdata_cli):
    """Lidar only, with the four-line profile: nothing measures the robot's speed, the default
    limit throws the labels away; ``convert`` warns and prints the summary, ``--strict``
    fails in one line (exit 2) and writes nothing."""
    profile = tmp_path / "car.yaml"
    profile.write_text(FOUR_LINES)
    args = [bags["lidar_only"].parent, "--profile", profile, "--site", "road", "--quiet"]
    args += ["--no-report"]
    with pytest.warns(UserWarning) as caught:
        code, out, err = forestdata_cli("convert", args[0], tmp_path / "ds", *args[1:])
    assert code == 0, err
    (warning,) = [w for w in caught if type(w.message).__name__ == "LabelLossWarning"]
    text = str(warning.message)
    assert str(bags["lidar_only"]) in text and "'jump'" in text
    assert "odometry.max_speed = 3 m/s (the default: the bag has no command" in text
    assert "set odometry.max_speed" in text
    lines = out.splitlines()
    row = next(line for line in lines if line.strip().startswith("lidar_only"))
    assert "jump" in row and "under 90 %" in row
    assert lines[-1] == f"wrote {tmp_path / 'ds'}"

    code, out, err = forestdata_cli("convert", args[0], tmp_path / "strict", *args[1:], "--strict")
    assert code == 2
    (line,) = err.strip().splitlines()
    assert line.startswith(f"error: {bags['lidar_only']}: kept ") and "odometry.max_speed" in line
    assert not (tmp_path / "strict").exists()


def test_write_profile_writes_the_limits_it_measured(bags, tmp_path, forestdata_cli):
    out = tmp_path / "fast.yaml"
    code, _, err = forestdata_cli("inspect", bags["fast"], "--write-profile", out, "--quiet")
    assert code == 0, err
    odometry = load_profile(out).odometry
    assert odometry.max_speed == pytest.approx(MARGIN * FACTOR * 0.75, abs=0.5)  # 0.75 m/s x 6
    assert odometry.max_rate == 3.0  # the turns are the Husky's: the default
    out = tmp_path / "lidar_only.yaml"
    code, _, err = forestdata_cli("inspect", bags["lidar_only"], "--write-profile", out, "--quiet")
    assert code == 0, err
    assert load_profile(out).odometry.max_speed is None
    assert "# CHECK odometry.max_speed: no command or wheel odometry" in out.read_text()
