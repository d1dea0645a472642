"""Sampled predictions and their calibration: ``DynamicsModel.predict(samples=K)`` (shapes,
seeds, the fast roll-out against ``MRSSM.imagine``, the collapse onto the mean roll-out when the
prior's spread goes to 0), the calibration measures on numbers with known answers, and
``eval --loo --samples`` writing them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from forestdata.models.calibration import energy_scores, region_levels, summarize_calibration
from forestdata.models.config import make_config
from forestdata.models.data import STAT_NAMES, Normalizer
from forestdata.models.predictor import DynamicsModel, LatentState
from forestdata.models.rssm import MRSSM
from forestdata.models.synthetic import write_traction_dataset

from forestdata.errors import InputError

torch.set_num_threads(1)
VELOCITIES = ("linear_velocity", "angular_velocity")


def _model(seed: int = 0, **overrides) -> DynamicsModel:
    """A ``tiny`` MRSSM with random weights and unit normalisation (the sampling math does not
    depend on training)."""
    cfg = make_config("tiny", overrides)
    sizes = {"action": 2, "angular_velocity": 4}
    norm = Normalizer(
        {
            n: {"mean": np.zeros(sizes.get(n, 3)), "std": np.ones(sizes.get(n, 3))}
            for n in STAT_NAMES
        }
    )
    torch.manual_seed(seed)
    return DynamicsModel(MRSSM(cfg.model), norm, cfg, "tiny", "cpu")


def _state_and_actions(model: DynamicsModel, n: int = 6, horizon: int = 12):
    g = torch.Generator().manual_seed(1)
    cfg = model.config.model
    state = LatentState(
        torch.randn(1, cfg.belief_size, generator=g).tanh(),
        torch.randn(1, cfg.state_size, generator=g),
    )
    return state, torch.rand(n, horizon, 2, generator=g) * torch.tensor([1.5, 1.0])


@pytest.mark.parametrize("decoder_action", [False, True])
def test_fast_rollout_matches_imagine_and_decode(decoder_action):
    model = _model(**{"model.decoder_action": decoder_action})
    state, actions = _state_and_actions(model)
    net = model.model
    a = model.normalizer.normalize("action", actions)
    h0, s0 = state.belief.expand(len(a), -1), state.state.expand(len(a), -1)
    with torch.no_grad():
        hs, ss = net.imagine(h0, s0, a)
        ref = net.decode(hs, ss, VELOCITIES, a)
        feat, dec = net.rollout(h0, s0, a, None, VELOCITIES)
        torch.testing.assert_close(feat, torch.cat([hs, ss], -1), atol=1e-5, rtol=1e-5)
        for m in VELOCITIES:
            torch.testing.assert_close(dec[m], ref[m], atol=1e-5, rtol=1e-5)
        # with noise: s = mean + std * noise at every step, as the reference transition draws
        noise = torch.randn(a.shape[1], len(a), net.cfg.state_size)
        feat, _ = net.rollout(h0, s0, a, noise)
        h, s = h0, s0
        for k in range(a.shape[1]):
            h, mean, std = net.transition(h, s, a[:, k])
            s = mean + std * noise[k]
            torch.testing.assert_close(feat[:, k], torch.cat([h, s], -1), atol=1e-5, rtol=1e-5)


def test_sample_shapes_seeds_and_poses():
    model = _model()
    state, actions = _state_and_actions(model, n=6, horizon=12)
    out = model.predict(state, actions, samples=5, seed=3)
    assert out["linear_velocity"].shape == (5, 6, 12, 3)
    assert out["angular_velocity"].shape == (5, 6, 12, 4)
    torch.testing.assert_close(out["angular_velocity"].norm(dim=-1), torch.ones(5, 6, 12))
    again = model.predict(state, actions, samples=5, seed=torch.Generator().manual_seed(3))
    assert torch.equal(out["linear_velocity"], again["linear_velocity"])
    other = model.predict(state, actions, samples=5, seed=4)
    assert not torch.allclose(out["linear_velocity"], other["linear_velocity"])
    assert not torch.allclose(out["linear_velocity"][0], out["linear_velocity"][1])
    images = model.predict(state, actions[:2], images=True, samples=3, seed=0)
    assert images["camera"].shape == (3, 2, 12, 3, 16, 16)
    pos, ori = model.predict_poses(state, actions, torch.zeros(3), torch.tensor([1.0, 0, 0, 0]),
                                   samples=5, seed=3)  # fmt: skip
    assert pos.shape == (5, 6, 12, 3) and ori.shape == (5, 6, 12, 4)
    mean_pos, _ = model.predict_poses(state, actions, torch.zeros(3), torch.tensor([1.0, 0, 0, 0]))
    assert mean_pos.shape == (6, 12, 3)
    noisy = model.predict(state, actions, samples=5, seed=3, observation_noise=True)
    assert not torch.allclose(noisy["linear_velocity"], out["linear_velocity"])
    assert torch.equal(noisy["angular_velocity"], out["angular_velocity"])
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="positive integer"):
            model.predict(state, actions, samples=bad)


def test_samples_tend_to_the_mean_rollout_as_the_prior_spread_goes_to_zero():
    """With the prior's std pushed to ~0 (its softplus input at -40, the floor ``min_std`` at
    1e-7), every sample is the mean roll-out; at the trained floor they spread."""
    model = _model()
    state, actions = _state_and_actions(model)
    mean = model.predict(state, actions)["linear_velocity"]
    spread = model.predict(state, actions, samples=16, seed=0)["linear_velocity"]
    assert (spread - mean).abs().max() > 1e-2
    last = model.model.prior_net[-1]
    s = model.config.model.state_size
    with torch.no_grad():
        last.weight[s:] = 0.0
        last.bias[s:] = -40.0
    model.model.cfg.min_std = 1e-7
    tight = model.predict(state, actions, samples=16, seed=0)["linear_velocity"]
    torch.testing.assert_close(tight, mean.expand_as(tight), atol=1e-5, rtol=0)


def test_coverage_of_calibrated_and_overconfident_samples():
    rng = np.random.default_rng(0)
    k, n = 8, 40000
    chol = np.array([[2.0, 0.0], [1.2, 0.5]])  # a correlated, anisotropic Gaussian
    centre = rng.normal(size=(n, 2)) * 5
    samples = centre[None] + rng.standard_normal((k, n, 2)) @ chol.T
    truth = centre + rng.standard_normal((n, 2)) @ chol.T
    u = region_levels(samples, truth)
    c = summarize_calibration(u, energy_scores(samples, truth))
    # Hotelling's region is exact for K Gaussian samples: binomial sd 0.0025 / 0.0015
    assert abs(c["coverage_50"] - 0.5) < 0.015 and abs(c["coverage_90"] - 0.9) < 0.01
    for nominal, empirical in c["reliability"]:
        assert abs(empirical - nominal) < 0.015
    # samples half as wide as the truth's spread cover far less
    narrow = centre[None] + 0.5 * (rng.standard_normal((k, n, 2)) @ chol.T)
    c = summarize_calibration(region_levels(narrow, truth), np.zeros(n))
    assert c["coverage_50"] < 0.25 and c["coverage_90"] < 0.65
    with pytest.raises(InputError, match="at least 3 samples"):
        region_levels(samples[:2], truth)


def test_energy_score_known_values():
    rng = np.random.default_rng(1)
    truth = rng.normal(size=(50, 2))
    point = np.repeat(rng.normal(size=(1, 50, 2)), 6, axis=0)  # a point mass: 6 equal samples
    np.testing.assert_allclose(
        energy_scores(point, truth), np.linalg.norm(point[0] - truth, axis=-1), atol=1e-12
    )
    # in one dimension the energy score is the CRPS; of N(0, 1) at y in closed form
    y = np.linspace(-2.0, 2.0, 9)
    x = rng.standard_normal((1500, len(y), 1))
    phi = np.exp(-(y**2) / 2) / math.sqrt(2 * math.pi)
    cdf = np.array([0.5 * (1 + math.erf(v / math.sqrt(2))) for v in y])
    crps = y * (2 * cdf - 1) + 2 * phi - 1 / math.sqrt(math.pi)
    es = energy_scores(x, y[:, None])
    assert np.abs(es - crps).mean() < 0.02, (es, crps)


def test_eval_loo_with_samples_writes_the_calibration(tmp_path, forestdata_cli):
    toy = write_traction_dataset(tmp_path / "data", episodes=3, frames=200, image_size=32,
                                 heightmap_cells=16)  # fmt: skip
    out = tmp_path / "loo"
    models = [a for m in ("control", "ridge", "mrssm-newelbo") for a in ("--model", m)]
    code, stdout, err = forestdata_cli(
        "eval", "--loo", *models, "--data", toy, "--out", out, "--preset", "tiny",
        "--steps", "2", "--condition", "all", "--stride", "20", "--samples", "8", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    results = json.loads((out / "results.json").read_text())
    for model in ("ridge", "mrssm-newelbo"):
        for h in ("1s", "3s"):
            c = results["models"][model]["all"][h]["calibration"]
            assert c["samples"] == 8 and c["n"] > 0 and len(c["per_fold"]) == 3
            assert 0 <= c["coverage_50"] <= c["coverage_90"] <= 1 and c["energy_score"] > 0
            assert [a for a, _ in c["reliability"]] == [round(0.1 * i, 1) for i in range(1, 10)]
    assert "calibration" not in results["models"]["control"]["all"]["3s"]
    assert "## Calibration" in (out / "results.md").read_text()
    assert (out / "reliability_3s.png").stat().st_size > 0
    fold = json.loads(next((out / "folds").glob("0-*.json")).read_text())
    assert fold["samples"] == 8
    r = fold["models"]["ridge"]["all"]["3s"]
    assert len(r["region_level"]) == len(r["pose_error"]) == len(r["energy_score"])
