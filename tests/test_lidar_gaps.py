"""Lidar gaps re-acquired by the global registration: where the motion predicted across a
gap is too far off for the registration from the prediction to be accepted
(``odometry.reacquire_*``), the first scan after the gap is placed by an Open3D RANSAC
registration on FPFH features against the local map (``LidarOdometry._relocalize``), held to
the same fitness and RMSE checks; the poses stay in one segment and follow the truth.

The bags are ``test_conversion_faults``' (13 s of seed 5, every 8th lidar firing column, the
lidar silent over ``GAP`` while the robot turns by about 40 degrees), converted with the
default refinement. The prediction is made poor in two ways: the IMU, wheel odometry and
command lost over the gap too (only the last command predicts, held for ``command_timeout``,
then standing still), and a prediction turned by 90 degrees and moved by 1 m
(``predict_motion`` patched). Last, a 9.5 s gap bridged in one segment keeps its labels (the
label smoother restarts at the gap).
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from forestdata.conversion.cache import feature_path, read_meta
from test_conversion_faults import GAP, _check_gap_episode, _convert_gap

from forestdata.geometry import make_transform, quat_to_matrix, rot_z, yaw_of

WINDOW = f"{GAP[0]}:{GAP[1]}"  # s into the trajectory


def _simulate_gap(out: Path, *dropouts: str, window: str = WINDOW, seconds: float = 13) -> Path:
    """``seconds`` of seed 5 with the lidar silent over ``window`` (s into the trajectory,
    ``START:END``), and the modalities ``dropouts`` too; its bag."""
    cmd = [sys.executable, "-m", "forestdata", "simulate", str(out), "--quiet", "--seed", "5"]
    cmd += ["--trajectories", "1", "--minutes", str(seconds / 60), "--lidar-column-step", "8"]
    for modality in ("lidar", *dropouts):
        cmd += ["--dropout", f"{modality}:{window}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return Path(r.stdout.split()[0])


@pytest.fixture(scope="module")
def lidar_gap_bag(tmp_path_factory) -> Path:
    """The lidar silent over ``GAP`` (the gyro and wheel odometry go on)."""
    return _simulate_gap(tmp_path_factory.mktemp("lidar-gap"))


@pytest.fixture(scope="module")
def blind_gap_bag(tmp_path_factory) -> Path:
    """The lidar, IMU, wheel odometry and command all silent over ``GAP``."""
    return _simulate_gap(tmp_path_factory.mktemp("blind-gap"), "imu", "odom", "cmd")


def _gap_frames(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Frames before the gap and from its second scan on (bool (N,) each)."""
    meta = read_meta(folder)
    stamps = np.load(folder / "scan_stamps.npy")
    grid = meta["grid_start"] + 0.1 * np.arange(meta["num_frames"])  # s
    k = int(np.argmax(np.diff(stamps)))  # the gap: (stamps[k], stamps[k + 1])
    return grid <= stamps[k] + 1e-6, grid > stamps[k + 2] + 1e-6


def _headings(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: the heading of ``pose.orientation`` and of the truth (rad, map frame)."""
    q = np.load(feature_path(folder, "pose.orientation"))
    qt = np.load(feature_path(folder, "truth.pose.orientation"))
    return yaw_of(quat_to_matrix(q)), yaw_of(quat_to_matrix(qt))


def _check_headings_follow_the_truth(folder: Path) -> float:
    """The map-frame heading after the gap within 2 degrees of the truth's; returns the true
    turn across the gap (degrees, from the last frame before it to the first after it)."""
    before, after = _gap_frames(folder)
    yaw, true_yaw = _headings(folder)
    error = np.angle(np.exp(1j * (yaw - true_yaw)))  # rad, wrapped
    assert np.degrees(np.abs(error[after])).max() < 2.0, np.degrees(np.abs(error[after])).max()
    i, j = np.flatnonzero(before)[-1], np.flatnonzero(after)[0]
    return float(np.degrees(np.abs(np.angle(np.exp(1j * (true_yaw[j] - true_yaw[i]))))))


def test_lidar_gap_with_the_other_streams_lost_is_relocalized(tmp_path, blind_gap_bag):
    """No gyro, wheel odometry nor command over the 3 s gap: the last command held for its
    0.5 s timeout, then standing still, is the prediction, while the robot turned by over 30
    degrees, more than the registration may correct (``reacquire_max_correction_deg``, 10).
    The global registration places the first scan after the gap in the same map: labels within
    target after it, positions within 0.3 m and headings within 2 degrees of the truth."""
    folder = _convert_gap(blind_gap_bag, tmp_path / "work", refine=True)
    _check_gap_episode(
        folder, 1, prediction="rotation: command, translation: command", reacquisition="relocalized"
    )
    gap = read_meta(folder)["quality"]["lidar_gaps"][0]
    assert gap["fitness"] >= 0.6 and gap["rmse_m"] <= 0.25, gap  # reacquire_min_fitness, _rmse
    assert _check_headings_follow_the_truth(folder) > 30.0


def test_lidar_gap_with_the_other_streams_lost_without_relocalization_restarts(
    tmp_path, blind_gap_bag
):
    """The same gap with ``odometry.relocalize: false``: the registration from the prediction
    is refused, so the map restarts (a new segment): the global registration is what bridged
    it above."""
    folder = _convert_gap(blind_gap_bag, tmp_path / "work", refine=True, relocalize=False)
    (gap,) = read_meta(folder)["quality"]["lidar_gaps"]
    assert gap["outcome"] == "new_segment" and gap["reacquisition"] == "new_segment", gap
    assert read_meta(folder)["quality"]["pose_segments"] == 2


def _turn_the_prediction_across_the_gap(monkeypatch) -> None:
    """The motion predicted across the gap turned by 90 degrees and moved 1 m forward."""
    from forestdata.conversion import pipeline

    predict = pipeline.predict_motion
    error = make_transform(rot_z(np.pi / 2), np.array([1.0, 0.0, 0.0]))  # base frame at t1

    def wrong_prediction(sources, t0, t1, R_map_base0, v0_base):
        motion, how = predict(sources, t0, t1, R_map_base0, v0_base)
        if t1 - t0 > 1.0:  # across the gap (not the 0.1 s sweep of the scan after it)
            motion = motion @ error
        return motion, how

    monkeypatch.setattr(pipeline, "predict_motion", wrong_prediction)


def test_lidar_gap_with_a_wrong_prediction_is_relocalized(tmp_path, lidar_gap_bag, monkeypatch):
    """The motion predicted across the gap turned by 90 degrees and moved 1 m forward: the
    registration from that prediction ends in a wrong pose (further than the allowed
    correction from it), the global registration finds the right one. Labels within target
    after the gap, positions within 0.3 m and headings within 2 degrees of the truth."""
    _turn_the_prediction_across_the_gap(monkeypatch)
    folder = _convert_gap(lidar_gap_bag, tmp_path / "work", refine=True)
    _check_gap_episode(folder, 1, reacquisition="relocalized")
    _check_headings_follow_the_truth(folder)


def test_the_best_fitting_global_registration_is_kept(tmp_path, lidar_gap_bag, monkeypatch):
    """RANSAC can draw a pose metres off that passes the checks (the ground matches from
    anywhere; seen about once in 100 draws on this bag, fitness 0.86 against 0.99): the first
    draw is made such a one, 5 m off with fitness 0.86; every draw is made and the
    best-fitting kept, so the poses after the gap still follow the truth."""
    from forestdata.conversion.odometry import Fit, LidarOdometry

    relocalize, draws = LidarOdometry._relocalize, []

    def first_draw_off(self, frame, predicted):
        pose, fit = relocalize(self, frame, predicted)
        draws.append(fit)
        if len(draws) == 1:
            return make_transform(np.eye(3), np.array([5.0, 0.0, 0.0])) @ pose, Fit(0.86, 0.19)
        return pose, fit

    _turn_the_prediction_across_the_gap(monkeypatch)
    monkeypatch.setattr(LidarOdometry, "_relocalize", first_draw_off)
    folder = _convert_gap(lidar_gap_bag, tmp_path / "work", refine=True)
    assert len(draws) == 3, draws  # odometry.relocalize_attempts
    _check_gap_episode(folder, 1, reacquisition="relocalized")
    _check_headings_follow_the_truth(folder)


def test_lidar_gap_just_under_the_reacquire_limit_keeps_its_labels(tmp_path):
    """A 9.5 s dropout (9.6 s between scans, under ``reacquire_max_gap_s``, 10 s) while the
    robot turns both ways and reverses: bridged in one segment, and the labels after it are
    back from its second scan, the positions within 0.3 m of the truth."""
    bag = _simulate_gap(tmp_path / "bags", window="3:12.5", seconds=20)
    folder = _convert_gap(bag, tmp_path / "work", refine=True)
    (gap,) = read_meta(folder)["quality"]["lidar_gaps"]
    assert gap["outcome"] == "bridged" and gap["reacquisition"] == "registered", gap
    _, after = _gap_frames(folder)
    ok = np.load(feature_path(folder, "observation.available"))[:, 0]
    assert ok[after].mean() > 0.9, ok[after].mean()
    p = np.load(feature_path(folder, "pose.position"))
    pt = np.load(feature_path(folder, "truth.pose.position"))
    assert np.linalg.norm(p[after] - pt[after], axis=1).max() < 0.3


def test_a_scan_after_a_gap_that_fails_to_register_extends_the_gap(
    tmp_path, lidar_gap_bag, monkeypatch
):
    """The first scan after the gap cannot be registered (an ``OdometryError``: too few points
    in range, or a non-finite motion prior): it is a failed scan, the gap runs on to the next
    scan, which re-acquires, and the episode lists one gap (0.1 s longer), not an
    "unregistered" one beside it."""
    from forestdata.conversion.odometry import LidarOdometry, OdometryError

    register = LidarOdometry.register
    refused = []

    def first_after_gap_fails(self, scan, gap=None, rotation=None):
        if gap is not None and not refused:
            refused.append(scan.stamp)
            raise OdometryError(f"scan at {scan.stamp:.3f} s refused by the test")
        return register(self, scan, gap, rotation)

    monkeypatch.setattr(LidarOdometry, "register", first_after_gap_fails)
    folder = _convert_gap(lidar_gap_bag, tmp_path / "work", refine=True)
    meta = read_meta(folder)
    (gap,) = meta["quality"]["lidar_gaps"]
    assert gap["outcome"] == "bridged" and gap["reacquisition"] == "registered", gap
    assert abs(gap["seconds"] - (GAP[1] - GAP[0]) - 0.1) < 0.25, gap
    assert meta["quality"]["input"]["lidar"]["failed"] == 1
    _check_headings_follow_the_truth(folder)
