"""The ``ridge`` baseline on a generated dataset where the achieved velocity depends on the
terrain seen by the camera and the heightmap: it beats ``control``, reads no future
observation, round-trips through its folder and works without any observation."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from forestdata.models.config import CONDITIONS
from forestdata.models.data import episode_window
from forestdata.models.evaluate import evaluate_predictor
from forestdata.models.metrics import pose_errors
from forestdata.models.ridge import RidgeModel, rates, targets, training_starts
from forestdata.models.synthetic import write_traction_dataset
from forestdata.models.zoo import baseline

from forestdata.errors import InputError
from forestdata.loader import load_episodes

torch.set_num_threads(1)
FITTED = {k: CONDITIONS[k] for k in ("all", "vision", "proprioception")}


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    root = write_traction_dataset(
        tmp_path_factory.mktemp("traction") / "data",
        episodes=4,
        frames=250,
        image_size=32,
        heightmap_cells=16,
    )
    ds = load_episodes(root)
    model = RidgeModel.fit(
        ds, ds.select(trajectories=["toy-0", "toy-1", "toy-2"]), conditions=FITTED
    )
    held = ds.select(trajectories=["toy-3"])
    return ds, model, held, episode_window(ds, held[0])


def test_ridge_beats_control_with_all_modalities_and_with_vision(fitted):
    ds, model, held, _ = fitted
    assert model.modalities == CONDITIONS["all"]
    conds = {k: CONDITIONS[k] for k in ("all", "vision")}
    ours = evaluate_predictor(model, ds, held, conds)
    ctrl = evaluate_predictor(baseline("control"), ds, held, {"all": CONDITIONS["all"]})
    for h in ("1s", "3s"):
        reference = ctrl["all"][h]["median"]
        for c in conds:
            assert ours[c][h]["n"] == ctrl["all"][h]["n"] > 100
            assert ours[c][h]["median"] < 0.8 * reference, (c, h, ours[c][h]["median"], reference)


def _perturb(window: dict, t: int, horizon: int, seed: int = 0) -> dict:
    """A copy with every observation after frame ``t`` and every action from ``t+H`` replaced."""
    g = torch.Generator().manual_seed(seed)
    w = {k: v.clone() if torch.is_tensor(v) else v for k, v in window.items()}
    for k in ("linear_velocity", "angular_velocity", "accelerometer", "lidar", "camera"):
        w[k][t + 1 :] = torch.rand(w[k][t + 1 :].shape, generator=g) * 3
    w["lidar_mask"][t + 1 :] = torch.rand(w["lidar_mask"][t + 1 :].shape, generator=g) > 0.5
    w["available"][t + 1 :] = torch.rand(w["available"][t + 1 :].shape, generator=g) > 0.5
    w["action"][t + horizon :] = torch.rand(w["action"][t + horizon :].shape, generator=g) * 2
    return w


def test_no_future_leak_and_the_horizon_actions_are_read(fitted):
    _, model, _, window = fitted
    t, h = np.array([60]), 10
    for cond in (CONDITIONS["all"], CONDITIONS["vision"], CONDITIONS["proprioception"]):
        lin, rot = model.predict_episode(window, cond, t, h)
        lin2, rot2 = model.predict_episode(_perturb(window, 60, h), cond, t, h)
        torch.testing.assert_close(lin2, lin, rtol=0, atol=1e-6)
        torch.testing.assert_close(rot2, rot, rtol=0, atol=1e-6)
        w = _perturb(window, 60, h)
        w["action"][60 + h - 1] += torch.tensor([0.5, 0.3])  # the last action of the horizon
        lin3, rot3 = model.predict_episode(w, cond, t, h)
        assert (lin3 - lin).abs().max() > 1e-3 and (rot3 - rot).abs().max() > 1e-4
    # the observations at t are read: the camera under vision, the velocity under proprioception
    for cname, key in (("vision", "camera"), ("proprioception", "linear_velocity")):
        cond = CONDITIONS[cname]
        w = {k: v.clone() if torch.is_tensor(v) else v for k, v in window.items()}
        w[key][60] = 1.0 - w[key][60]
        lin, _ = model.predict_episode(window, cond, t, h)
        lin4, _ = model.predict_episode(w, cond, t, h)
        assert (lin4 - lin).abs().max() > 1e-3, key
    # one start at a time = all starts at once (the features are vectorised over starts)
    starts = np.arange(0, 200, 7)
    lin, rot = model.predict_episode(window, CONDITIONS["all"], starts, 30)
    lin1, rot1 = model.predict_episode(window, CONDITIONS["all"], starts[5:6], 30)
    torch.testing.assert_close(lin1[0], lin[5])
    torch.testing.assert_close(rot1[0], rot[5])
    torch.testing.assert_close(rot.norm(dim=-1), torch.ones(len(starts), 30))


def test_save_load_round_trip(fitted, tmp_path):
    _, model, _, window = fitted
    path = model.save(tmp_path / "ridge-model")
    assert path == tmp_path / "ridge-model" / "ridge.npz" and path.is_file()
    assert (tmp_path / "ridge-model" / "ridge.json").is_file()
    assert not list((tmp_path / "ridge-model").glob("*.tmp"))
    loaded = RidgeModel.load(tmp_path / "ridge-model")
    assert loaded.modalities == model.modalities and loaded.horizons == (10, 30)
    starts = np.arange(10, 200, 5)
    for cond in (*FITTED.values(), ()):
        for h in (10, 30):
            a = model.predict_episode(window, cond, starts, h)
            b = loaded.predict_episode(window, cond, starts, h)
            assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    missing = tmp_path / "nowhere"
    with pytest.raises(FileNotFoundError, match=re.escape(str(missing))):
        RidgeModel.load(missing)
    with pytest.raises(ValueError, match="horizon 20"):
        model.predict_episode(window, CONDITIONS["all"], starts, 20)


def test_commands_only_works_and_the_observations_help(fitted):
    _, model, _, window = fitted
    none = {h: pose_errors(model, window, (), h)["pose_error"] for h in (10, 30)}
    full = {h: pose_errors(model, window, CONDITIONS["all"], h)["pose_error"] for h in (10, 30)}
    vision = pose_errors(model, window, CONDITIONS["vision"], 10)["pose_error"]
    for h in (10, 30):
        assert len(none[h]) > 100 and np.isfinite(none[h]).all()
        assert np.abs(none[h] - full[h]).max() > 1e-3
    # seeing the terrain (camera) beats guessing it from the commands alone
    assert np.median(vision) < 0.8 * np.median(none[10])
    assert np.median(full[10]) < 0.8 * np.median(none[10])


def test_sampled_gaussian_reproduces_the_training_residual_spread(fitted, tmp_path):
    """``residual_cov`` is the covariance of the fit's residuals on its training episodes, and
    ``sample_episode`` draws its velocities with that spread around ``predict_episode``."""
    ds, model, _, _ = fitted
    cond, h = CONDITIONS["all"], 10
    errors = []
    for e in ds.select(trajectories=["toy-0", "toy-1", "toy-2"]):
        window = episode_window(ds, e)
        starts = training_starts(len(window["action"]), h)
        y, ok = targets(window, starts, h)
        errors.append((model.residual(window, cond, starts, h) - y)[ok])
    errors = np.concatenate(errors)
    fit, _ = model._fit(cond, h)
    np.testing.assert_allclose(fit["residual_cov"], errors.T @ errors / len(errors), atol=1e-9)
    window = episode_window(ds, 0)
    starts = np.arange(10, 200, 2)
    lin, rot = model.sample_episode(window, cond, starts, h, samples=200, seed=0)
    assert lin.shape == (200, len(starts), h, 3) and rot.shape == (200, len(starts), h, 4)
    mean_lin, mean_rot = model.predict_episode(window, cond, starts, h)
    dev = np.stack(
        [
            (lin[..., 0] - mean_lin[..., 0]).numpy(),
            (lin[..., 1] - mean_lin[..., 1]).numpy(),
            rates(rot.double().numpy())[..., 2] - rates(mean_rot.double().numpy())[..., 2],
        ],
        -1,
    ).reshape(-1, 3 * h)  # the layout of ``targets``
    spread = np.sqrt(np.diag(fit["residual_cov"]))  # v_y is 0 in the toy: atol
    np.testing.assert_allclose(dev.std(0), spread, rtol=0.05, atol=1e-6)
    again = model.sample_episode(window, cond, starts, h, samples=200, seed=0)
    assert torch.equal(again[0], lin)
    # a folder written before ridge stored the covariance: a clear error
    model.save(tmp_path / "old")
    old = RidgeModel.load(tmp_path / "old")
    for f in old.fits.values():
        del f["residual_cov"]
    with pytest.raises(InputError, match="retrain"):
        old.sample_episode(window, cond, starts, h, samples=4)
