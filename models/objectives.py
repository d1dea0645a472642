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
``kl_sub``. Reconstruction terms are negative log-likelihoods: Gaussian with unit variance in
normalised units (``0.5 * squared error`` summed over a vector's components, constants
dropped; for images averaged over pixels and channels, so that one image weighs like one
vector) times ``lambda_i``; the quaternion term is Kendall & Cipolla's loss with a learned
weight.
"""

from __future__ import annotations

import torch
from forestdata.models.config import IMAGE_MODALITIES, ModelConfig
from forestdata.models.data import ModelInputs
from forestdata.models.distributions import kendall_quaternion_loss, kl_gaussian
from forestdata.models.rssm import MRSSM, Filtered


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


def reconstruction_nll(
    model: MRSSM, filtered: Filtered, inputs: ModelInputs, mask: torch.Tensor, slc: slice
) -> dict[str, torch.Tensor]:
    """Per-modality weighted NLL averaged over frames, counting only frames where ``mask``
    ``(B, T, M)`` is true. ``slc`` selects the rows of ``filtered`` matching ``inputs``."""
    cfg = model.cfg
    preds = model.decode(filtered.beliefs[slc], filtered.states[slc])
    out = {}
    for j, m in enumerate(model.modalities):
        target, pred = inputs.targets[m], preds[m]
        if m == "angular_velocity":
            nll = kendall_quaternion_loss(
                pred, target, model.quaternion_log_weight, norm=cfg.kendall_norm
            )
        elif m in IMAGE_MODALITIES:
            err = (pred - target).pow(2)
            if m in inputs.weights:
                err = err * inputs.weights[m]
            nll = 0.5 * err.flatten(2).mean(-1)
        else:
            nll = 0.5 * (pred - target).pow(2).sum(-1)
        w = mask[..., j].to(nll.dtype)
        out[m] = cfg.loss_weights.get(m, 1.0) * (nll * w).mean()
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
    terms: dict[str, torch.Tensor] = {}
    metrics: dict[str, torch.Tensor] = {}
    for m, v in reconstruction_nll(model, f, inputs, full, rf).items():
        terms[f"recon_full_{m}"] = v
    terms["kl_full"], metrics["kl_full_raw"] = kl_term(
        cfg, f.post_mean[rf], f.post_std[rf], f.prior_mean[rf], f.prior_std[rf]
    )
    if cfg.objective == "elbo":
        return terms, metrics
    assert sub is not None
    if cfg.objective == "mvae":
        recon_mask, q_rows = sub, rs  # ELBO(Õ): reconstruct Õ, own posterior
    else:
        recon_mask, q_rows = full, rf  # ELBO(O | Õ): reconstruct O, full-set posterior
    for m, v in reconstruction_nll(model, f, inputs, recon_mask, rs).items():
        terms[f"recon_sub_{m}"] = v
    terms["kl_sub"], metrics["kl_sub_raw"] = kl_term(
        cfg, f.post_mean[q_rows], f.post_std[q_rows], f.prior_mean[rs], f.prior_std[rs]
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
    total = torch.stack(list(terms.values())).sum()
    return total, terms, metrics
