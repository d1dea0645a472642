"""Long experiment (``make test-slow``): label accuracy on a full-resolution simulated minute.

The targets of the conversion issue, checked against the simulator's ground truth: forward
velocity RMSE <= 0.03 m/s, yaw-rate RMSE <= 0.02 rad/s, end-point drift <= 1 % of the distance.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from forestdata.loader import load_episodes

BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_labels_meet_the_targets_on_a_full_resolution_minute(tmp_path):
    from forestdata.conversion.convert import convert

    bags = tmp_path / "bags"
    subprocess.run(
        [BIN / "forestdata", "simulate", str(bags), "--site", "maple-grove",
         "--trajectories", "1", "--minutes", "1", "--seed", "5"],
        check=True,
    )  # fmt: skip
    root = convert(bags, tmp_path / "dataset", profile="simulator", jobs=1)
    truth = load_episodes(root).episodes[0]["quality"]["truth"]
    assert truth["forward_velocity_rmse"] <= 0.03, truth
    assert truth["yaw_rate_rmse"] <= 0.02, truth
    assert truth["endpoint_drift_pct"] <= 1.0, truth
