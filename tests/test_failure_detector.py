"""The failure detector on a clean simulated bag: it keeps the good labels.

A 6 s clean bag (seed 11, every 4th firing column: the reference's first bag) has no failed
registration, so every label is within target; the rules of ``odometry.scan_failures`` before
the yaw-only gyro check flagged 4 of its 58 frames, none of them wrong
(``benchmarks/bench_failure_detector.py``, BENCHMARKS.md "Failure detector").
"""

import json

import numpy as np
from reference import simulate

from forestdata.schema import MODALITIES


def test_clean_bag_keeps_its_labels(tmp_path):
    from forestdata.conversion.bag import find_trajectories
    from forestdata.conversion.pipeline import Options, process_trajectory
    from forestdata.conversion.profile import load_profile

    bags = tmp_path / "bags"
    simulate(bags, "--seed", "11")
    (traj,) = find_trajectories(bags)
    profile = load_profile("simulator")
    folder = process_trajectory(
        traj, profile, tmp_path / "work", "sim", traj.name, Options(progress=False)
    )
    meta = json.loads((folder / "episode.json").read_text())
    available = np.load(folder / "observation.available.npy")
    labelled = available[1:, MODALITIES.index("velocity_linear")]  # frame 0 never is
    assert labelled.mean() >= 0.98, meta["quality"]["odometry_failures"]
    truth = meta["quality"]["truth"]
    assert truth["forward_velocity_rmse"] <= 0.03
    assert truth["yaw_rate_rmse"] <= 0.02
