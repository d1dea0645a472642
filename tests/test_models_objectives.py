"""The ELBO variants by construction on a tiny model: which posterior and prior enter each KL,
which modalities each reconstruction covers, what truly missing modalities touch."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from forestdata.models.config import MODALITY_NAMES, make_config
from forestdata.models.data import STAT_NAMES, ModelInputs, Normalizer, prepare_inputs
from forestdata.models.distributions import kl_gaussian
from forestdata.models.objectives import (
    compute_losses,
    elbo_terms,
    kl_term,
    openloop_nll,
    optimal_log_std,
    reconstruction_nll,
    sample_subsets,
)
from forestdata.models.rssm import MRSSM, Filtered

from forestdata.settings import SettingsError

torch.set_num_threads(1)
B, T = 3, 5
LIN, CAM = MODALITY_NAMES.index("linear_velocity"), MODALITY_NAMES.index("camera")


def _normalizer() -> Normalizer:
    sizes = {"action": 2, "angular_velocity": 4}
    return Normalizer(
        {
            n: {"mean": np.zeros(sizes.get(n, 3)), "std": np.ones(sizes.get(n, 3))}
            for n in STAT_NAMES
        }
    )


def _batch(seed: int = 0, available: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    quat = torch.nn.functional.normalize(
        torch.randn(B, T, 4, generator=g) * 0.1 + torch.tensor([1.0, 0, 0, 0]), dim=-1
    )
    return {
        "action": torch.randn(B, T, 2, generator=g),
        "linear_velocity": torch.randn(B, T, 3, generator=g),
        "angular_velocity": quat,
        "accelerometer": torch.randn(B, T, 3, generator=g),
        "lidar": torch.randn(B, T, 3, 16, 16, generator=g),
        "lidar_mask": torch.rand(B, T, 16, 16, generator=g) > 0.3,
        "camera": torch.rand(B, T, 3, 16, 16, generator=g),
        "available": torch.ones(B, T, 5, dtype=torch.bool) if available is None else available,
    }


def _model(objective: str, **settings) -> MRSSM:
    torch.manual_seed(0)
    cfg = make_config("tiny", {"model.objective": objective, **settings})
    return MRSSM(cfg.model)


def _inputs(model: MRSSM, batch: dict) -> object:
    return prepare_inputs(batch, _normalizer(), model.modalities, model.cfg.image_size)


def _grad_norm(loss: torch.Tensor, module: torch.nn.Module) -> float:
    grads = torch.autograd.grad(
        loss, list(module.parameters()), retain_graph=True, allow_unused=True
    )
    return sum(float(g.abs().sum()) for g in grads if g is not None)


def _camera_only() -> torch.Tensor:
    subset = torch.zeros(B, 5, dtype=torch.bool)
    subset[:, CAM] = True
    return subset


def test_terms_are_named_and_sum_to_the_loss():
    openloop = {"openloop_full_linear_velocity", "openloop_full_angular_velocity"}
    for objective, n_terms in (("elbo", 8), ("mvae", 16), ("newelbo", 16)):
        model = _model(objective)
        total, terms, metrics = compute_losses(model, _inputs(model, _batch()))
        assert len(terms) == n_terms
        assert {f"recon_full_{m}" for m in MODALITY_NAMES} | openloop <= set(terms)
        assert "kl_full" in terms and "kl_full_raw" in metrics
        torch.testing.assert_close(total, torch.stack(list(terms.values())).sum())
        if objective != "elbo":
            assert {f"recon_sub_{m}" for m in MODALITY_NAMES} | {"kl_sub"} <= set(terms)
            assert {k.replace("full", "sub") for k in openloop} <= set(terms)
        # the collapse diagnostics: per-dimension KL, stds, precision shares summing to one
        assert metrics["kl_per_dim"] * model.cfg.state_size == pytest.approx(
            float(metrics["kl_full_raw"]), rel=1e-5
        )
        shares = metrics["share_prior"] + sum(metrics[f"share_{m}"] for m in MODALITY_NAMES)
        assert float(shares) == pytest.approx(1.0, abs=1e-4)  # every modality present
    model = _model("elbo", **{"model.openloop_steps": 0})
    assert not any(
        k.startswith("openloop") for k in compute_losses(model, _inputs(model, _batch()))[1]
    )


def test_likelihoods_are_log_densities_summed_over_elements():
    """recon = lambda * mean over frames of [0.5 sum ((x - mu) / sigma)^2 + D log sigma], with
    the images summed over their pixels (PlaNet) and the learned per-modality sigma."""
    model = _model("elbo")
    with torch.no_grad():
        model.obs_log_std["linear_velocity"].fill_(math.log(0.5))
    inputs = _inputs(model, _batch())
    f = model.filter(inputs, sample=False)
    terms, _ = elbo_terms(model, f, inputs, inputs.available, None)
    preds = model.decode(f.beliefs, f.states)
    err = (preds["linear_velocity"] - inputs.targets["linear_velocity"]) / 0.5
    expected = (0.5 * err.pow(2).sum(-1) + 3 * math.log(0.5)).mean()
    torch.testing.assert_close(terms["recon_full_linear_velocity"], expected)
    cam = 0.5 * (preds["camera"] - inputs.targets["camera"]).pow(2).flatten(2).sum(-1).mean()
    torch.testing.assert_close(terms["recon_full_camera"], cam)
    model.cfg.recon_reduction = "mean"  # the old averaging, one image worth one vector
    terms, _ = elbo_terms(model, f, inputs, inputs.available, None)
    torch.testing.assert_close(terms["recon_full_camera"], cam / (3 * 16 * 16))
    assert model.quaternion_log_weight.item() == pytest.approx(model.cfg.kendall_init)


def test_optimal_obs_std_is_the_batch_rms_residual_of_the_scored_frames():
    """model.optimal_obs_std: sigma^2 = the mean squared residual over the scored frames and
    elements, so recon = lambda * mean over scored frames of [0.5 D + D log sigma] (each
    frame's own residual over sigma); an absent frame does not change sigma; sigma is not a
    trained parameter, and the reconstruction's is kept for the predictor."""
    model = _model("elbo", **{"model.optimal_obs_std": True, "model.openloop_steps": 0})
    batch = _batch()
    batch["available"][0, :5, LIN] = False
    inputs = _inputs(model, batch)
    f = model.filter(inputs, sample=False)
    terms, _ = elbo_terms(model, f, inputs, inputs.available, None)
    preds = model.decode(f.beliefs, f.states)
    err = (preds["linear_velocity"] - inputs.targets["linear_velocity"]).pow(2)  # (B, T, 3)
    scored = inputs.available[..., LIN]
    sigma2 = err[scored].mean()
    frame = 0.5 * err.sum(-1) / sigma2 + 1.5 * sigma2.log()  # D log sigma = 1.5 log sigma^2
    expected = (frame * scored).sum() / scored.numel()  # frames averaged, absent ones zero
    torch.testing.assert_close(terms["recon_full_linear_velocity"], expected)
    stored = model.obs_log_std["linear_velocity"]
    torch.testing.assert_close(stored.detach(), 0.5 * sigma2.detach().log())
    assert not stored.requires_grad
    terms["recon_full_linear_velocity"].backward()
    assert stored.grad is None
    # the floor: a perfect fit gives sigma = obs_min_std, not zero
    tiny = optimal_log_std(torch.zeros(2, 3, 4), torch.ones(2, 3, dtype=torch.bool), 0.05)
    assert float(tiny) == pytest.approx(math.log(0.05))
    with pytest.raises(SettingsError, match="learn_obs_std"):
        make_config("tiny", {"model.optimal_obs_std": True, "model.learn_obs_std": False})


def test_gaussian_rotation_likelihood_scores_the_unit_quaternion_in_rms_std_units():
    """model.rotation_likelihood gaussian: recon = lambda * mean over frames of
    [0.5 |(q_hat / |q_hat| - q) / (c sigma)|^2 + 4 log sigma] (q_hat on the dataset's
    hemisphere, w >= 0), c the RMS of the quaternion stds; Kendall's weight is then unused."""
    model = _model("elbo", **{"model.rotation_likelihood": "gaussian"})
    with torch.no_grad():
        model.set_quaternion_statistics(torch.zeros(4), torch.tensor([0.001, 0.01, 0.01, 0.02]))
        model.obs_log_std["angular_velocity"].fill_(math.log(0.5))
    inputs = _inputs(model, _batch())
    f = model.filter(inputs, sample=False)
    terms, _ = elbo_terms(model, f, inputs, inputs.available, None)
    q = model.decode(f.beliefs, f.states)["angular_velocity"]
    q_hat = q / q.norm(dim=-1, keepdim=True) * q[..., :1].sign()
    c = math.sqrt((0.001**2 + 0.01**2 + 0.01**2 + 0.02**2) / 4)
    err = (q_hat - inputs.targets["angular_velocity"]) / (c * 0.5)
    expected = (0.5 * err.pow(2).sum(-1) + 4 * math.log(0.5)).mean()
    torch.testing.assert_close(terms["recon_full_angular_velocity"], expected)
    terms["recon_full_angular_velocity"].backward()
    assert model.quaternion_log_weight.grad is None


def test_openloop_term_scores_the_prior_rolled_from_each_posterior():
    """K = 2, stride 1: start t predicts frames t+1, t+2 with a_t, a_{t+1} from (h_t, s_t);
    pairs past the window and unavailable targets are not scored."""
    model = _model("elbo", **{"model.openloop_steps": 2, "model.openloop_stride": 1})
    batch = _batch()
    batch["available"][0, 3, LIN] = False
    inputs = _inputs(model, batch)
    f = model.filter(inputs, sample=False)
    nll_sum, count = 0.0, 0
    sigma = model.obs_log_std["linear_velocity"].exp()
    for t in range(T - 1):
        h, s = model.imagine(f.beliefs[:, t], f.states[:, t], inputs.action[:, t : t + 2])
        pred = model.decode(h, s, ("linear_velocity",))["linear_velocity"]
        for k in range(2):
            if t + k + 1 >= T:
                continue
            err = (pred[:, k] - inputs.targets["linear_velocity"][:, t + k + 1]) / sigma
            nll = 0.5 * err.pow(2).sum(-1) + 3 * torch.log(sigma)
            ok = inputs.available[:, t + k + 1, LIN].float()
            nll_sum = nll_sum + (nll * ok).sum()
            count += int(ok.sum())
    terms, _ = elbo_terms(model, f, inputs, inputs.available, None)
    torch.testing.assert_close(terms["openloop_full_linear_velocity"], nll_sum / count)


def test_row_blocks_scored_together_equal_each_block_alone():
    """The two filters of mvae/newelbo are decoded and rolled out in one pass (row blocks):
    each block's terms equal those of the block scored on its own, with its own mask."""
    model = _model("mvae", **{"model.openloop_stride": 1})
    batch = _batch()
    batch["available"][1, 2:, LIN] = False
    inputs = _inputs(model, batch)
    full = inputs.available
    subset = torch.tensor([[1, 1, 1, 0, 0], [1, 0, 0, 1, 1], [0, 1, 0, 0, 1]], dtype=torch.bool)
    sub = full & subset[:, None]  # a different non-empty subset per sequence
    both = ModelInputs(
        obs={},
        targets={},
        weights={},
        available=torch.cat([full, sub]),
        action=torch.cat([inputs.action] * 2),
    )  # the two filters' rows, as compute_losses stacks them
    f = model.filter(
        both, both.available, {m: torch.cat([e] * 2) for m, e in model.embed(inputs.obs).items()}
    )
    rows = (slice(0, B), slice(B, 2 * B))
    for score in (reconstruction_nll, openloop_nll):
        together = score(model, f, inputs, [full, sub])
        for block, (r, mask) in enumerate(zip(rows, (full, sub), strict=True)):
            alone = score(
                model,
                Filtered(*(getattr(f, k)[r] for k in Filtered.__dataclass_fields__)),
                inputs,
                [mask],
            )[0]
            assert together[block].keys() == alone.keys() and alone
            for m in alone:
                torch.testing.assert_close(together[block][m], alone[m])
        assert together[0]["linear_velocity"] != together[1]["linear_velocity"]


def test_newelbo_kl_uses_full_posterior_and_subsampled_prior():
    """Hand-made filtered rows: KL_sub must be KL(q_full || p_sub) for the new ELBO and
    KL(q_sub || p_sub) for the MVAE ELBO."""
    g = torch.Generator().manual_seed(3)
    s = 8

    def gauss():
        return torch.randn(2 * B, T, s, generator=g), torch.rand(2 * B, T, s, generator=g) + 0.2

    pm, ps = gauss()
    qm, qs = gauss()
    f = Filtered(
        torch.randn(2 * B, T, 32, generator=g),
        torch.randn(2 * B, T, s, generator=g),
        pm,
        ps,
        qm,
        qs,
    )
    full = torch.ones(B, T, 5, dtype=torch.bool)
    sub = full & _camera_only()[:, None]
    for objective, q_rows in (("newelbo", slice(0, B)), ("mvae", slice(B, 2 * B))):
        model = _model(objective, **{"model.kl_mode": "free_nats", "model.free_nats": 0.0})
        terms, _ = elbo_terms(model, f, _inputs(model, _batch()), full, sub)
        expected = kl_gaussian(qm[q_rows], qs[q_rows], pm[B:], ps[B:]).mean()
        torch.testing.assert_close(terms["kl_sub"], expected)
        torch.testing.assert_close(
            terms["kl_full"], kl_gaussian(qm[:B], qs[:B], pm[:B], ps[:B]).mean()
        )


def test_newelbo_reconstructs_all_present_modalities_from_the_subsampled_state():
    batch = _batch()
    for objective in ("mvae", "newelbo"):
        model = _model(objective)
        inputs = _inputs(model, batch)
        total, terms, _ = compute_losses(model, inputs, subset=_camera_only())
        lin_expert = model.experts["linear_velocity"]
        cam_expert = model.experts["camera"]
        if objective == "mvae":
            # only the sub-sampled modalities are reconstructed, with the subset's own posterior
            assert terms["recon_sub_linear_velocity"].item() == 0.0
            assert terms["recon_sub_camera"].item() > 0.0
            assert _grad_norm(terms["kl_sub"], lin_expert) == 0.0
        else:
            # every present modality is reconstructed from the camera-only state ...
            assert terms["recon_sub_linear_velocity"].item() > 0.0
            # ... which trains the camera expert to predict velocities
            assert _grad_norm(terms["recon_sub_linear_velocity"], cam_expert) > 0.0
            # the state came from the camera alone: the velocity expert is not in it
            assert _grad_norm(terms["recon_sub_linear_velocity"], lin_expert) == 0.0
            # the KL term's posterior is the full set's: the velocity expert is in it
            assert _grad_norm(terms["kl_sub"], lin_expert) > 0.0


def test_newelbo_sub_kl_can_hold_the_full_posterior_fixed():
    """``sub_kl_posterior_grad=False``: the same KL value, but its gradient reaches only the
    sub-sampled chain (the camera expert here), not the full-set posterior's other experts."""
    batch = _batch()
    values = {}
    for grad in (True, False):
        model = _model("newelbo", **{"model.sub_kl_posterior_grad": grad})
        _, terms, _ = compute_losses(model, _inputs(model, batch), subset=_camera_only())
        values[grad] = terms["kl_sub"].item()
        lin = _grad_norm(terms["kl_sub"], model.experts["linear_velocity"])
        assert (lin > 0.0) == grad
        assert _grad_norm(terms["kl_sub"], model.experts["camera"]) > 0.0
    assert values[True] == pytest.approx(values[False])


def test_truly_missing_modalities_are_neither_encoded_nor_reconstructed():
    available = torch.ones(B, T, 5, dtype=torch.bool)
    available[:, :, LIN] = False
    a, b = _batch(0, available), _batch(0, available)
    b["linear_velocity"] = b["linear_velocity"] * 100 + 7  # what a missing field holds is unread
    for objective in ("elbo", "mvae", "newelbo"):
        model = _model(objective)
        torch.manual_seed(1)
        _, terms_a, _ = compute_losses(model, _inputs(model, a))
        torch.manual_seed(1)
        _, terms_b, _ = compute_losses(model, _inputs(model, b))
        for k in terms_a:
            torch.testing.assert_close(terms_a[k], terms_b[k])
        assert terms_a["recon_full_linear_velocity"].item() == 0.0
    subsets = sample_subsets(available)
    assert not subsets[:, LIN].any() and subsets.any(1).all()


def test_subsets_are_nonempty_and_cover_all_subsets():
    available = torch.ones(4000, 2, 3, dtype=torch.bool)
    g = torch.Generator().manual_seed(0)
    subsets = sample_subsets(available, g)
    assert subsets.any(1).all()
    codes = (subsets.long() * torch.tensor([1, 2, 4])).sum(1)
    counts = torch.bincount(codes, minlength=8)
    assert counts[0] == 0
    assert (counts[1:] > 4000 / 7 * 0.8).all()  # uniform over the 7 non-empty subsets


def test_free_nats_and_balance():
    q_mean, q_std = torch.zeros(2, 3, 4), torch.ones(2, 3, 4)
    p_mean, p_std = torch.full((2, 3, 4), 0.5), torch.ones(2, 3, 4)  # KL = 4 * 0.125 = 0.5
    cfg = make_config("tiny", {"model.kl_mode": "free_nats", "model.free_nats": 3.0}).model
    loss, raw = kl_term(cfg, q_mean, q_std, p_mean, p_std)
    assert raw.item() == pytest.approx(0.5) and loss.item() == pytest.approx(3.0)
    cfg.kl_mode, cfg.free_nats = "balance", 0.0
    p_mean.requires_grad_(True)
    loss, _ = kl_term(cfg, q_mean.requires_grad_(True), q_std, p_mean, p_std)
    assert loss.item() == pytest.approx(0.5)
    gp, gq = torch.autograd.grad(loss, [p_mean, q_mean])
    # d KL / d mean_p = (mean_p - mean_q) / std^2 per element, split alpha : 1 - alpha
    n = 2 * 3
    torch.testing.assert_close(gp, torch.full_like(gp, 0.8 * 0.5 / n))
    torch.testing.assert_close(gq, torch.full_like(gq, -0.2 * 0.5 / n))


def test_experts_reading_the_belief_fuse_as_a_product_with_the_prior():
    """``model.expert_belief``: each expert is ``q_i(s_t | h_t, o^i_t)``; the posterior is still
    the precision-weighted product of the prior and the present experts, a missing modality is
    never read, and the objective trains the experts through ``h_t``."""
    available = torch.ones(B, T, 5, dtype=torch.bool)
    available[:, 2:, LIN] = False
    batch = _batch(0, available)
    model = _model("newelbo", **{"model.expert_belief": True})
    inputs = _inputs(model, batch)
    f = model.filter(inputs, sample=False)
    e_mean, e_std = model.expert_params(model.embed(inputs.obs), f.beliefs)  # (M, B, T, S)
    prec = e_std.pow(-2) * available.permute(2, 0, 1).unsqueeze(-1)
    p_prec = f.prior_std.pow(-2)
    expected = (p_prec * f.prior_mean + (prec * e_mean).sum(0)) / (p_prec + prec.sum(0))
    torch.testing.assert_close(f.post_mean, expected)
    torch.testing.assert_close(f.post_std, (p_prec + prec.sum(0)).rsqrt())
    # the experts depend on h_t: another belief gives another expert
    other, _ = model.expert_params(model.embed(inputs.obs), f.beliefs + 1.0)
    assert not torch.allclose(other, e_mean)
    with pytest.raises(ValueError, match="expert_belief"):
        model.expert_params(model.embed(inputs.obs))
    # what a missing field holds is unread
    changed = dict(batch)
    changed["linear_velocity"] = batch["linear_velocity"].clone()
    changed["linear_velocity"][:, 2:] = 1e3
    g = model.filter(_inputs(model, changed), sample=False)
    torch.testing.assert_close(g.post_mean, f.post_mean)
    total, _, _ = compute_losses(model, inputs)
    assert _grad_norm(total, model.experts["linear_velocity"]) > 0


def test_experts_reading_the_belief_filter_in_pieces_as_at_once():
    model = _model("newelbo", **{"model.expert_belief": True})
    inputs = _inputs(model, _batch(3))
    whole = model.filter(inputs, sample=False)
    first = ModelInputs(
        obs={m: x[:, :2] for m, x in inputs.obs.items()},
        targets={},
        weights={},
        available=inputs.available[:, :2],
        action=inputs.action[:, :2],
    )
    rest = ModelInputs(
        obs={m: x[:, 2:] for m, x in inputs.obs.items()},
        targets={},
        weights={},
        available=inputs.available[:, 2:],
        action=inputs.action[:, 2:],
    )
    a = model.filter(first, sample=False)
    start = (a.beliefs[:, -1], a.states[:, -1])
    b = model.filter(rest, sample=False, start=start, previous_action=inputs.action[:, 1])
    torch.testing.assert_close(torch.cat([a.post_mean, b.post_mean], 1), whole.post_mean)


def test_command_residual_decoders_add_the_commands_kinematics():
    """``model.command_residual``: with a zero residual the velocity decoders give what
    ``control`` predicts, the command ``a_{t-1}`` in physical units as ``(a_lin, 0, 0)`` and a
    rotation by ``a_ang * dt`` about z; they need the actions."""
    from forestdata.models.distributions import control_velocities

    model = _model("newelbo", **{"model.command_residual": True})
    stats = {
        "action": {"mean": np.array([0.3, -0.1]), "std": np.array([0.5, 0.4])},
        "linear_velocity": {"mean": np.array([0.2, 0.0, 0.0]), "std": np.full(3, 0.25)},
        "angular_velocity": {"mean": np.array([1.0, 0, 0, 0]), "std": np.full(4, 0.01)},
    }
    model.set_statistics(stats)
    for m in ("linear_velocity", "angular_velocity"):
        last = model.decoders[m][-1]
        torch.nn.init.zeros_(last.weight)
        torch.nn.init.zeros_(last.bias)
    g = torch.Generator().manual_seed(0)
    h, s = torch.randn(B, T, 32, generator=g), torch.randn(B, T, 8, generator=g)
    actions = torch.randn(B, T, 2, generator=g)  # normalised
    out = model.decode(h, s, ("linear_velocity", "angular_velocity"), actions)
    raw = actions * torch.tensor([0.5, 0.4]) + torch.tensor([0.3, -0.1])
    lin, quat = control_velocities(raw)
    torch.testing.assert_close(out["linear_velocity"] * 0.25 + torch.tensor([0.2, 0, 0]), lin)
    torch.testing.assert_close(out["angular_velocity"], quat)
    with pytest.raises(ValueError, match="command_residual"):
        model.decode(h, s, ("linear_velocity",))
    # the rolled-out prediction adds the same kinematics step by step
    feat, dec = model.rollout(h[:, 0], s[:, 0], actions, None, ("linear_velocity",))
    torch.testing.assert_close(dec["linear_velocity"], out["linear_velocity"])
