"""The ``gbm`` and ``gbm-truth`` zoo entries (the ceiling probes, ``models/gbm.py``) on the
generated traction data: gbm beats ``control``, reads no future observation and round-trips
through its folder; the oracle reads the truth through the evaluator and refuses a dataset
without it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from forestdata.models.config import CONDITIONS
from forestdata.models.data import episode_window
from forestdata.models.evaluate import evaluate_predictor, get_predictor
from forestdata.models.gbm import GBMModel
from forestdata.models.synthetic import write_traction_dataset
from forestdata.models.zoo import baseline

from forestdata.errors import InputError
from forestdata.loader import load_episodes

torch.set_num_threads(1)
SMALL = {"components": 2, "max_iter": 30}  # fewer, shorter tree ensembles: a fast test
ALL = {"all": CONDITIONS["all"]}


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = write_traction_dataset(
        tmp_path_factory.mktemp("traction") / "data",
        episodes=4,
        frames=250,
        image_size=32,
        heightmap_cells=16,
        with_truth=True,
    )
    ds = load_episodes(root)
    train = ds.select(trajectories=["toy-0", "toy-1", "toy-2"])
    held = ds.select(trajectories=["toy-3"])
    control = evaluate_predictor(baseline("control"), ds, held, ALL)["all"]
    return ds, train, held, control


@pytest.fixture(scope="module")
def fitted(toy):
    ds, train, _, _ = toy
    return GBMModel.fit(ds, train, **SMALL)


def test_gbm_beats_control_and_reads_no_future_observation(toy, fitted):
    ds, _, held, control = toy
    ours = evaluate_predictor(fitted, ds, held, CONDITIONS)
    assert list(ours) == ["all"]  # one fit with every modality: no ablation
    for h in ("1s", "3s"):
        assert ours["all"][h]["n"] == control[h]["n"] > 100
        assert ours["all"][h]["median"] < 0.8 * control[h]["median"], h
    window = episode_window(ds, held[0])
    t, horizon = np.array([60]), 10
    lin, rot = fitted.predict_episode(window, CONDITIONS["all"], t, horizon)
    changed = {k: v.clone() if torch.is_tensor(v) else v for k, v in window.items()}
    for k in ("linear_velocity", "camera", "lidar"):
        changed[k][61:] = 1.0 - changed[k][61:]
    changed["action"][60 + horizon :] += 0.5
    lin2, rot2 = fitted.predict_episode(changed, CONDITIONS["all"], t, horizon)
    torch.testing.assert_close(lin2, lin, rtol=0, atol=1e-6)
    torch.testing.assert_close(rot2, rot, rtol=0, atol=1e-6)
    with pytest.raises(InputError, match="every present modality"):
        fitted.predict_episode(window, CONDITIONS["vision"], t, horizon)


def test_save_load_round_trip(toy, fitted, tmp_path):
    ds, _, held, _ = toy
    fitted.save(tmp_path / "gbm")
    loaded = get_predictor("gbm", tmp_path / "gbm")  # the evaluator's way in
    assert isinstance(loaded, GBMModel) and loaded.base is not None
    assert loaded.name == "gbm" and loaded.horizons == (10, 30)
    window = episode_window(ds, held[0])
    starts = np.arange(10, 200, 5)
    for h in (10, 30):
        a = fitted.predict_episode(window, CONDITIONS["all"], starts, h)
        b = loaded.predict_episode(window, CONDITIONS["all"], starts, h)
        assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


def test_gbm_truth_reads_the_truth_and_refuses_a_dataset_without_it(toy, tmp_path):
    ds, train, held, control = toy
    oracle = GBMModel.fit(ds, train, truth=True, **SMALL)
    assert oracle.name == "gbm-truth" and oracle.meta["classes"] == 2
    ours = evaluate_predictor(oracle, ds, held, ALL)  # the truth through window_extras
    assert ours["all"]["3s"]["median"] < 0.8 * control["3s"]["median"]
    with pytest.raises(InputError, match="no truth"):
        oracle.predict_episode(episode_window(ds, held[0]), CONDITIONS["all"], [20], 10)
    plain = write_traction_dataset(
        tmp_path / "plain", episodes=2, frames=60, image_size=16, heightmap_cells=8
    )
    with pytest.raises(InputError, match="oracle that reads the simulator's truth"):
        GBMModel.fit(load_episodes(plain), [0], truth=True, **SMALL)
