"""Closed-form checks of the zoo's building blocks: product of experts, Gaussian KL,
quaternions, Kendall's loss, pose integration, configuration."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from forestdata.models.config import make_config, parse_overrides
from forestdata.models.distributions import (
    integrate_poses,
    kendall_quaternion_loss,
    kl_gaussian,
    product_of_experts,
    quaternion_multiply,
    quaternion_normalize,
    quaternion_rotate,
    yaw_quaternion,
)

torch.set_num_threads(1)


def _rot_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_product_of_two_gaussians_matches_closed_form():
    m1, s1, m2, s2 = 1.0, 2.0, -3.0, 0.5
    mean, std = product_of_experts(torch.tensor([[m1], [m2]]), torch.tensor([[s1], [s2]]))
    p1, p2 = 1 / s1**2, 1 / s2**2
    assert mean.item() == pytest.approx((p1 * m1 + p2 * m2) / (p1 + p2))
    assert std.item() == pytest.approx((p1 + p2) ** -0.5)


def test_absent_expert_changes_nothing():
    g = torch.Generator().manual_seed(0)
    means = torch.randn(3, 5, 4, generator=g)  # (E, B, D)
    stds = torch.rand(3, 5, 4, generator=g) + 0.1
    mask = torch.tensor([[True] * 5, [True, False, True, False, True], [True] * 5])
    mean, std = product_of_experts(means, stds, mask)
    for b in range(5):
        present = mask[:, b]
        ref_m, ref_s = product_of_experts(means[present, b], stds[present, b])
        torch.testing.assert_close(mean[b], ref_m)
        torch.testing.assert_close(std[b], ref_s)
    # an absent expert with a huge precision would dominate if it leaked in
    stds2 = stds.clone()
    stds2[1, 1] = 1e-4
    mean2, _ = product_of_experts(means, stds2, mask)
    torch.testing.assert_close(mean2[1], mean[1])


def test_kl_gaussian_closed_form_and_zero_for_equal():
    mq, sq, mp, sp = 0.3, 0.7, -1.2, 1.9
    ref = math.log(sp / sq) + (sq**2 + (mq - mp) ** 2) / (2 * sp**2) - 0.5
    kl = kl_gaussian(*(torch.tensor([[v, v]]) for v in (mq, sq, mp, sp)))
    assert kl.item() == pytest.approx(2 * ref, rel=1e-5)  # summed over the 2 dimensions
    m, s = torch.randn(4, 3), torch.rand(4, 3) + 0.2
    torch.testing.assert_close(kl_gaussian(m, s, m, s), torch.zeros(4))


def test_quaternion_composition_is_matrix_product():
    rng = np.random.default_rng(1)
    q, r = rng.normal(size=(2, 4))
    q, r = q / np.linalg.norm(q), r / np.linalg.norm(r)
    qr = quaternion_multiply(torch.tensor(q), torch.tensor(r)).numpy()
    np.testing.assert_allclose(_rot_matrix(qr), _rot_matrix(q) @ _rot_matrix(r), atol=1e-12)
    v = rng.normal(size=3)
    np.testing.assert_allclose(
        quaternion_rotate(torch.tensor(q), torch.tensor(v)).numpy(), _rot_matrix(q) @ v, atol=1e-12
    )
    # two yaw rotations compose to their sum
    a, b = torch.tensor(0.4, dtype=torch.float64), torch.tensor(-1.1, dtype=torch.float64)
    torch.testing.assert_close(
        quaternion_multiply(yaw_quaternion(a), yaw_quaternion(b)), yaw_quaternion(a + b)
    )
    # hemisphere convention
    assert quaternion_normalize(torch.tensor([-2.0, 0.0, 0.0, 0.0]))[0] == 1.0


def test_kendall_loss_closed_form():
    q_true = torch.tensor([1.0, 0.0, 0.0, 0.0])
    q_pred = torch.tensor([2.0, 0.0, 0.0, 2.0])  # normalised: (1, 0, 0, 1)/sqrt(2)
    s = torch.tensor(0.5)
    err_l1 = abs(1 - 1 / math.sqrt(2)) + 1 / math.sqrt(2)
    assert kendall_quaternion_loss(q_pred, q_true, s, norm=1).item() == pytest.approx(
        err_l1 * math.exp(-0.5) + 0.5
    )
    err_l2 = math.sqrt((1 - 1 / math.sqrt(2)) ** 2 + 0.5)
    assert kendall_quaternion_loss(q_pred, q_true, s, norm=2).item() == pytest.approx(
        err_l2 * math.exp(-0.5) + 0.5
    )
    # scale invariance of the prediction, zero error at the truth
    assert kendall_quaternion_loss(5 * q_true, q_true, torch.tensor(0.0)).item() == 0.0


def test_integrate_poses_circle():
    """Constant forward speed v and yaw rate w: positions follow the discrete arc."""
    v, w, dt, h = 1.0, 0.5, 0.1, 30
    lin = torch.tensor([[v, 0.0, 0.0]], dtype=torch.float64).expand(1, h, 3)
    rot = yaw_quaternion(torch.full((1, h), w * dt, dtype=torch.float64))
    p0 = torch.tensor([[1.0, 2.0, 0.0]], dtype=torch.float64)
    q0 = yaw_quaternion(torch.tensor([0.3], dtype=torch.float64))
    pos, ori = integrate_poses(p0, q0, lin, rot, dt)
    yaw, p = 0.3, np.array([1.0, 2.0, 0.0])
    for k in range(h):
        p = p + v * dt * np.array([math.cos(yaw), math.sin(yaw), 0.0])  # R_k v_{k+1} dt
        yaw += w * dt
        np.testing.assert_allclose(pos[0, k].numpy(), p, atol=1e-9)
    torch.testing.assert_close(ori[0, -1], yaw_quaternion(torch.tensor(yaw, dtype=torch.float64)))


def test_config_presets_and_overrides():
    cfg = make_config("paper")
    m, t = cfg.model, cfg.train
    assert (m.belief_size, m.state_size, m.hidden_size, m.image_size) == (200, 30, 200, 64)
    assert (t.batch_size, t.seq_len) == (50, 50)
    cfg = make_config(
        "tiny",
        {"model.objective": "mvae"},
        overrides=parse_overrides(["belief_size=40", "train.steps=7", "model.kl_mode=balance"]),
    )
    assert cfg.model.belief_size == 40 and cfg.train.steps == 7
    assert cfg.model.objective == "mvae" and cfg.model.kl_mode == "balance"
    with pytest.raises(KeyError, match="no such field"):
        make_config("tiny", overrides={"nonsense": 1})
    with pytest.raises(ValueError, match="concat"):
        make_config("tiny", {"model.fusion": "concat", "model.objective": "newelbo"})


def test_learning_rate_schedules():
    from forestdata.models.rssm_train import learning_rate

    cfg = make_config("tiny", overrides={"train.steps": 100, "train.lr": 1e-3})
    assert all(learning_rate(cfg.train, s) == 1e-3 for s in (0, 50, 99))
    cfg = make_config(
        "tiny",
        overrides={
            "train.steps": 100,
            "train.lr": 1e-3,
            "train.lr_schedule": "cosine",
            "train.warmup_steps": 10,
            "train.lr_final_fraction": 0.1,
        },
    )
    lrs = [learning_rate(cfg.train, s) for s in range(100)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)  # linear warm-up
    assert lrs[-1] == pytest.approx(1e-4)  # the final fraction at the last step
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:], strict=False))  # then decays
    with pytest.raises(ValueError, match="lr_schedule"):
        make_config("tiny", overrides={"train.lr_schedule": "step"})


def test_subpixel_layer_represents_the_transposed_conv():
    """A kernel-4 stride-2 transposed conv is a 3x3 sub-pixel conv with zeros outside one 2x2
    block per output phase: copying its weights there reproduces it exactly."""
    from forestdata.models.networks import ConvDecoder, upsample_layer

    torch.manual_seed(0)
    cin, cout = 5, 3
    tconv = upsample_layer(cin, cout, "transpose")
    sub = upsample_layer(cin, cout, "subpixel")
    conv = sub[0]
    w = torch.zeros_like(conv.weight)  # (4 * cout, cin, 3, 3), channel = c * 4 + 2 * a + b
    for a in range(2):  # output row phase: y = 2i + a
        for b in range(2):
            for dy in range(3):
                for dx in range(3):
                    ky, kx = a + 3 - 2 * dy, b + 3 - 2 * dx  # y = 2 (i + dy - 1) - 1 + ky
                    if 0 <= ky < 4 and 0 <= kx < 4:
                        w[a * 2 + b :: 4, :, dy, dx] = tconv.weight[:, :, ky, kx].T
    with torch.no_grad():
        conv.weight.copy_(w)
        conv.bias.copy_(tconv.bias.repeat_interleave(4))
    x = torch.randn(2, cin, 4, 4)
    assert torch.allclose(sub(x), tconv(x), atol=1e-5)
    for kind in ("transpose", "subpixel"):
        y = ConvDecoder(10, 3, 16, 4, kind)(torch.randn(7, 10))
        assert y.shape == (7, 3, 16, 16)


def test_model_folders_before_decoder_upsample_load_as_transposed():
    from forestdata.models.config import Config

    cfg = make_config("tiny")
    assert cfg.model.decoder_upsample == "subpixel"
    old = cfg.to_dict()
    del old["model"]["decoder_upsample"]
    assert Config.from_dict(old).model.decoder_upsample == "transpose"
    with pytest.raises(Exception, match="decoder_upsample"):
        make_config("tiny", overrides={"model.decoder_upsample": "bilinear"})
