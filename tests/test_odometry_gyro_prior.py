"""The lidar odometry's rotation prior from the gyro (``odometry.gyro_prior``,
``gaps.gyro_rotation``): each scan is deskewed and its registration started from the rotation
the gyro measured over the scan interval, not the last interval's.

The bag is the first 90 s of the 20-minute maple-grove drive of BENCHMARKS.md "Field classes"
(seed 21, every 4th firing column). At 79-83 s the robot turns at 0.9 rad/s near the site's
border, where half the scan sees no trunks, and the turn stops within one scan. Started from the
last interval's rotation, 5 degrees off, the registration converges to a heading 18-23 degrees
wrong, and the local map keeps it: 7 % drift, forward labels 0.11 m/s RMSE.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from forestdata.conversion.cache import SCAN_POSES_FILE, SCAN_STAMPS_FILE, feature_path, read_meta
from forestdata.conversion.gaps import MotionSources, gyro_rotation
from forestdata.conversion.profile import load_profile

from forestdata.geometry import quat_to_matrix, so3_exp


def test_gyro_rotation_integrates_the_gyro_over_the_interval():
    t = np.arange(0.0, 1.0, 0.01)  # 100 Hz
    w = np.array([0.1, -0.2, 0.9])  # rad/s, constant
    gyro = np.tile(w, (len(t), 1))
    empty = np.zeros((0, 2))
    src = MotionSources(t, gyro, np.zeros_like(gyro), empty, np.zeros((0, 3)), 0.5)
    R = gyro_rotation(src, 0.205, 0.305)  # between samples at both ends
    np.testing.assert_allclose(R, so3_exp(w * 0.1), atol=1e-12)
    assert gyro_rotation(src, 0.95, 1.05) is None  # no sample after the interval
    holed = MotionSources(np.delete(t, range(30, 60)), np.delete(gyro, range(30, 60), 0),
                          np.zeros((70, 3)), empty, np.zeros((0, 3)), 0.5)  # fmt: skip
    assert gyro_rotation(holed, 0.25, 0.35) is None  # a 0.31 s hole


@pytest.fixture(scope="module")
def turn_bag(tmp_path_factory) -> Path:
    bags = tmp_path_factory.mktemp("turn") / "bags"
    # the drive as the driver made it before its escape from loops (simulator/driver.py):
    # seed 21 escapes once before 79 s, and its turn at the border is another then
    no_escape = "import forestdata.simulator.driver as D; D.ESCAPE_AFTER = 10**6; "
    no_escape += "D.ESCAPE_TRYING = float('inf'); from forestdata.cli import run; run()"
    cmd = [sys.executable, "-c", no_escape, "simulate", str(bags), "--quiet", "--jobs", "1"]
    cmd += ["--site", "maple-grove", "--trajectories", "1", "--minutes", "1.5", "--seed", "21"]
    cmd += ["--lidar-column-step", "4"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return bags


def convert(bags: Path, work: Path, gyro_prior: bool) -> Path:
    from forestdata.conversion.bag import find_trajectories
    from forestdata.conversion.pipeline import Options, process_trajectory

    profile = load_profile("simulator")
    odometry = dataclasses.replace(profile.odometry, gyro_prior=gyro_prior)
    (traj,) = find_trajectories(bags)
    return process_trajectory(
        traj, dataclasses.replace(profile, odometry=odometry), work, "sim", traj.name,
        Options(progress=False),
    )  # fmt: skip


def heading_error_deg(folder: Path, seconds: float) -> float:
    """The registered scan poses' change of heading from the first scan to ``seconds`` into
    the episode, less the truth's (degrees)."""
    meta = read_meta(folder)
    stamps = np.load(folder / SCAN_STAMPS_FILE)
    poses = np.load(folder / SCAN_POSES_FILE)
    q = np.load(feature_path(folder, "truth.pose.orientation")).astype(np.float64)
    R_true = quat_to_matrix(q)
    grid = meta["grid_start"] + 0.1 * np.arange(len(q))
    true_yaw = np.interp(stamps, grid, np.unwrap(np.arctan2(R_true[:, 1, 0], R_true[:, 0, 0])))
    yaw = np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    k = int(np.searchsorted(stamps - stamps[0], seconds))
    return float(np.degrees((yaw[k] - yaw[0]) - (true_yaw[k] - true_yaw[0])))


@pytest.mark.parametrize("gyro_prior", [True, False])
def test_a_sharp_turn_in_a_sparse_scene_keeps_its_heading_with_the_gyro_prior(
    tmp_path, turn_bag, gyro_prior
):
    folder = convert(turn_bag, tmp_path / "work", gyro_prior)
    truth = read_meta(folder)["quality"]["truth"]
    heading = heading_error_deg(folder, 84.0)
    if gyro_prior:
        assert abs(heading) < 2.0, heading
        assert truth["endpoint_drift_pct"] < 1.0, truth
        assert truth["forward_velocity_rmse"] < 0.03, truth
    else:  # the scene still makes the failure the prior is for (else this test proves nothing)
        assert abs(heading) > 10.0, heading
        assert truth["endpoint_drift_pct"] > 3.0, truth
