"""Zoo models online (``Predictor.online``): observing frames in pieces and rolling out
candidates gives what the evaluator's ``predict_episode`` gives at the same frame."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from forestdata.models.config import CONDITIONS, make_config
from forestdata.models.data import Normalizer, episode_window
from forestdata.models.predictor import DynamicsModel
from forestdata.models.ridge import RidgeModel
from forestdata.models.rssm import MRSSM
from forestdata.models.synthetic import write_traction_dataset
from forestdata.models.zoo import baseline

from forestdata.loader import load_episodes

torch.set_num_threads(1)
H = 10


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("online") / "data"
    write_traction_dataset(root, episodes=2, frames=60, image_size=32, heightmap_cells=16)
    return load_episodes(root)


def _piece(window: dict, a: int, b: int) -> dict:
    return {k: v[a:b] for k, v in window.items() if isinstance(v, torch.Tensor) and v.dim()}


def _candidates(window: dict, t: int, n: int = 5) -> torch.Tensor:
    """The window's own actions a_t..a_{t+H-1} first, then perturbed ones."""
    own = window["action"][t : t + H].float()
    return torch.stack([own] + [own + 0.2 * torch.randn_like(own) for _ in range(n - 1)])


def _check(predictor, window: dict, condition: tuple[str, ...], t: int) -> None:
    online = predictor.online(condition)
    for a, b in ((0, 7), (7, 8), (8, t + 1)):  # frames 0..t in three pieces
        online.observe(_piece(window, a, b))
    actions = _candidates(window, t)
    lin, rot = online.rollout(actions)
    assert lin.shape == (5, H, 3) and rot.shape == (5, H, 4)
    ref_lin, ref_rot = predictor.predict_episode(window, condition, np.array([t]), H)
    torch.testing.assert_close(lin[:1], ref_lin, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(rot[:1], ref_rot, atol=1e-5, rtol=1e-4)
    assert (lin[1:] - lin[:1]).abs().max() > 1e-4  # the candidates matter


@pytest.mark.parametrize("condition", ["all", "proprioception"])
def test_rssm_online_equals_filtering_the_episode(ds, condition):
    cfg = make_config("tiny", {"model.fusion": "poe", "model.objective": "newelbo"})
    torch.manual_seed(0)
    model = DynamicsModel(MRSSM(cfg.model), Normalizer(ds.stats([0, 1])), cfg, "mrssm")
    _check(model, episode_window(ds, 0), CONDITIONS[condition], t=30)


@pytest.mark.parametrize("condition", ["all", "vision"])
def test_ridge_online_equals_its_episode_prediction(ds, condition):
    model = RidgeModel.fit(ds, [0, 1], horizons=(H,))
    _check(model, episode_window(ds, 1), CONDITIONS[condition], t=25)


def test_control_online_is_the_commands(ds):
    _check(baseline("control"), episode_window(ds, 0), CONDITIONS["all"], t=20)


def test_an_rssm_that_has_observed_nothing_says_so(ds):
    cfg = make_config("tiny", {})
    model = DynamicsModel(MRSSM(cfg.model), Normalizer(ds.stats([0])), cfg, "mrssm")
    with pytest.raises(Exception, match="no frame observed yet"):
        model.online(CONDITIONS["all"]).rollout(torch.zeros(2, H, 2))
