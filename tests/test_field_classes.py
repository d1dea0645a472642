"""Field classes that kiss-icp's users report, on short simulated bags (``forestdata
simulate``, coarse lidar) converted by ``process_trajectory``: a standstill in
a feature-poor clearing must be labelled as one, and shaky motion over a rock field must keep
its labels within target (BENCHMARKS.md "Field classes"; the 2- and 20-minute figures are
``benchmarks/bench_field_classes.py``'s). Plus the zero-velocity update's parts on synthetic
data: ``labels.stationary_scans``, ``fusion.smooth_positions_imu(still=...)``, the IMU's lever
arm in ``labels.label_trajectory`` and ``labels.gyro_grid_attitude``.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from forestdata.conversion.cache import feature_path, read_meta
from forestdata.conversion.fusion import smooth_positions_imu
from forestdata.conversion.labels import stationary_scans
from forestdata.conversion.profile import LabelsConfig, load_profile

from forestdata.geometry import yaw_rate
from forestdata.schema import DT, MODALITIES

FORWARD_TARGET = 0.03  # m/s, forward velocity RMSE
YAW_TARGET = 0.02  # rad/s, yaw-rate RMSE
STILL_SPEED = 0.02  # m/s: truth speed below this and |yaw rate| below STILL_RATE = standstill
STILL_RATE = 0.02  # rad/s


def simulate(out: Path, site: str, seed: int, seconds: float, column_step: int) -> None:
    """One trajectory of ``site``, every ``column_step``-th lidar firing column (fast)."""
    cmd = [sys.executable, "-m", "forestdata", "simulate", str(out), "--quiet", "--site", site]
    cmd += ["--trajectories", "1", "--minutes", str(seconds / 60), "--seed", str(seed)]
    cmd += ["--lidar-column-step", str(column_step)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]


def convert(bags: Path, work: Path, **labels) -> Path:
    """The cache folder of the bag's episode: the shipped ``simulator`` profile with its
    ``labels`` section changed by ``labels``, the default refinement."""
    from forestdata.conversion.bag import find_trajectories
    from forestdata.conversion.pipeline import Options, process_trajectory

    profile = load_profile("simulator")
    profile = dataclasses.replace(profile, labels=dataclasses.replace(profile.labels, **labels))
    (traj,) = find_trajectories(bags)
    return process_trajectory(traj, profile, work, "sim", traj.name, Options(progress=False))


def errors(folder: Path) -> dict[str, np.ndarray]:
    """Per labelled frame: forward velocity and yaw-rate error against the truth, the labelled
    forward velocity, the truth's standstill mask and roll/pitch rate (rad/s)."""
    from forestdata.geometry import quat_to_matrix, so3_log

    def load(key: str) -> np.ndarray:
        return np.load(feature_path(folder, key)).astype(np.float64)

    ok = np.load(feature_path(folder, "observation.available"))[
        :, MODALITIES.index("velocity_linear")
    ]
    ok[0] = False
    v, vt = load("label.velocity.linear"), load("truth.velocity.linear")  # base, m/s
    q, qt = load("label.velocity.angular"), load("truth.velocity.angular")
    yaw_t = yaw_rate(qt, DT)
    still = (np.linalg.norm(vt, axis=1) < STILL_SPEED) & (np.abs(yaw_t) < STILL_RATE)
    w_true = so3_log(quat_to_matrix(qt)) / DT  # rad/s about base x, y, z
    return {
        "forward": (v[:, 0] - vt[:, 0])[ok],
        "yaw": (yaw_rate(q, DT) - yaw_t)[ok],
        "label_forward": v[ok, 0],
        "still": still[ok],
        "roll_pitch_rate": np.hypot(w_true[:, 0], w_true[:, 1])[ok],
        "labelled": ok[1:],
    }


def rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def test_standstill_in_a_clearing_is_labelled_still(tmp_path):
    """Seed 29 of ``clearing``: it drives for 7 s, stands 4.6 s, drives again. In this clearing
    the scan match alone wanders while the robot stands (the 2-minute bag: 0.15 m/s mean
    |forward| at standstills); with ``labels.zero_velocity`` (on in the shipped profile) the
    standstill labels are near 0 and the labels around them within target. Without it this
    bag gives 0.0062 / 0.0146 m/s mean / p95 |forward| at the standstill."""
    bags = tmp_path / "bags"
    # every 4th column: with every 8th the clearing's few trunks are too sparse to register on
    # (61 of 150 scans rejected, forward RMSE 0.20 m/s)
    simulate(bags, "clearing", seed=29, seconds=15.0, column_step=4)
    folder = convert(bags, tmp_path / "work")
    e = errors(folder)
    assert e["labelled"].mean() >= 0.95
    assert e["still"].sum() >= 30  # 3 s of the 4.6 s stop at least
    still = np.abs(e["label_forward"][e["still"]])
    assert still.mean() < 0.005 and np.quantile(still, 0.95) < 0.01, np.sort(still)[-5:]
    assert read_meta(folder)["quality"]["zero_velocity_scans"] >= 30
    moving = ~e["still"]
    assert rmse(e["forward"][moving]) <= FORWARD_TARGET
    assert rmse(e["yaw"]) <= YAW_TARGET


def test_rock_field_labels_stay_within_target(tmp_path):
    """Seed 1 of ``rock-field`` (1800 rocks a hectare, rough ground), with
    ``labels.imu_lever_arm`` and ``labels.gyro_grid_attitude`` (on in the shipped profile):
    the labels within target
    overall and on the roughest decile of frames (true roll/pitch rate). Without them, on the
    2-minute bag of the same seed, that decile's forward RMSE is 0.058 m/s (the IMU sits 0.1 m
    above base: omega x r taken for the base's motion) and its yaw-rate RMSE 0.023 rad/s (the
    rotation between the scan stamps lost to interpolation; BENCHMARKS.md "Field classes")."""
    bags = tmp_path / "bags"
    simulate(bags, "rock-field", seed=1, seconds=15.0, column_step=8)
    folder = convert(bags, tmp_path / "work")
    e = errors(folder)
    assert e["labelled"].mean() >= 0.95
    assert np.quantile(e["roll_pitch_rate"], 0.5) > 0.1  # it shakes: rad/s
    assert rmse(e["forward"]) <= FORWARD_TARGET
    assert rmse(e["yaw"]) <= YAW_TARGET
    rough = e["roll_pitch_rate"] >= np.quantile(e["roll_pitch_rate"], 0.9)
    assert rmse(e["forward"][rough]) <= FORWARD_TARGET
    assert rmse(e["yaw"][rough]) <= YAW_TARGET


def test_imu_lever_arm_keeps_a_pitching_base_still():
    """A base that only pitches (2 Hz, 0.05 rad) about its origin, the IMU 0.1 m above it: the
    accelerometer feels the IMU point swing (omega x r), the lidar sees the base stand. With
    the lever arm the label positions stand; without, they swing with the IMU point."""
    from forestdata.conversion.labels import label_trajectory

    from forestdata.geometry import make_transform

    def pitch(t: np.ndarray) -> np.ndarray:  # rad
        return 0.05 * np.sin(2 * np.pi * 2.0 * t)

    def rot_y(a: np.ndarray) -> np.ndarray:
        c, s = np.cos(a), np.sin(a)
        R = np.zeros((len(a), 3, 3))
        R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
        return R

    r = np.array([0.0, 0.0, 0.1])  # m, the IMU in base
    imu_t = np.arange(0.0, 10.0, 0.01)
    fine = np.arange(-0.01, 10.01, 0.001)
    p_imu = np.einsum("nij,j->ni", rot_y(pitch(fine)), r)  # world, m
    a_imu = np.gradient(np.gradient(p_imu, fine, axis=0), fine, axis=0)
    a_imu = np.stack([np.interp(imu_t, fine, a_imu[:, i]) for i in range(3)], axis=1)
    R_imu = rot_y(pitch(imu_t))
    acc = np.einsum("nji,nj->ni", R_imu, a_imu + np.array([0.0, 0.0, 9.81]))  # base frame
    rate = 0.05 * 2 * np.pi * 2.0 * np.cos(2 * np.pi * 2.0 * imu_t)
    gyro = np.stack([0 * rate, rate, 0 * rate], axis=1)  # base frame, rad/s
    stamps = np.arange(0.05, 9.95, 0.1)
    poses = make_transform(rot_y(pitch(stamps)), np.zeros((len(stamps), 3)))  # exact lidar
    settings = LabelsConfig()
    speeds = []
    for lever in (None, r):
        out, _, rejected = label_trajectory(stamps, poses, imu_t, gyro, acc, settings, None, lever)
        assert not rejected.any()
        speeds.append(np.abs(np.diff(out[:, 0, 3])).max() / 0.1)  # forward (x), m/s
    assert speeds[0] > 0.02  # about omega_y * r_z = 0.063 m/s at the peak, partly smoothed
    assert speeds[1] < 0.1 * speeds[0]


# --- the zero-velocity update's parts, on synthetic data -------------------------------------


def _drive_with_stops(stops: list[tuple[float, float]], seconds: float = 10.0, seed: int = 0):
    """Scan stamps (10 Hz), wheel odometry (50 Hz: t, forward m/s), gyro (100 Hz, base rad/s)
    of a robot driving at 0.5 m/s except in ``stops`` ([start, end) s), with sensor noise."""
    rng = np.random.default_rng(seed)
    stamps = np.arange(0.05, seconds, 0.1)
    wheel_t = np.arange(0.0, seconds, 0.02)
    stopped = np.zeros(len(wheel_t), dtype=bool)
    for a, b in stops:
        stopped |= (wheel_t >= a) & (wheel_t < b)
    wheel_v = np.where(stopped, 0.0, 0.5) + rng.normal(0, 0.005, len(wheel_t))
    imu_t = np.arange(0.0, seconds, 0.01)
    gyro = np.array([0.002, -0.001, 0.003]) + rng.normal(0, 0.004, (len(imu_t), 3))
    return stamps, wheel_t, wheel_v, imu_t, gyro


def test_stationary_scans_need_wheels_and_gyro_at_rest_long_enough():
    settings = LabelsConfig(zero_velocity=True)
    stamps, wheel_t, wheel_v, imu_t, gyro = _drive_with_stops([(3.0, 6.0), (8.0, 8.3)])
    # the scan match: at 0.5 m/s along x but in the stops, with 2 cm of noise (m, map frame)
    speed = np.interp(stamps, wheel_t, np.where(np.abs(wheel_v) < 0.1, 0.0, 0.5))
    rng = np.random.default_rng(2)
    positions = np.zeros((len(stamps), 3))
    positions[:, 0] = np.cumsum(speed * 0.1) + rng.normal(0, 0.02, len(stamps))
    still = stationary_scans(stamps, positions, imu_t, gyro, wheel_t, wheel_v, settings)
    mid = (stamps[:-1] + stamps[1:]) / 2  # interval k is (stamps[k-1], stamps[k]]
    assert still[0] == 0
    inside = (mid > 3.2) & (mid < 5.8)
    assert still[1:][inside].all()
    assert not still[1:][(mid < 2.9) | (mid > 6.1)].any()  # moving, or the 0.3 s stop
    # turning in place: the wheels stopped (mean speed 0), the gyro not
    turning = gyro + np.array([0.0, 0.0, 0.3])
    assert not stationary_scans(stamps, positions, imu_t, turning, wheel_t, wheel_v, settings).any()
    # sliding on with the wheels stopped (mud after a stop): the scans see it move
    sliding = positions.copy()
    sliding[:, 1] += 0.05 * np.clip(stamps - 3.0, 0.0, 3.0)  # 0.05 m/s sideways in the stop
    assert not stationary_scans(stamps, sliding, imu_t, gyro, wheel_t, wheel_v, settings).any()
    # no wheel odometry: no standstill from the gyro alone
    none = np.zeros(0)
    assert not stationary_scans(stamps, positions, imu_t, gyro, none, none, settings).any()


def test_zero_velocity_update_holds_a_wandering_scan_match_still():
    """A robot standing 10 s while its scan match wanders (a random walk of 2 cm per scan plus
    2 cm of noise, as in a feature-poor clearing), the IMU reading gravity: without the update
    the smoothed positions follow the wander, with it they stand (within 1 cm/s)."""
    rng = np.random.default_rng(1)
    stamps = np.arange(0.0, 10.0, 0.1)
    k = len(stamps)
    wander = np.cumsum(rng.normal(0, 0.02, (k, 3)), axis=0) + rng.normal(0, 0.02, (k, 3))
    wander[:, 2] *= 0.1  # the ground holds the height
    imu_t = np.arange(-0.05, 10.05, 0.01)
    acc = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.03, (len(imu_t), 3))
    R = np.repeat(np.eye(3)[None], k, axis=0)
    still = np.ones(k, dtype=bool)
    still[0] = False
    kwargs = {"sigma_lidar": 0.04, "sigma_acc": 0.1, "sigma_bias": 0.02, "gate": 6.0}
    p_off, _, _ = smooth_positions_imu(stamps, wander, imu_t, acc, R, **kwargs)
    p_none, _, _ = smooth_positions_imu(stamps, wander, imu_t, acc, R, still=None, **kwargs)
    np.testing.assert_array_equal(p_off, p_none)  # None: the smoother as it was
    p_on, v_on, _ = smooth_positions_imu(stamps, wander, imu_t, acc, R, still=still, **kwargs)
    speed_off = np.linalg.norm(np.diff(p_off, axis=0), axis=1) / 0.1
    speed_on = np.linalg.norm(np.diff(p_on, axis=0), axis=1) / 0.1
    assert speed_off.mean() > 0.05  # the wander reaches the labels ...
    assert speed_on.mean() < 0.1 * speed_off.mean() and speed_on.max() < 0.01  # ... not with it
    assert np.abs(v_on).max() < 0.01


def test_gyro_grid_attitude_keeps_the_rotation_between_scans():
    """A yaw rate oscillating at 3 Hz (0.5 rad/s), exact label attitudes at the 10 Hz scan
    stamps, the grid 0.096 s after each stamp: interpolating between the stamps misses the
    rotation between them, carrying the gyro from the last stamp keeps it."""
    from forestdata.conversion.labels import gyro_grid_attitude

    from forestdata.geometry import interpolate_poses, make_transform, rot_z, so3_log

    def yaw(t: np.ndarray) -> np.ndarray:  # rad: the integral of 0.5 sin(2 pi 3 t)
        return 0.5 * (1 - np.cos(2 * np.pi * 3.0 * t)) / (2 * np.pi * 3.0)

    imu_t = np.arange(0.0, 5.0, 0.001)
    gyro = np.zeros((len(imu_t), 3))
    gyro[:, 2] = 0.5 * np.sin(2 * np.pi * 3.0 * imu_t)  # rad/s, base z
    stamps = np.arange(0.05, 4.95, 0.1)
    R_scans = rot_z(yaw(stamps))
    grid = stamps[:-1] + 0.096
    bias = np.zeros((len(stamps), 3))
    R, carried = gyro_grid_attitude(
        grid, stamps, R_scans, bias, imu_t, gyro, load_profile("simulator")
    )
    assert carried.all()
    true = rot_z(yaw(grid))
    err = np.linalg.norm(so3_log(np.swapaxes(R, 1, 2) @ true), axis=1)
    poses = make_transform(R_scans, np.zeros((len(stamps), 3)))
    R_interp = interpolate_poses(stamps, poses, grid)[:, :3, :3]
    err_interp = np.linalg.norm(so3_log(np.swapaxes(R_interp, 1, 2) @ true), axis=1)
    assert err.max() < 1e-5 and err_interp.max() > 1e-3  # rad


@pytest.mark.parametrize("value", [0.0, -0.1])
def test_zero_velocity_settings_are_checked(tmp_path, value):
    from forestdata.conversion.profile import ProfileError

    bad = tmp_path / "bad.yaml"
    lidar = "topics: {lidar: {topic: /points, types: [sensor_msgs/msg/PointCloud2]}}\n"
    bad.write_text(lidar + f"labels: {{zero_velocity: true, sigma_still: {value}}}\n")
    with pytest.raises(ProfileError, match="labels.sigma_still"):
        load_profile(bad)


def test_site_behaviour_weights_default_to_the_drivers_and_are_checked():
    from forestdata.simulator.world import (
        BEHAVIOUR_P,
        SiteConfig,
        behaviour_probabilities,
        load_site,
    )

    from forestdata.errors import InputError

    assert behaviour_probabilities({}) is BEHAVIOUR_P  # sites without weights: as before
    assert load_site("maple-grove").behaviour_weights == {}
    clearing = load_site("clearing")
    p = behaviour_probabilities(clearing.behaviour_weights)
    assert sum(p) == pytest.approx(1.0) and p[3] > 2 * BEHAVIOUR_P[3]  # stops more often
    assert clearing.stop_seconds == (3.0, 10.0)
    with pytest.raises(InputError, match="x.yaml: unknown driver behaviour 'nap'"):
        SiteConfig.from_dict({"name": "x", "behaviour_weights": {"nap": 1.0}}, "x.yaml")
    zero = dict.fromkeys(("cruise", "curve", "turn_in_place", "stop", "reverse"), 0.0)
    with pytest.raises(InputError, match="x.yaml: behaviour weights sum to 0"):
        SiteConfig.from_dict({"name": "x", "behaviour_weights": zero}, "x.yaml")
    with pytest.raises(InputError, match="x.yaml: stop_seconds"):
        SiteConfig.from_dict({"name": "x", "stop_seconds": [2.0, 1.0]}, "x.yaml")
