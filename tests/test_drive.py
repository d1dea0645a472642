"""``forestdata drive``: the closed loop in the simulator (stepper -> online front end -> zoo
model -> MPPI) reaches the goal of a short straight path, with the kinematic model and with a
model learned from the first drive's own bag; its bag converts; bad input is one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from forestdata.drive import drive
from forestdata.errors import InputError
from forestdata.planning import PlannerSettings

SITE = "terrain-transitions"
FAST = PlannerSettings(candidates=256)


def _straight_path(tmp: Path, seed: int, length: float) -> Path:
    from forestdata.simulator.stepper import SteppedSimulation

    x, y, yaw = SteppedSimulation(SITE, seed=seed, duration=1.0).start
    f = tmp / "path.csv"
    f.write_text(f"{x}, {y}\n{x + length * np.cos(yaw)}, {y + length * np.sin(yaw)}\n")
    return f


@pytest.fixture(scope="module")
def control_drive(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("drive")
    path = _straight_path(tmp, seed=0, length=4.0)
    out = tmp / "control"
    return drive("control", SITE, out, path_file=path, seconds=15, seed=0, settings=FAST), out


def test_the_kinematic_model_reaches_the_goal_and_the_run_is_written(control_drive):
    result, out = control_drive
    assert result.reached_goal and result.collisions == 0
    assert result.cross_track_p95_m < 0.3
    assert 3.0 < result.time_to_goal_s < 12.0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["reached_goal"] and metrics["latency_median_ms"] > 0
    assert (out / "drive.png").stat().st_size > 10_000
    assert list((out / "bag").glob("*.bag")) and (out / "bag" / "sites.yaml").is_file()


def test_a_model_learned_from_the_drive_reaches_the_goal(control_drive, tmp_path):
    """The drive's bag converts to a dataset; ridge fitted on it plans the next drive."""
    from forestdata.conversion.convert import convert
    from forestdata.models.train import train

    _, out = control_drive
    convert(out / "bag", tmp_path / "data", "simulator")
    train("ridge", tmp_path / "data", tmp_path / "ridge")
    path = _straight_path(tmp_path, seed=1, length=3.0)
    result = drive(
        tmp_path / "ridge",
        SITE,
        tmp_path / "ridge-drive",
        path_file=path,
        seconds=12,
        seed=1,
        settings=FAST,
    )
    assert result.reached_goal and result.collisions == 0
    assert result.cross_track_p95_m < 0.3


def test_bad_input_is_one_clear_error(tmp_path):
    off = tmp_path / "off.csv"
    off.write_text("10, 10\n500, 10\n")
    with pytest.raises(InputError, match="leaves the map at waypoint 1"):
        drive("control", SITE, tmp_path / "a", path_file=off, seconds=2)
    with pytest.raises(InputError, match="no such path file"):
        drive("control", SITE, tmp_path / "b", path_file=tmp_path / "none.csv", seconds=2)
    with pytest.raises(InputError, match="unknown site"):
        drive("control", "no-such-site", tmp_path / "c", seconds=2)
    with pytest.raises(Exception, match="unknown model"):
        drive("no-such-model", SITE, tmp_path / "d", seconds=2)
    with pytest.raises(InputError, match="not a trained model folder"):
        drive(tmp_path, SITE, tmp_path / "e", seconds=2)
    from forestdata.simulator.faults import Dropout, Window
    from forestdata.simulator.simulate import SimSettings

    blind = SimSettings(faults=[Dropout("lidar", (Window(0.0, 5.0),))])
    with pytest.raises(InputError, match="cannot start: no sensor frame within the first 1 s"):
        drive("control", SITE, tmp_path / "f", seconds=3, sim_settings=blind)
    assert not any((tmp_path / n).exists() for n in "abcdef")


def test_a_model_without_the_velocities_is_refused(tmp_path):
    """A planner integrates decoded velocities: a model that decodes none is one line."""
    import torch
    from forestdata.models.config import make_config
    from forestdata.models.data import Normalizer
    from forestdata.models.predictor import DynamicsModel
    from forestdata.models.rssm import MRSSM
    from forestdata.models.synthetic import write_traction_dataset

    from forestdata.loader import load_episodes

    write_traction_dataset(tmp_path / "data", episodes=1, frames=20, image_size=32)
    ds = load_episodes(tmp_path / "data")
    cfg = make_config("tiny", {"model.modalities": "accelerometer,lidar,camera"})
    torch.manual_seed(0)
    model = DynamicsModel(MRSSM(cfg.model), Normalizer(ds.stats([0])), cfg, "mrssm-newelbo")
    model.save_pretrained(tmp_path / "blind")
    (tmp_path / "blind" / "meta.json").write_text(json.dumps({"model": "mrssm-newelbo"}))
    with pytest.raises(InputError, match="does not decode both velocities"):
        drive(tmp_path / "blind", SITE, tmp_path / "out", seconds=2)
    assert not (tmp_path / "out").exists()


def test_the_command_line(forestdata_cli, control_drive, tmp_path):
    code, out, err = forestdata_cli(
        "drive", "--model", "control", "--out", tmp_path / "x", "--path", tmp_path / "none.csv"
    )
    assert code == 2 and "no such path file" in err and len(err.strip().splitlines()) == 1
    _, done = control_drive
    code, out, err = forestdata_cli("drive", "--model", "control", "--out", done)
    assert code == 2 and "already exists; pass --overwrite" in err
    code, out, err = forestdata_cli(
        "drive", "--model", "control", "--out", tmp_path / "short", "--seconds", "1.5",
        "--candidates", "128",
    )  # fmt: skip
    assert code == 0 and "goal not reached; cross-track median" in out
    assert (tmp_path / "short" / "metrics.json").is_file()
