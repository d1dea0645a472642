"""The zoo protocol: a new entry is one ``Predictor`` class and one ``ZooEntry`` line, and the
trainer, the LOO fold scheduler, the evaluator, the report and the CLI take it as they take
the shipped entries."""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

import numpy as np
import pytest
import torch
from forestdata.models import zoo
from forestdata.models.baselines import action_windows, control_velocities
from forestdata.models.config import CONDITIONS, MODALITY_NAMES
from forestdata.models.data import episode_window
from forestdata.models.evaluate import evaluate_predictor, get_predictor
from forestdata.models.fitted import FittedModel
from forestdata.models.folds import fold_model_folder, run_folds, training_cost
from forestdata.models.metrics import pose_errors
from forestdata.models.protocol import Predictor
from forestdata.models.report import collect
from forestdata.models.ridge import rates
from forestdata.models.synthetic import write_traction_dataset

from forestdata.cli import app
from forestdata.loader import load_episodes

torch.set_num_threads(1)
ALL = {"all": CONDITIONS["all"]}
HORIZONS = {"1s": 10}


class CommandScale(FittedModel):
    """A toy entry: the command scaled by two gains fitted by least squares on the training
    frames, ``v_x(t+1) = g_lin a_lin(t)`` and ``yaw_rate(t+1) = g_ang a_ang(t)`` (reads no
    observation: evaluated under ``all`` only)."""

    name = "command-scale"
    stem, fits_suffix = "command_scale", ".npz"

    @classmethod
    def fit(cls, ds, episodes: list[int], **settings) -> CommandScale:
        num, den = np.zeros(2), np.zeros(2)
        for e in episodes:
            w = episode_window(ds, e)
            act = w["action"].double().numpy()[:-1]
            ok = w["available"].bool().numpy()[1:]
            ok = ok[:, MODALITY_NAMES.index("linear_velocity")]
            achieved = np.stack(
                [
                    w["linear_velocity"].double().numpy()[1:, 0],
                    rates(w["angular_velocity"].double().numpy()[1:])[:, 2],
                ],
                1,
            )
            num += (act * achieved)[ok].sum(0)
            den += (act**2)[ok].sum(0)
        return cls({"gain": num / den}, {"episodes": len(episodes)})

    def predict_episode(self, window, condition, starts, horizon):
        gain = torch.as_tensor(self.fits["gain"], dtype=torch.float32)
        return control_velocities(action_windows(window["action"].float(), starts, horizon) * gain)

    def write_fits(self, fh: IO[bytes]) -> None:
        np.savez(fh, **self.fits)

    @classmethod
    def read_fits(cls, path: Path) -> dict:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}


@pytest.fixture
def registered(monkeypatch):
    """The toy registered as the zoo's ``command-scale`` entry (one line), for this test."""
    entry = zoo.ZooEntry("command-scale", "toy: the command times fitted gains", CommandScale)
    monkeypatch.setitem(zoo.ZOO, entry.name, entry)
    return entry


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("zoo") / "data"
    return write_traction_dataset(root, episodes=3, frames=150, image_size=16, heightmap_cells=8)


def test_a_registered_entry_is_trained_evaluated_per_fold_and_reported(
    registered, data_root, tmp_path
):
    out = tmp_path / "loo"
    ds = load_episodes(data_root)
    assert registered.learned and training_cost("command-scale") == 0
    (path,) = run_folds(
        ["control", "command-scale"], ds.root, out, [0], conditions=ALL, horizons=HORIZONS,
        stride=5, progress=False,
    )  # fmt: skip
    record = json.loads(path.read_text())
    held = record["trajectory"]
    assert held == "toy-0" and set(record["models"]) == {"control", "command-scale"}
    # fitted on the other trajectories only: the gains of a fit on toy-1, toy-2
    folder = fold_model_folder(out, 0, held, "command-scale")
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["train_trajectories"] == ["toy-1", "toy-2"] and meta["model"] == "command-scale"
    loaded = get_predictor("command-scale", folder)
    direct = CommandScale.fit(ds, ds.select(exclude_trajectories=[held]))
    np.testing.assert_allclose(loaded.fits["gain"], direct.fits["gain"])
    # ice slows the robot: both gains below 1, so the toy is not the control baseline
    assert np.all(loaded.fits["gain"] < 0.95)
    toy = record["models"]["command-scale"]["all"]["1s"]
    control = record["models"]["control"]["all"]["1s"]
    assert toy["n"] == control["n"] > 0 and toy["pose_error"] != control["pose_error"]
    # the fold file holds what the evaluator computes from the loaded model
    again = evaluate_predictor(loaded, ds, ds.select(trajectories=[held]), ALL, HORIZONS, 5)
    np.testing.assert_allclose(again["all"]["1s"]["pose_error"], toy["pose_error"])
    window = episode_window(ds, ds.select(trajectories=[held])[0])
    errors = pose_errors(loaded, window, CONDITIONS["all"], 10, 5)["pose_error"]
    np.testing.assert_allclose(errors, toy["pose_error"])
    # only under ``all``: it supports no ablation
    assert set(evaluate_predictor(loaded, ds, [0], CONDITIONS, HORIZONS, 5)) == {"all"}
    results = collect(out)
    assert results["models"]["command-scale"]["all"]["1s"]["pooled"]["n"] == toy["n"]
    assert "| command-scale | all |" in (out / "results.md").read_text()


def test_a_registered_entry_through_the_cli(registered, data_root, tmp_path):
    from typer.testing import CliRunner

    runner = CliRunner()
    folder = tmp_path / "model"
    res = runner.invoke(
        app,
        ["train", "--model", "command-scale", "--data", str(data_root), "--out", str(folder),
         "--exclude-trajectory", "toy-2", "--quiet"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert (folder / "command_scale.npz").is_file() and (folder / "meta.json").is_file()
    res = runner.invoke(
        app,
        ["eval", "--model", "command-scale", "--data", str(data_root), "--out",
         str(tmp_path / "eval"), "--checkpoint", str(folder), "--trajectory", "toy-2",
         "--horizon", "1s", "--stride", "5", "--quiet"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "eval" / "command-scale.json").read_text())["summary"]
    assert list(summary) == ["all"] and summary["all"]["1s"]["n"] > 0


def test_a_predictor_must_implement_the_protocol():
    class Incomplete(Predictor):  # no predict_episode, train_folder, load_folder
        name = "incomplete"

    with pytest.raises(TypeError, match="abstract"):
        Incomplete()
    assert not issubclass(type(zoo.baseline("control")), FittedModel)
    for entry in zoo.ZOO.values():
        assert issubclass(entry.model, Predictor), entry.name
