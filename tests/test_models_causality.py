"""Causality and time-index checks of the MRSSM, its inference API and the evaluator.

Conventions under test (``models/rssm.py``, ``MRSSM`` docstring): frame ``t`` holds ``o_t``,
measured over ``(t-dt, t]``, and ``a_t``, applied over ``[t, t+dt)``. Hence

- ``h_t``, ``p(s_t | h_t)`` depend on ``o_<t`` and ``a_<t`` only;
- ``q(s_t | .)`` additionally on ``o_t`` (through the experts of the modalities present at t);
- a prediction from start ``t`` over ``H`` steps (frames ``t+1..t+H``) uses ``o_<=t`` and
  ``a_t..a_{t+H-1}``;
- the velocity features of frame ``t+1`` are the response to ``a_t``.

Every test perturbs inputs of a small random-weight model (or a constructed episode) and checks
what must and what must not change; each "must change" check keeps the test from being vacuous.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from forestdata.models.config import CONDITIONS, MODALITY_NAMES, make_config
from forestdata.models.data import ModelInputs, Normalizer, collate, episode_window, prepare_inputs
from forestdata.models.distributions import (
    integrate_poses,
    product_of_experts,
    quaternion_multiply,
    quaternion_normalize,
    quaternion_rotate,
    yaw_quaternion,
)
from forestdata.models.metrics import pose_errors
from forestdata.models.predictor import DynamicsModel
from forestdata.models.rssm import MRSSM, Filtered
from forestdata.models.synthetic import TRACTION, write_traction_dataset
from forestdata.models.zoo import baseline

from forestdata.loader import load_episodes
from forestdata.schema import DT

torch.set_num_threads(1)

FRAMES = 60
#: Absolute tolerance of "unchanged" (the same computation, up to batched-conv rounding).
SAME = 1e-6
#: Minimum max-abs difference of "changed" (random weights give differences of order 0.01-1).
CHANGED = 1e-4
FUSIONS = {
    "poe": {"model.fusion": "poe", "model.objective": "newelbo"},
    "concat": {"model.fusion": "concat", "model.objective": "elbo"},
    # velocity decoders reading a_{t-1} (model.decoder_action): the one path where an action
    # reaches a decoded frame without passing through the belief
    "poe-decoder-action": {
        "model.fusion": "poe",
        "model.objective": "newelbo",
        "model.decoder_action": True,
    },
}


# -- fixtures -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def toy_ds(tmp_path_factory):
    """A tiny real traction dataset (2 episodes of ``FRAMES`` frames)."""
    root = tmp_path_factory.mktemp("causal") / "data"
    write_traction_dataset(root, episodes=2, frames=FRAMES, image_size=32, heightmap_cells=16)
    return load_episodes(root)


@pytest.fixture(scope="module")
def toy(toy_ds):
    """The first episode of the toy dataset as one window, and the dataset's normaliser."""
    return episode_window(toy_ds, 0), Normalizer(toy_ds.stats([0, 1]))


def _model(fusion: str = "poe", seed: int = 0) -> tuple[MRSSM, object]:
    cfg = make_config("tiny", FUSIONS[fusion])
    torch.manual_seed(seed)
    return MRSSM(cfg.model).eval(), cfg


def _inputs(model: MRSSM, window: dict, normalizer: Normalizer) -> ModelInputs:
    return prepare_inputs(collate([window]), normalizer, model.modalities, model.cfg.image_size)


def _clone(inp: ModelInputs) -> ModelInputs:
    return ModelInputs(
        {k: v.clone() for k, v in inp.obs.items()},
        {k: v.clone() for k, v in inp.targets.items()},
        {k: v.clone() for k, v in inp.weights.items()},
        inp.available.clone(),
        inp.action.clone(),
    )


@torch.no_grad()
def _filter(model: MRSSM, inp: ModelInputs, mask=None, sample: bool = False) -> Filtered:
    torch.manual_seed(123)  # the same noise in both runs of a comparison when sampling
    return model.filter(inp, mask=mask, sample=sample)


FIELDS = tuple(Filtered.__dataclass_fields__)


def _assert_same(a: Filtered, b: Filtered, frames: slice, fields=FIELDS, what: str = ""):
    for name in fields:
        torch.testing.assert_close(
            getattr(a, name)[:, frames],
            getattr(b, name)[:, frames],
            rtol=0,
            atol=SAME,
            msg=lambda m, name=name: f"{what}: {name} changed at frames {frames}\n{m}",
        )


def _diff(x: torch.Tensor, y: torch.Tensor) -> float:
    return (x - y).abs().max().item()


# -- 1. no action leak in the filter -------------------------------------------------------------
@pytest.mark.parametrize("fusion", ["poe", "concat"])
@pytest.mark.parametrize("sample", [False, True])
def test_filter_does_not_read_actions_at_or_after_t(toy, fusion, sample):
    """Catches: the GRU fed ``a_t`` instead of ``a_{t-1}`` (``a_prev`` updated before the
    transition, or ``inputs.action[:, k]`` used directly), an action entering the posterior or
    the prior at its own frame, any look-ahead over the action sequence. The "does change"
    half catches an action that is never fed at all, or fed two steps late."""
    window, normalizer = toy
    model, _ = _model(fusion)
    base = _inputs(model, window, normalizer)
    ref = _filter(model, base, sample=sample)
    g = torch.Generator().manual_seed(1)
    for t in (0, 7, FRAMES - 2):
        later = _clone(base)
        later.action[:, t:] += 2.0 * torch.randn(later.action[:, t:].shape, generator=g)
        f = _filter(model, later, sample=sample)
        _assert_same(ref, f, slice(0, t + 1), what=f"a_>={t} changed")
        # a_t alone moves h_{t+1}, the prior at t+1, hence the posterior at t+1
        only = _clone(base)
        only.action[:, t] += torch.tensor([1.5, -1.5])
        f = _filter(model, only, sample=sample)
        _assert_same(ref, f, slice(0, t + 1), what=f"a_{t} changed")
        for name in ("beliefs", "prior_mean", "post_mean"):
            d = _diff(getattr(ref, name)[:, t + 1], getattr(f, name)[:, t + 1])
            assert d > CHANGED, f"{name} at t+1={t + 1} ignores a_{t} (max diff {d:g})"


# -- 2. no observation leak in the filter ---------------------------------------------------------
@pytest.mark.parametrize("fusion", ["poe", "concat"])
def test_filter_does_not_read_future_observations(toy, fusion):
    """Catches: an encoder or expert indexed at ``k+1`` (or any frame > k) when fusing step k,
    an embedding pass that mixes frames in time, a future availability flag used at t; and, for
    ``o_t``: the current observation fed into the prior / belief at t (prior reading o_t), an
    observation that never reaches the posterior of its own frame (fused one step late), a
    masked-out modality that still leaks into the posterior."""
    window, normalizer = toy
    model, _ = _model(fusion)
    base = _inputs(model, window, normalizer)
    ref = _filter(model, base)
    g = torch.Generator().manual_seed(2)
    t = 20
    future = _clone(base)
    for x in future.obs.values():
        x[:, t + 1 :] += 3.0 * torch.randn(x[:, t + 1 :].shape, generator=g)
    flags = future.available[:, t + 1 :]
    future.available[:, t + 1 :] = torch.rand(flags.shape, generator=g) > 0.5
    _assert_same(ref, _filter(model, future), slice(0, t + 1), what=f"o_>{t} changed")
    for j, m in enumerate(model.modalities):
        now = _clone(base)
        now.obs[m][:, t] += 3.0 * torch.randn(now.obs[m][:, t].shape, generator=g)
        f = _filter(model, now)
        _assert_same(ref, f, slice(0, t), what=f"{m} o_{t} changed")
        _assert_same(ref, f, slice(t, t + 1), ("beliefs", "prior_mean", "prior_std"), f"{m} o_{t}")
        d = _diff(ref.post_mean[:, t], f.post_mean[:, t])
        assert d > CHANGED, f"the posterior at {t} ignores o_{t} of {m} (max diff {d:g})"
        d = _diff(ref.beliefs[:, t + 1], f.beliefs[:, t + 1])
        assert d > CHANGED, f"h_{t + 1} ignores o_{t} of {m} (max diff {d:g})"
        # the same change with m masked out at t changes nothing anywhere
        mask = base.available.clone()
        mask[:, t, j] = False
        _assert_same(_filter(model, base, mask), _filter(model, now, mask), slice(None), what=m)


# -- 3. predict_episode: inputs of a prediction ------------------------------------------------
def _predict(dm: DynamicsModel, window: dict, condition, t: int, horizon: int):
    lin, rot = dm.predict_episode(window, condition, np.array([t]), horizon)
    return lin[0], rot[0]


def _perturbed(window: dict, frames: slice, keys, g: torch.Generator) -> dict:
    w = copy.deepcopy(window)
    for k in keys:
        x = w[k][frames]
        if x.dtype == torch.bool:
            w[k][frames] = torch.rand(x.shape, generator=g) > 0.5
        else:
            w[k][frames] = x + torch.randn(x.shape, generator=g).to(x.dtype)
    return w


OBS_KEYS = (*MODALITY_NAMES, "lidar_mask", "available", "pose_position", "pose_orientation")


@pytest.mark.parametrize("fusion", ["poe", "concat", "poe-decoder-action"])
def test_predict_episode_reads_only_past_observations_and_its_actions(toy, fusion):
    """Catches in ``DynamicsModel.predict_episode`` / ``predict`` / ``imagine`` /
    ``baselines.action_windows``: action windows starting at ``t+1`` (off by one late) or
    ``t-1`` (early), a horizon reading ``a_{t+H}``, the rollout starting from the filtered
    state of a later frame (or of the last frame of the episode), a prediction that reads the
    observations after its start; for step ``k`` of the horizon, a dependence on
    ``a_{t+k+1..}``; and a prediction deaf to ``a_t`` or to ``o_t``."""
    window, normalizer = toy
    model, cfg = _model(fusion)
    dm = DynamicsModel(model, normalizer, cfg, "random", "cpu")
    cond = CONDITIONS["all"]
    g = torch.Generator().manual_seed(3)
    h = 8
    for t in (10, 30):
        ref = _predict(dm, window, cond, t, h)
        changed = {
            "a_>=t+H": _perturbed(window, slice(t + h, None), ["action"], g),
            "o_>t": _perturbed(window, slice(t + 1, None), OBS_KEYS, g),
        }
        for what, w in changed.items():
            for a, b in zip(ref, _predict(dm, w, cond, t, h), strict=True):
                torch.testing.assert_close(a, b, rtol=0, atol=SAME, msg=f"t={t}: {what} leaks")
        # a_{t+k} moves step k (frame t+k+1) but none before it
        for k in (0, 3):
            w = copy.deepcopy(window)
            w["action"][t + k] += torch.tensor([0.8, -0.6])
            lin, rot = _predict(dm, w, cond, t, h)
            torch.testing.assert_close(lin[:k], ref[0][:k], rtol=0, atol=SAME)
            torch.testing.assert_close(rot[:k], ref[1][:k], rtol=0, atol=SAME)
            d = _diff(lin[k], ref[0][k]) + _diff(rot[k], ref[1][k])
            assert d > CHANGED, f"t={t}: step {k} ignores a_{t + k} (diff {d:g})"
        # o_t (all modalities at the start frame) reaches the prediction
        w = _perturbed(window, slice(t, t + 1), MODALITY_NAMES, g)
        lin, _ = _predict(dm, w, cond, t, h)
        assert _diff(lin, ref[0]) > CHANGED, f"t={t}: the prediction ignores o_t"


def test_predict_episode_respects_the_condition_and_continues_the_filter(toy):
    """Catches: a condition not applied (an ablated modality still read, at any frame), and an
    index shift between filtering and prediction: step ``k`` from start ``t`` must be the
    decoded prior of frame ``t+k+1`` of a filter that sees no observation after ``t`` (so
    ``imagine(h_t, s_t, a_t..)`` continues ``filter`` exactly, with ``actions[:, k] = a_{t+k}``
    giving frame ``t+k+1``)."""
    window, normalizer = toy
    model, cfg = _model("poe")
    dm = DynamicsModel(model, normalizer, cfg, "random", "cpu")
    g = torch.Generator().manual_seed(4)
    t, h = 12, 10
    vision = ("camera",)
    ref = _predict(dm, window, vision, t, h)
    others = [m for m in MODALITY_NAMES if m != "camera"]
    w = _perturbed(window, slice(None), others, g)  # every frame, the ablated modalities
    for a, b in zip(ref, _predict(dm, w, vision, t, h), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=SAME, msg="an ablated modality leaks")
    # the same prediction through the filter blind after t
    inp = _inputs(model, window, normalizer)
    mask = inp.available & torch.tensor([m in vision for m in model.modalities])
    mask[:, t + 1 :] = False
    f = _filter(model, inp, mask)
    frames = slice(t + 1, t + 1 + h)
    dec = model.decode(f.beliefs[:, frames], f.prior_mean[:, frames])
    lin = normalizer.denormalize("linear_velocity", dec["linear_velocity"])[0]
    rot = quaternion_normalize(dec["angular_velocity"])[0]
    torch.testing.assert_close(ref[0], lin, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(ref[1], rot, rtol=1e-4, atol=1e-5)
    # and imagine from the filtered (h_t, s_t) with a_t..a_{t+H-1} reproduces the priors
    with torch.no_grad():
        hs, ss = model.imagine(f.beliefs[:, t], f.states[:, t], inp.action[:, t : t + h])
    torch.testing.assert_close(hs, f.beliefs[:, frames], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(ss, f.prior_mean[:, frames], rtol=1e-5, atol=1e-6)


def test_reconstruction_with_decoder_action_reads_a_t_minus_1():
    """Catches, with ``model.decoder_action``: the training reconstruction of frame ``t``
    decoded with ``a_t`` (the action applied after the frame was measured) instead of
    ``a_{t-1}``, or with no action at all."""
    from forestdata.models.rssm import previous_actions

    torch.manual_seed(0)
    model = MRSSM(make_config("tiny", FUSIONS["poe-decoder-action"]).model).eval()
    b, t_len, t = 2, 12, 6
    beliefs = torch.randn(b, t_len, model.cfg.belief_size)
    states = torch.randn(b, t_len, model.cfg.state_size)
    action = torch.randn(b, t_len, 2)
    wanted = ("linear_velocity", "angular_velocity")
    with torch.no_grad():
        ref = model.decode(beliefs, states, wanted, previous_actions(action))
        moved = action.clone()
        moved[:, t] += 1.0
        out = model.decode(beliefs, states, wanted, previous_actions(moved))
    for m in wanted:
        torch.testing.assert_close(out[m][:, : t + 1], ref[m][:, : t + 1], rtol=0, atol=SAME)
        assert _diff(out[m][:, t + 1], ref[m][:, t + 1]) > CHANGED, f"{m} ignores a_(t-1)"
        torch.testing.assert_close(out[m][:, t + 2 :], ref[m][:, t + 2 :], rtol=0, atol=SAME)
    with pytest.raises(ValueError, match="decoder_action"):
        model.decode(beliefs, states, wanted)


# -- 4. the prior expert is in the product -----------------------------------------------------
def test_posterior_is_prior_times_present_experts(toy):
    """Catches: a product of the modality experts without the transition prior (the posterior
    then ignores h_t; with no modality present it is undefined / NaN or a fixed constant), a
    prior counted twice, an expert's std used as a variance or precision, masked experts
    leaking in, and experts of step k fused with the prior of another step."""
    window, normalizer = toy
    model, _ = _model("poe")
    inp = _inputs(model, window, normalizer)
    with torch.no_grad():
        e_mean, e_std = model.expert_params(model.embed(inp.obs))  # (M, B, T, S)
    n_mod = len(model.modalities)
    mask = inp.available.clone()
    blind, single = 5, {j: 10 + 3 * j for j in range(n_mod)}
    mask[:, blind] = False
    for j, k in single.items():
        mask[:, k] = False
        mask[:, k, j] = True
    f = _filter(model, inp, mask)
    # nothing present: the posterior is the prior
    torch.testing.assert_close(f.post_mean[:, blind], f.prior_mean[:, blind])
    torch.testing.assert_close(f.post_std[:, blind], f.prior_std[:, blind])
    assert torch.isfinite(f.post_mean).all() and torch.isfinite(f.post_std).all()
    # one modality present: precisions add, the mean is the precision-weighted mean
    for j, k in single.items():
        p_prior, p_exp = f.prior_std[:, k].pow(-2), e_std[j, :, k].pow(-2)
        torch.testing.assert_close(f.post_std[:, k].pow(-2), p_prior + p_exp, rtol=1e-4, atol=0)
        mean = (p_prior * f.prior_mean[:, k] + p_exp * e_mean[j, :, k]) / (p_prior + p_exp)
        torch.testing.assert_close(f.post_mean[:, k], mean, rtol=1e-4, atol=1e-5)
        # the posterior is not the expert alone (the prior really is a factor)
        assert _diff(f.post_mean[:, k], e_mean[j, :, k]) > CHANGED
    # every modality present: the closed form of product_of_experts over prior + M experts
    k = 40
    assert mask[:, k].all()
    means = torch.cat([f.prior_mean[None, :, k], e_mean[:, :, k]])
    stds = torch.cat([f.prior_std[None, :, k], e_std[:, :, k]])
    ref_mean, ref_std = product_of_experts(means, stds)
    torch.testing.assert_close(f.post_mean[:, k], ref_mean, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(f.post_std[:, k], ref_std, rtol=1e-4, atol=1e-6)
    prec = f.prior_std[:, k].pow(-2) + e_std[:, :, k].pow(-2).sum(0)
    torch.testing.assert_close(f.post_std[:, k].pow(-2), prec, rtol=1e-4, atol=0)


# -- 5. off-by-one detection in the evaluator and the data -------------------------------------
N = 60


def _command_episode(lag: int) -> dict:
    """Random per-frame commands; the robot executes ``a_t`` exactly, and the velocity feature
    of frame ``t + lag`` is its response (``lag = 1``: the dataset convention, the velocity of
    frame t+1 is over (t, t+dt] under a_t). Poses are integrated from the velocity features
    exactly as the evaluator does (``p_{k+1} = p_k + R_k v_{k+1} dt``, ``R_{k+1} = R_k
    q_{k+1}``), so each episode is self-consistent; only the action alignment differs."""
    g = torch.Generator().manual_seed(5)
    action = torch.stack(
        [torch.rand(N, generator=g) * 1.5 + 0.1, (torch.rand(N, generator=g) - 0.5) * 2.0], 1
    ).double()
    lin = torch.zeros(N, 3, dtype=torch.float64)
    rot = torch.zeros(N, 4, dtype=torch.float64)
    rot[:, 0] = 1.0
    src = slice(0, N - lag) if lag >= 0 else slice(-lag, N)
    dst = slice(lag, N) if lag >= 0 else slice(0, N + lag)
    lin[dst, 0] = action[src, 0]
    rot[dst] = yaw_quaternion(action[src, 1] * DT)
    p0 = torch.zeros(1, 3, dtype=torch.float64)
    q0 = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    pos, ori = integrate_poses(p0, q0, lin[None, 1:], rot[None, 1:], DT)
    return {
        "action": action.float(),
        "linear_velocity": lin.float(),
        "angular_velocity": rot.float(),
        "available": torch.ones(N, len(MODALITY_NAMES), dtype=torch.bool),
        "pose_position": torch.cat([p0, pos[0]]).float(),
        "pose_orientation": torch.cat([q0, ori[0]]).float(),
    }


def test_control_baseline_detects_a_one_frame_shift():
    """Catches an off-by-one anywhere between data, baseline and evaluator: ``control`` with
    actions ``a_t..a_{t+H-1}`` integrated from the true pose at ``t`` must reproduce the pose at
    ``t+H`` exactly when velocity(t+1) = f(a_t). If ``action_windows`` started at ``t+1``, the
    integration stepped ``R_{k+1} v_{k+1}`` or compared against ``pose[t+H-1]``, the aligned
    episode would show an error; and the episodes shifted by a frame (velocity(t) = f(a_t), or
    two frames late) must show a clearly larger one, so the check has power."""
    control = baseline("control")
    errors = {}
    for lag in (1, 0, 2):
        r = pose_errors(control, _command_episode(lag), CONDITIONS["all"], horizon=10)
        errors[lag] = (r["pose_error"], r["velocity_error"])
    pose, vel = errors[1]
    assert pose.max() < 1e-4 and vel.max() < 1e-5, (pose.max(), vel.max())
    for lag in (0, 2):
        p, v = errors[lag]
        assert np.median(p) > 0.02 and np.median(p) > 100 * pose.max(), (lag, np.median(p))
        assert v.mean() > 0.2, (lag, v.mean())


def test_traction_data_follows_the_integration_convention(toy_ds):
    """Catches a generator/evaluator mismatch in the synthetic data the zoo is tested on: its
    poses must obey ``R_{t+1} = R_t q_{t+1}`` and ``p_{t+1} = p_t + R_t v_{t+1} dt`` with the
    velocity features of frame ``t+1`` (not ``t`` or ``t+2``), and ``v_{t+1}`` must respond to
    ``a_t`` and the terrain of frame ``t`` (not ``a_{t+1}``): the generator's lag dynamics."""
    n = FRAMES - 2  # steps t -> t+1 for t = 0..n-1, with room for a shift of 2
    ori_err, pos_err, lag = {}, {}, {}
    for episode in (0, 1):
        window = episode_window(toy_ds, episode)
        pos = window["pose_position"].double()
        ori = window["pose_orientation"].double()
        lin = window["linear_velocity"].double()
        rot = window["angular_velocity"].double()
        for shift in (1, 0, 2):  # the velocity features of frame t+shift drive step t -> t+1
            v, q = lin[shift : shift + n], rot[shift : shift + n]
            e = (quaternion_normalize(quaternion_multiply(ori[:n], q)) - ori[1 : n + 1]).abs()
            ori_err[shift] = max(ori_err.get(shift, 0.0), e.max().item())
            step = pos[:n] + quaternion_rotate(ori[:n], v) * DT - pos[1 : n + 1]
            pos_err[shift] = max(pos_err.get(shift, 0.0), step.norm(dim=-1).max().item())
        # the response to the command: v_{t+1} = v_t + 0.5 (k_t a_t - v_t), with the traction
        # k_t of frame t's terrain, read off its camera (grip: grey ground, ice: white ground)
        ground = window["camera"][:, :, window["camera"].shape[-1] // 4 :].mean((1, 2, 3))
        k = torch.where(ground > 0.6, TRACTION["ice"], TRACTION["grip"]).double()
        v, a = lin[:, 0], window["action"][:, 0].double()
        for shift in (0, 1):  # v_{t+1} responds to a_{t+shift}
            pred = v[:n] + 0.5 * (k[shift : shift + n] * a[shift : shift + n] - v[:n])
            lag[shift] = max(lag.get(shift, 0.0), (v[1 : n + 1] - pred).abs().max().item())
    # aligned: exact rotation; position within the velocity noise (0.01 m/s * dt, 4 sigma)
    assert ori_err[1] < 1e-5 and pos_err[1] < 4e-3, (ori_err, pos_err)
    for shift in (0, 2):
        assert ori_err[shift] > 1e-4 and pos_err[shift] > 1.5 * pos_err[1], (ori_err, pos_err)
    # the response: within the velocity noise (0.01 m/s) when aligned, off at command changes
    assert lag[0] < 0.06 and lag[1] > 3 * lag[0], lag


def test_velocity_labels_are_targets_never_inputs(toy):
    """The smoothed labels (``label.velocity.*``: ``linear_velocity_label``,
    ``angular_velocity_label``) read the future of the recording: they are the MRSSM's
    reconstruction targets and ``ridge``'s regression targets, and no prediction reads them;
    the causal inputs are what the encoders and ``ridge``'s features read."""
    from forestdata.models import ridge

    from forestdata.schema import LABEL_KEYS

    window, normalizer = toy
    labels = [key for key, _ in LABEL_KEYS.values()]
    assert all(k in window for k in labels)
    g = torch.Generator().manual_seed(5)
    relabelled = _perturbed(window, slice(0, None), labels, g)
    model, cfg = _model("poe")
    dm = DynamicsModel(model, normalizer, cfg, "random", "cpu")
    for t in (10, 30):
        ref = _predict(dm, window, CONDITIONS["all"], t, 8)
        for a, b in zip(ref, _predict(dm, relabelled, CONDITIONS["all"], t, 8), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=SAME, msg="a prediction reads a label")
    before, after = _inputs(model, window, normalizer), _inputs(model, relabelled, normalizer)
    for m in ("linear_velocity", "angular_velocity"):
        torch.testing.assert_close(before.obs[m], after.obs[m], rtol=0, atol=0)
        assert _diff(before.targets[m], after.targets[m]) > CHANGED, f"{m}: target not the label"
    starts, h = np.arange(0, 40, 5), 10
    groups = ridge.groups_for(CONDITIONS["all"])
    x = ridge.design_matrix(window, starts, h, groups)
    np.testing.assert_array_equal(x, ridge.design_matrix(relabelled, starts, h, groups))
    y, _ = ridge.targets(window, starts, h)
    assert np.abs(y - ridge.targets(relabelled, starts, h)[0]).max() > CHANGED
    moved = _perturbed(window, slice(None), ["linear_velocity", "angular_velocity"], g)
    np.testing.assert_array_equal(y, ridge.targets(moved, starts, h)[0])
