"""The zoo's training objectives, each a dict of named, weighted terms (their sum is the loss).

Notation (paper, method.md): ``O_t`` the modalities present at ``t`` (availability flags),
``Õ_t`` those of a random non-empty subset ``Ĩ`` of the present modalities, drawn once per
training sequence. Two filters run side by side: the full set ``O`` and the sub-sampled ``Õ``,
each with its own beliefs, priors, posteriors and states.

- ``elbo``: ELBO(O) only: reconstruct ``O_t`` from ``s_t ~ q(.|O_<=t)``, KL(q(.|O) || p_O).
- ``mvae``: ELBO(O) + ELBO(Õ): the sub-sampled filter reconstructs only ``Õ_t`` and its KL is
  ``KL(q(s_t | Õ_<=t) || p(s_t | s̃_{t-1}, a_{t-1}))``.
- ``newelbo`` (eq. "newelbo", importance weights set to one): ELBO(O) + ELBO(O | Õ): the
  sub-sampled filter reconstructs **all** present modalities ``O_t`` from its state ``s̃_t``, and
  its KL is ``KL(q(s_t | O_<=t, a_<t) || p(s_t | s̃_{t-1}, a_{t-1}))``: the full-set posterior
  against the prior formed from the sub-sampled series' own previous state.

Terms (each averaged over the ``B x T`` frames, zero where a modality is absent):
``recon_full_<modality>``, ``kl_full``, and for ``mvae``/``newelbo`` ``recon_sub_<modality>``,
``kl_sub``. Reconstruction terms are negative log-likelihoods times ``lambda_i``
(``loss_weights``), constants dropped: Gaussian in normalised units, with unit variance or a
learned per-modality ``sigma_i`` (``learn_obs_std``; or each term's maximum-likelihood
``sigma_i`` of the batch, ``optimal_obs_std``), summed over an observation's elements
(``recon_reduction="sum"``, PlaNet) or averaged over an image's pixels (``"mean"``); the
quaternion term is Kendall & Cipolla's loss with a learned weight.

With ``openloop_steps = K > 0`` each filter also has ``openloop_<full|sub>_<velocity>``: from
its posterior state at frame ``t`` the prior is rolled open-loop with ``a_t..a_{t+K-1}``
(``MRSSM.imagine``, prior means, as the evaluator does) and the decoded linear and angular
velocity of frames ``t+1..t+K`` are scored with the same likelihoods, averaged over the scored
(start, step) pairs inside the window. The sub-sampled filter is scored on what its objective
reconstructs: ``Õ`` for ``mvae``, ``O`` for ``newelbo``.
"""

from __future__ import annotations

import math

import torch
from forestdata.models.config import IMAGE_MODALITIES, ModelConfig
from forestdata.models.data import ModelInputs
from forestdata.models.distributions import (
    kendall_quaternion_loss,
    kl_gaussian,
    quaternion_normalize,
)
from forestdata.models.rssm import MRSSM, VELOCITY_MODALITIES, Filtered, previous_actions


def sample_subsets(
    available: torch.Tensor, generator: torch.Generator | None = None, max_tries: int = 64
) -> torch.Tensor:
    """A uniformly random non-empty subset of the present modalities per sequence.

    ``available`` ``(B, T, M)``; a modality is present in a sequence if any frame has it.
    Returns ``(B, M)`` bool (all false only for a sequence with no modality at all).
    """
    present = available.any(1)  # (B, M)
    chosen = torch.zeros_like(present)
    todo = present.any(1)
    for _ in range(max_tries):
        if not todo.any():
            break
        bits = torch.rand(present.shape, generator=generator, device=present.device) < 0.5
        draw = bits & present
        ok = todo & draw.any(1)
        chosen[ok] = draw[ok]
        todo = todo & ~ok
    if todo.any():  # practically unreachable: fall back to the full set
        chosen[todo] = present[todo]
    return chosen


def optimal_log_std(err: torch.Tensor, scored: torch.Tensor, floor: float) -> torch.Tensor:
    """``log sigma``, the maximum-likelihood scale of a Gaussian with squared residuals ``err``
    ``(B, T, D)`` over the frames where ``scored`` ``(B, T)`` is true: ``sigma^2`` the mean of
    ``err`` over them and the ``D`` elements, floored at ``floor``; detached (its gradient
    through the log-density is zero at the optimum)."""
    w = scored.to(err.dtype)
    mean = (err.detach().flatten(2).mean(-1) * w).sum() / w.sum().clamp_min(1.0)
    return 0.5 * mean.clamp_min(floor**2).log()


def observation_nll(
    model: MRSSM,
    preds: dict[str, torch.Tensor],
    targets: dict[str, torch.Tensor],
    weights: dict[str, torch.Tensor],
    scored: dict[str, torch.Tensor],
    record: bool = False,
) -> dict[str, torch.Tensor]:
    """Per-frame negative log-likelihood ``(B, T)`` of each predicted modality (unweighted by
    ``lambda_i``, not masked). ``preds``/``targets`` ``(B, T, ...)`` in model space.
    ``scored``: the frames ``(B, T)`` each modality is scored on, where
    ``model.optimal_obs_std`` takes its ``sigma_i`` from them;
    ``record``: that ``sigma_i`` is kept in ``model.obs_log_std`` (the one-step
    reconstruction's, for the predictor's observation noise)."""
    cfg = model.cfg
    out = {}
    for m, pred in preds.items():
        target = targets[m]
        if m == "angular_velocity" and cfg.rotation_likelihood == "kendall":
            out[m] = kendall_quaternion_loss(
                pred, target, model.quaternion_log_weight, norm=cfg.kendall_norm
            )
            continue
        if m == "angular_velocity":  # gaussian: the unit quaternion in its RMS std's units
            scale = model.rotation_scale()
            pred, target = quaternion_normalize(pred) / scale, target / scale
        err = (pred - target).pow(2)
        log_std = None
        if m in model.obs_log_std:
            if cfg.optimal_obs_std:
                log_std = optimal_log_std(err, scored[m], cfg.obs_min_std)
                if record:
                    with torch.no_grad():
                        model.obs_log_std[m].copy_(log_std)
            else:
                log_std = model.obs_log_std[m].clamp_min(math.log(cfg.obs_min_std))
            err = err * torch.exp(-2.0 * log_std)
        if m in weights:  # the heightmap's occupied cells only
            err = err * weights[m]
        flat = 0.5 * err.flatten(2)
        if m in IMAGE_MODALITIES and cfg.recon_reduction == "mean":
            nll = flat.mean(-1)
        else:
            nll = flat.sum(-1)
        if log_std is not None:
            nll = nll + flat.shape[-1] * log_std
        out[m] = nll
    return out


def _rows_per_block(filtered: Filtered, masks: list[torch.Tensor]) -> tuple[int, int]:
    """``(n, B)``: the number of row blocks of ``filtered`` (one per mask) and the rows ``B``
    of each."""
    n, b = len(masks), masks[0].shape[0]
    if filtered.beliefs.shape[0] != n * b:
        raise ValueError(
            f"{filtered.beliefs.shape[0]} filtered rows for {n} masks of {b} rows each"
        )
    return n, b


def _tiled(x: torch.Tensor, n: int) -> torch.Tensor:
    """``(B, ...)`` -> ``(n B, ...)``: ``x`` once per row block."""
    return x.repeat(n, *([1] * (x.dim() - 1)))


def reconstruction_nll(
    model: MRSSM, filtered: Filtered, inputs: ModelInputs, masks: list[torch.Tensor]
) -> list[dict[str, torch.Tensor]]:
    """Per-modality weighted NLL averaged over frames, one dict per row block of ``filtered``:
    block ``i`` is rows ``[i B, (i + 1) B)``, scored against ``inputs`` where ``masks[i]``
    ``(B, T, M)`` is true. Every block is decoded in one pass (the filters of ``mvae`` and
    ``newelbo`` are two blocks)."""
    n, b = _rows_per_block(filtered, masks)
    preds = model.decode(
        filtered.beliefs, filtered.states, actions=_tiled(previous_actions(inputs.action), n)
    )
    targets = {m: _tiled(x, n) for m, x in inputs.targets.items()}
    weights = {m: _tiled(x, n) for m, x in inputs.weights.items()}
    mask = torch.cat(masks)
    scored = {m: mask[..., j] for j, m in enumerate(model.modalities)}
    nll = observation_nll(model, preds, targets, weights, scored, record=True)
    out: list[dict[str, torch.Tensor]] = [{} for _ in masks]
    for j, m in enumerate(model.modalities):
        w = mask[..., j].to(nll[m].dtype)
        per_block = (nll[m] * w).view(n, -1).mean(1)  # (n,): the mean over each block's frames
        for i in range(n):
            out[i][m] = model.cfg.loss_weights.get(m, 1.0) * per_block[i]
    return out


OPENLOOP_MODALITIES: tuple[str, ...] = VELOCITY_MODALITIES


def openloop_nll(
    model: MRSSM, filtered: Filtered, inputs: ModelInputs, masks: list[torch.Tensor]
) -> list[dict[str, torch.Tensor]]:
    """The K-step open-loop velocity terms (``openloop_steps``; see the module docstring), one
    dict per row block of ``filtered`` as in ``reconstruction_nll``. Start ``t`` (every
    ``openloop_stride``-th frame), step ``k = 1..K`` predicts frame ``t+k`` from ``(h_t, s_t)``
    and ``a_t..a_{t+k-1}``; pairs with ``t+k`` past the window or where the block's mask is
    false are not scored.

    The roll-out is ``MRSSM.imagine`` (prior means, as the evaluator) of every block at once,
    its rows ordered start-major, so that the starts whose frame ``t+k`` is still inside the
    window are a prefix of the rows at step ``k``: the steps past the window are never computed
    (with 50-frame windows, K = 30 and stride 4 they are 31 % of the roll-out; BENCHMARKS.md
    "One fold with `--jobs 2`")."""
    cfg = model.cfg
    k_steps, stride = cfg.openloop_steps, cfg.openloop_stride
    wanted = [m for m in OPENLOOP_MODALITIES if m in model.modalities]
    if not k_steps or not wanted:
        return [{} for _ in masks]
    n, b = _rows_per_block(filtered, masks)
    beliefs, states = filtered.beliefs, filtered.states  # (n B, T, .)
    nb, t = beliefs.shape[:2]
    action = _tiled(inputs.action, n)
    starts = list(range(0, t - 1, stride))  # a start needs one frame after it
    # row i * nB + j is start starts[i] of filtered row j
    h = beliefs[:, starts].transpose(0, 1).reshape(len(starts) * nb, -1)
    s = states[:, starts].transpose(0, 1).reshape(len(starts) * nb, -1)
    hs, ss, acts, frames = [], [], [], []
    for k in range(k_steps):
        alive = [t0 for t0 in starts if t0 + k + 1 < t]  # frame t0+k+1 inside the window
        if not alive:
            break
        rows = len(alive) * nb
        a_k = action[:, [t0 + k for t0 in alive]].transpose(0, 1).reshape(rows, 2)
        h, s, _ = model.transition(h[:rows], s[:rows], a_k)  # s: the prior mean
        hs.append(h)
        ss.append(s)
        acts.append(a_k)
        frames += [t0 + k + 1 for t0 in alive]
    preds = model.decode(
        torch.cat(hs)[None], torch.cat(ss)[None], tuple(wanted), torch.cat(acts)[None]
    )  # (1, R, .) for the R scored (start, step, row) triples

    def rows_of(x: torch.Tensor) -> torch.Tensor:  # (nB, T, ...) -> (1, R, ...) at ``frames``
        return x[:, frames].transpose(0, 1).reshape(1, len(frames) * nb, *x.shape[2:])

    targets = {m: rows_of(_tiled(inputs.targets[m], n)) for m in wanted}
    mask = torch.cat(masks)
    scored = {m: rows_of(mask[..., model.modalities.index(m)]) for m in wanted}  # (1, R)
    nll = observation_nll(model, preds, targets, {}, scored)
    out: list[dict[str, torch.Tensor]] = [{} for _ in masks]
    for m in wanted:
        w = scored[m].to(nll[m].dtype)
        # (frames, n, B): sums over each block's scored pairs
        sums = (nll[m] * w).view(len(frames), n, b).sum((0, 2))
        counts = w.view(len(frames), n, b).sum((0, 2)).clamp_min(1.0)
        for i in range(n):
            out[i][m] = cfg.openloop_weight * cfg.loss_weights.get(m, 1.0) * sums[i] / counts[i]
    return out


def kl_term(
    cfg: ModelConfig,
    q_mean: torch.Tensor,
    q_std: torch.Tensor,
    p_mean: torch.Tensor,
    p_std: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``beta * KL(q || p)`` with free nats or KL balancing; returns ``(loss, raw mean KL)``.

    ``free_nats``: ``mean_t max(KL_t, free_nats)`` (PlaNet). ``balance``: ``alpha *
    max(KL(sg q || p), free) + (1 - alpha) * max(KL(q || sg p), free)`` (DreamerV2/V3).
    """
    raw = kl_gaussian(q_mean, q_std, p_mean, p_std)  # (B, T)
    free = cfg.free_nats
    if cfg.kl_mode == "free_nats":
        loss = raw.clamp_min(free).mean()
    else:
        prior_side = kl_gaussian(q_mean.detach(), q_std.detach(), p_mean, p_std)
        post_side = kl_gaussian(q_mean, q_std, p_mean.detach(), p_std.detach())
        alpha = cfg.kl_balance
        loss = (
            alpha * prior_side.clamp_min(free).mean()
            + (1 - alpha) * post_side.clamp_min(free).mean()
        )
    return cfg.kl_scale * loss, raw.mean().detach()


def elbo_terms(
    model: MRSSM,
    f: Filtered,
    inputs: ModelInputs,
    full: torch.Tensor,
    sub: torch.Tensor | None,
) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The named terms of ``model.cfg.objective`` from filtered rows: rows ``[0, B)`` of ``f``
    filtered the full set (mask ``full`` ``(B, T, M)``), rows ``[B, 2B)`` the sub-sampled set
    (mask ``sub``; absent for ``elbo``). Returns ``(terms, metrics)``."""
    cfg = model.cfg
    b = full.shape[0]
    rf, rs = slice(0, b), slice(b, 2 * b)
    # the masks of the row blocks: the full-set filter scores O; the sub-sampled filter
    # scores Õ (mvae: ELBO(Õ), own posterior) or O (newelbo: ELBO(O | Õ), full-set posterior)
    masks = [full]
    q_rows = rf
    if cfg.objective == "mvae":
        assert sub is not None
        masks.append(sub)
        q_rows = rs
    elif cfg.objective == "newelbo":
        masks.append(full)
    blocks = ["full", "sub"][: len(masks)]
    terms: dict[str, torch.Tensor] = {}
    metrics: dict[str, torch.Tensor] = {}
    recon = reconstruction_nll(model, f, inputs, masks)
    openloop = openloop_nll(model, f, inputs, masks)
    for i, name in enumerate(blocks):
        for m, v in recon[i].items():
            terms[f"recon_{name}_{m}"] = v
        for m, v in openloop[i].items():
            terms[f"openloop_{name}_{m}"] = v
        if name == "full":
            terms["kl_full"], metrics["kl_full_raw"] = kl_term(
                cfg, f.post_mean[rf], f.post_std[rf], f.prior_mean[rf], f.prior_std[rf]
            )
    if cfg.objective == "elbo":
        return terms, metrics
    q_mean, q_std = f.post_mean[q_rows], f.post_std[q_rows]
    if cfg.objective == "newelbo" and not cfg.sub_kl_posterior_grad:
        q_mean, q_std = q_mean.detach(), q_std.detach()
    terms["kl_sub"], metrics["kl_sub_raw"] = kl_term(
        cfg, q_mean, q_std, f.prior_mean[rs], f.prior_std[rs]
    )
    return terms, metrics


def compute_losses(
    model: MRSSM,
    inputs: ModelInputs,
    generator: torch.Generator | None = None,
    subset: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The objective of ``model.cfg.objective`` on one batch.

    ``subset`` ``(B, M)`` bool fixes ``Ĩ`` per sequence (default: drawn by
    ``sample_subsets``). Returns ``(total, terms, metrics)``: ``terms`` the named loss terms
    (``total`` is their sum), ``metrics`` extra figures to log (raw KL before free nats, the
    quaternion weight, the mean subset size).
    """
    cfg = model.cfg
    full = inputs.available  # (B, T, M)
    embeddings = model.embed(inputs.obs)
    sub = None
    if cfg.objective == "elbo":
        f = model.filter(inputs, full, embeddings)
    else:
        if subset is None:
            subset = sample_subsets(full, generator)  # (B, M)
        sub = full & subset[:, None, :]
        both = ModelInputs(
            obs={},
            targets={},
            weights={},
            available=torch.cat([full, sub]),
            action=torch.cat([inputs.action, inputs.action]),
        )
        emb2 = {m: torch.cat([e, e]) for m, e in embeddings.items()}
        f = model.filter(both, both.available, emb2)  # rows [0, B): full set, [B, 2B): subset
    terms, metrics = elbo_terms(model, f, inputs, full, sub)
    if subset is not None:
        metrics["subset_size"] = subset.float().sum(1).mean()
    metrics["quaternion_log_weight"] = model.quaternion_log_weight.detach()
    metrics.update(collapse_diagnostics(model, f, embeddings, full))
    total = torch.stack(list(terms.values())).sum()
    return total, terms, metrics


@torch.no_grad()
def collapse_diagnostics(
    model: MRSSM, f: Filtered, embeddings: dict[str, torch.Tensor], full: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Figures that show a collapsed posterior at a glance, from the full-set filter (rows
    ``[0, B)``): the raw KL per state dimension and the number of dimensions carrying more
    than 0.1 nat, the mean prior and posterior std, and each expert's share of the
    posterior precision (prior; each modality where present), plus learned likelihood stds."""
    b = full.shape[0]
    q_mean, q_std = f.post_mean[:b], f.post_std[:b]
    p_mean, p_std = f.prior_mean[:b], f.prior_std[:b]
    var_ratio = (q_std / p_std).pow(2)
    kl_dims = 0.5 * (var_ratio + ((q_mean - p_mean) / p_std).pow(2) - 1 - var_ratio.log())
    per_dim = kl_dims.mean((0, 1))  # (S,)
    out = {
        "kl_per_dim": per_dim.mean(),
        "kl_active_dims": (per_dim > 0.1).sum().float(),
        "prior_std": p_std.mean(),
        "post_std": q_std.mean(),
    }
    total_precision = q_std.pow(-2)
    out["share_prior"] = (p_std.pow(-2) / total_precision).mean()
    if model.cfg.fusion == "poe":
        _, e_std = model.expert_params(embeddings, f.beliefs[:b])  # (M, B, T, S)
        for j, m in enumerate(model.modalities):
            present = full[..., j]
            if present.any():
                share = (e_std[j].pow(-2) / total_precision).mean(-1)  # (B, T)
                out[f"share_{m}"] = share[present].mean()
    for m, log_std in model.obs_log_std.items():
        out[f"obs_std_{m}"] = log_std.clamp_min(math.log(model.cfg.obs_min_std)).exp()
    return out
