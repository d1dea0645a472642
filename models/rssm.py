"""The recurrent state-space model of the zoo: PlaNet's RSSM with multimodal experts (MRSSM).

One class serves every learned zoo entry; ``ModelConfig.fusion`` picks the posterior:

- ``poe``: product of Gaussian experts, the transition prior as the prior expert and one expert
  per modality computed from its observation alone (the MRSSM, Tremblay et al.);
- ``concat``: one posterior network reading ``h_t`` and the concatenated encoder outputs
  (PlaNet's posterior with a multimodal encoder; the ``rssm-concat`` baseline).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from forestdata.models.config import IMAGE_MODALITIES, VECTOR_SIZES, ModelConfig
from forestdata.models.data import ModelInputs
from forestdata.models.distributions import control_velocities
from forestdata.models.networks import ConvDecoder, ConvEncoder, mlp
from torch import nn

#: The velocity features (the predicted quantities of the evaluation).
VELOCITY_MODALITIES: tuple[str, ...] = ("linear_velocity", "angular_velocity")


def previous_actions(action: torch.Tensor) -> torch.Tensor:
    """``a_{t-1}`` for every frame ``t`` of a ``(B, T, 2)`` window (zero at its first frame, as
    in ``MRSSM.filter``)."""
    return F.pad(action[:, :-1], (0, 0, 1, 0))


@dataclass
class Filtered:
    """Output of ``MRSSM.filter`` for ``T`` steps, each ``(B, T, ...)``."""

    beliefs: torch.Tensor  # h_t
    states: torch.Tensor  # s_t ~ q(s_t | O_<=t, a_<t)
    prior_mean: torch.Tensor  # p(s_t | h_t)
    prior_std: torch.Tensor
    post_mean: torch.Tensor  # q(s_t | O_<=t, a_<t)
    post_std: torch.Tensor


def fast_elu(x: torch.Tensor) -> torch.Tensor:
    """ELU (alpha 1) as ``relu(x) + exp(min(x, 0)) - 1``: on this project's CPUs about twice as
    fast as ``F.elu`` (whose ``expm1`` is not vectorised); equal to float32 rounding."""
    return torch.clamp(x, max=0.0).exp_().sub_(1.0).add_(torch.relu(x))


def fast_tanh(x: torch.Tensor) -> torch.Tensor:
    """``tanh(x) = 2 sigmoid(2x) - 1``, faster than ``torch.tanh`` on one CPU thread; equal to
    float32 rounding."""
    return torch.sigmoid(2.0 * x).mul_(2.0).sub_(1.0)


def fast_mlp(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """An ``mlp`` (``Linear`` / ``ELU`` layers) evaluated with ``addmm`` and ``fast_elu``."""
    for layer in net:
        if isinstance(layer, nn.Linear):
            x = torch.addmm(layer.bias, x, layer.weight.t())
        elif isinstance(layer, nn.ELU) and layer.alpha == 1.0:
            x = fast_elu(x)
        else:
            x = layer(x)
    return x


class MRSSM(nn.Module):
    """Multimodal recurrent state-space model.

    Time indices. Dataset frame ``t`` holds ``o_t`` measured over ``(t-dt, t]`` and the action
    ``a_t`` applied over ``[t, t+dt)``, so at step ``t``::

        h_t = GRU(h_{t-1}, f(s_{t-1}, a_{t-1}))                  deterministic belief
        p(s_t | h_t)            = N(prior_mean_t, prior_std_t)    transition prior
        q_i(s_t | o^i_t)        = N(mu_i, sigma_i)                expert of modality i
        q(s_t | O_<=t, a_<t)   ∝ p(s_t | h_t) * prod_{i present at t} q_i(s_t | o^i_t)
        p(o^i_t | h_t, s_t)                                       decoder of modality i
        velocity mean = kinematics(a_{t-1}) + g_i(h_t, s_t)       (model.command_residual)

        frame:     t-1                t                  t+1
        obs:     o_{t-1} ──► s_{t-1}  o_t ──► s_t
        belief:  h_{t-1} ────────────► h_t ──────────────► h_{t+1}
        action:          a_{t-1} ────┘          a_t ──────┘

    At the first step of a window ``(h_{-1}, s_{-1}, a_{-1})`` are zeros, so the first prior is
    a learned constant. Prediction from the posterior at ``t`` with actions ``a_t..a_{t+H-1}``
    gives the priors of ``t+1..t+H``; decoding them predicts the velocity features of frames
    ``t+1..t+H``.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.modalities = tuple(cfg.modalities)
        #: decoders that read ``a_{t-1}`` besides ``(h_t, s_t)`` (``model.decoder_action``)
        self.action_decoders = VELOCITY_MODALITIES if cfg.decoder_action else ()
        #: decoders that need ``a_{t-1}``: as an input, or for the command's kinematics they
        #: add to (``model.command_residual``)
        self.reads_action = (
            VELOCITY_MODALITIES if cfg.decoder_action or cfg.command_residual else ()
        )
        b, s, hid, emb = cfg.belief_size, cfg.state_size, cfg.hidden_size, cfg.embedding_size
        self.state_action = nn.Sequential(nn.Linear(s + 2, hid), nn.ELU())  # f(s, a)
        self.gru = nn.GRUCell(hid, b)
        self.prior_net = mlp(b, hid, 2 * s, layers=1)
        self.encoders = nn.ModuleDict()
        self.decoders = nn.ModuleDict()
        embed_sizes = {}
        for m in self.modalities:
            if m in IMAGE_MODALITIES:
                channels = 4 if m == "lidar" else 3  # the heightmap carries its mask channel
                self.encoders[m] = ConvEncoder(channels, cfg.image_size, cfg.conv_depth, emb)
                self.decoders[m] = ConvDecoder(
                    b + s, 3, cfg.image_size, cfg.conv_depth, cfg.decoder_upsample
                )
                embed_sizes[m] = emb
            else:
                self.encoders[m] = nn.Sequential(mlp(VECTOR_SIZES[m], hid, hid, layers=1), nn.ELU())
                extra = 2 if m in self.action_decoders else 0
                self.decoders[m] = mlp(b + s + extra, hid, VECTOR_SIZES[m], layers=2)
                embed_sizes[m] = hid
        if cfg.fusion == "poe":
            reads = b if cfg.expert_belief else 0  # model.expert_belief: q_i(s_t | h_t, o^i_t)
            self.experts = nn.ModuleDict(
                {m: mlp(reads + embed_sizes[m], hid, 2 * s, layers=1) for m in self.modalities}
            )
        else:
            self.posterior_net = mlp(b + sum(embed_sizes.values()), hid, 2 * s, layers=1)
        # Kendall & Cipolla's learned log-weight of the quaternion loss
        self.quaternion_log_weight = nn.Parameter(torch.tensor(float(cfg.kendall_init)))
        # learned log sigma_i of the vector likelihoods (model.learn_obs_std), normalised units;
        # with model.optimal_obs_std not trained: the last batch's reconstruction sigma_i
        self.obs_log_std = nn.ParameterDict(
            {
                m: nn.Parameter(torch.zeros(()), requires_grad=not cfg.optimal_obs_std)
                for m in self.modalities
                if cfg.learn_obs_std
                and m in VECTOR_SIZES
                and (m != "angular_velocity" or cfg.rotation_likelihood == "gaussian")
            }
        )
        # the quaternion decoder's output is scaled by the training statistics of the feature
        self.register_buffer("quat_mean", torch.tensor([1.0, 0.0, 0.0, 0.0]))
        self.register_buffer("quat_std", torch.ones(4))
        if cfg.command_residual:  # the statistics that map a normalised command to m/s, rad/s
            # and the command's linear velocity to the normalised linear velocity
            for name, size in (("action", 2), ("linear", 3)):
                self.register_buffer(f"{name}_mean", torch.zeros(size))
                self.register_buffer(f"{name}_std", torch.ones(size))

    def set_quaternion_statistics(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Scale of the ``angular_velocity`` decoder: ``q = mean + std * output``."""
        self.quat_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.quat_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def set_statistics(self, stats: dict[str, dict]) -> None:
        """The training statistics the decoders scale by (a ``Normalizer``'s ``stats``):
        the quaternion's, and with ``model.command_residual`` the action's and the linear
        velocity's."""
        q = stats["angular_velocity"]
        self.set_quaternion_statistics(torch.as_tensor(q["mean"]), torch.as_tensor(q["std"]))
        if self.cfg.command_residual:
            for name, key in (("action", "action"), ("linear", "linear_velocity")):
                getattr(self, f"{name}_mean").copy_(torch.as_tensor(stats[key]["mean"]))
                getattr(self, f"{name}_std").copy_(torch.as_tensor(stats[key]["std"]))

    def rotation_scale(self) -> torch.Tensor:
        """The unit of the ``gaussian`` rotation likelihood: the RMS of the quaternion
        components' training stds (``model.rotation_likelihood``)."""
        return self.quat_std.pow(2).mean().sqrt()

    def command_kinematics(self, modality: str, actions: torch.Tensor) -> torch.Tensor:
        """What ``control`` predicts for ``modality`` from normalised commands ``(..., 2)``:
        the normalised linear velocity ``(a_lin, 0, 0)`` ``(..., 3)`` or the rotation
        quaternion ``yaw(a_ang * dt)`` ``(..., 4)`` (``model.command_residual``)."""
        lin, quat = control_velocities(actions * self.action_std + self.action_mean)
        if modality == "linear_velocity":
            return (lin - self.linear_mean) / self.linear_std
        return quat

    # -- pieces -----------------------------------------------------------------------------
    def _gaussian(
        self, x: torch.Tensor, min_std: float | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = x.chunk(2, dim=-1)
        return mean, F.softplus(raw) + (self.cfg.min_std if min_std is None else min_std)

    def transition(
        self, belief: torch.Tensor, state: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``h_t = GRU(h_{t-1}, f(s_{t-1}, a_{t-1}))`` and the prior ``p(s_t | h_t)``.

        Returns ``(h_t, prior_mean, prior_std)``; inputs ``(N, belief)``, ``(N, state)``,
        ``(N, 2)`` normalised action.
        """
        h = self.gru(self.state_action(torch.cat([state, action], -1)), belief)
        mean, std = self._gaussian(self.prior_net(h))
        return h, mean, std

    def embed(self, obs: dict[str, torch.Tensor], chunk: int = 4096) -> dict[str, torch.Tensor]:
        """Encoder features of every modality for all ``(B, T)`` frames, batched outside the
        recurrence (``chunk`` frames per pass, which bounds memory on long episodes)."""
        out = {}
        for m in self.modalities:
            x = obs[m]
            b, t = x.shape[:2]
            flat = x.reshape(b * t, *x.shape[2:])
            feats = [self.encoders[m](flat[i : i + chunk]) for i in range(0, b * t, chunk)]
            out[m] = torch.cat(feats).view(b, t, -1)
        return out

    def expert_params(
        self, embeddings: dict[str, torch.Tensor], beliefs: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu_i, sigma_i)`` of every modality expert: ``(M, ..., state)`` each (``poe``),
        from ``(..., embedding)`` features; ``beliefs`` ``h_t`` ``(..., belief)`` are read
        beside them when ``model.expert_belief`` (required then)."""
        if self.cfg.expert_belief and beliefs is None:
            raise ValueError("the experts read h_t (model.expert_belief): pass the beliefs")
        means, stds = [], []
        for m in self.modalities:
            x = (
                embeddings[m]
                if not self.cfg.expert_belief
                else torch.cat([beliefs, embeddings[m]], -1)
            )
            mu, sd = self._gaussian(self.experts[m](x), self.cfg.expert_min_std)
            means.append(mu)
            stds.append(sd)
        return torch.stack(means), torch.stack(stds)

    def initial(self, batch: int, device: torch.device | str) -> tuple[torch.Tensor, torch.Tensor]:
        """``(h_{-1}, s_{-1})`` = zeros."""
        return (
            torch.zeros(batch, self.cfg.belief_size, device=device),
            torch.zeros(batch, self.cfg.state_size, device=device),
        )

    # -- filtering ---------------------------------------------------------------------------
    def filter(
        self,
        inputs: ModelInputs,
        mask: torch.Tensor | None = None,
        embeddings: dict[str, torch.Tensor] | None = None,
        start: tuple[torch.Tensor, torch.Tensor] | None = None,
        sample: bool = True,
        previous_action: torch.Tensor | None = None,
    ) -> Filtered:
        """Posterior filtering over a window: ``q(s_t | O_<=t, a_<t)`` for ``t = 0..T-1``.

        ``mask`` ``(B, T, M)`` bool says which experts are fused at each step (default: the
        inputs' availability). A masked-out expert never enters the posterior (its encoder
        output, computed in the batched pass, is discarded), so its values are never used.
        ``start`` is ``(h_{-1}, s_{-1})`` (default zeros) and ``previous_action`` the
        normalised ``a_{-1}`` ``(B, 2)`` (default zero): with both, filtering a sequence in
        pieces gives what filtering it at once gives.
        ``sample``: draw ``s_t`` from the posterior (training) or take its
        mean (evaluation).
        """
        mask = inputs.available if mask is None else mask
        if embeddings is None:
            embeddings = self.embed(inputs.obs)
        b, t = mask.shape[:2]
        device = mask.device
        presence = mask.permute(2, 0, 1).unsqueeze(-1)  # (M, B, T, 1)
        if self.cfg.fusion == "poe" and not self.cfg.expert_belief:
            # the experts do not depend on the recurrence: their summed precision and
            # precision-weighted mean over the present modalities are computed for every frame
            # at once; each step then adds the prior expert (product_of_experts, split in two)
            e_mean, e_std = self.expert_params(embeddings)  # (M, B, T, S)
            e_prec = e_std.pow(-2) * presence.to(e_std.dtype)
            e_prec_sum = e_prec.sum(0)  # (B, T, S)
            e_weighted = (e_prec * e_mean).sum(0)  # (B, T, S)
        elif self.cfg.fusion == "concat":
            concat = torch.cat(
                [embeddings[m] * mask[..., j : j + 1] for j, m in enumerate(self.modalities)], -1
            )
        h, s = self.initial(b, device) if start is None else start
        a_prev = torch.zeros(b, 2, device=device) if previous_action is None else previous_action
        out: dict[str, list[torch.Tensor]] = {k: [] for k in Filtered.__dataclass_fields__}
        for k in range(t):
            h, p_mean, p_std = self.transition(h, s, a_prev)
            if self.cfg.fusion == "poe":
                if self.cfg.expert_belief:  # the experts of step k read h_k
                    step_emb = {m: e[:, k] for m, e in embeddings.items()}
                    k_mean, k_std = self.expert_params(step_emb, h)  # (M, B, S)
                    k_prec = k_std.pow(-2) * presence[:, :, k].to(k_std.dtype)
                    e_prec_k, e_weighted_k = k_prec.sum(0), (k_prec * k_mean).sum(0)
                else:
                    e_prec_k, e_weighted_k = e_prec_sum[:, k], e_weighted[:, k]
                p_prec = p_std.pow(-2)
                precision = p_prec + e_prec_k
                q_mean = (p_prec * p_mean + e_weighted_k) / precision
                q_std = precision.rsqrt()
            else:
                q_mean, q_std = self._gaussian(self.posterior_net(torch.cat([h, concat[:, k]], -1)))
            s = q_mean + q_std * torch.randn_like(q_std) if sample else q_mean
            for name, v in zip(out, (h, s, p_mean, p_std, q_mean, q_std), strict=True):
                out[name].append(v)
            a_prev = inputs.action[:, k]
        return Filtered(**{k: torch.stack(v, 1) for k, v in out.items()})

    # -- prediction --------------------------------------------------------------------------
    def imagine(
        self,
        belief: torch.Tensor,
        state: torch.Tensor,
        actions: torch.Tensor,
        sample: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Roll the prior open-loop from ``(h_t, s_t)`` ``(N, ...)`` with normalised actions
        ``a_t..a_{t+H-1}`` ``(N, H, 2)``. Returns ``(h, s)`` of steps ``t+1..t+H``: ``(N, H, .)``;
        ``s`` is the prior mean unless ``sample``."""
        hs, ss = [], []
        h, s = belief, state
        for k in range(actions.shape[1]):
            h, mean, std = self.transition(h, s, actions[:, k])
            s = mean + std * torch.randn_like(std) if sample else mean
            hs.append(h)
            ss.append(s)
        return torch.stack(hs, 1), torch.stack(ss, 1)

    def rollout(
        self,
        belief: torch.Tensor,
        state: torch.Tensor,
        actions: torch.Tensor,
        noise: torch.Tensor | None = None,
        decode: tuple[str, ...] = (),
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``imagine`` and ``decode`` for inference (no autograd; ``fast_transition``).

        Returns the features ``[h, s]`` of steps ``t+1..t+H`` ``(N, H, belief + state)``
        (for ``decode_features``) and the ``decode`` modalities' means ``(N, H, ...)``, decoded
        step by step (each step's ``N`` rows stay in the CPU's caches). ``noise``
        ``(H, N, state)``: standard normal draws, ``s = mean + std * noise`` at each step (a
        prior sample); ``None``: the prior mean."""
        n, horizon = actions.shape[:2]
        w_sa, b_sa = self.state_action[0].weight, self.state_action[0].bias
        s_size = state.shape[-1]
        # the action's share of f(s, a) for every step at once, time-major (H, N, hidden)
        act_part = torch.addmm(b_sa, actions.transpose(0, 1).reshape(-1, 2), w_sa[:, s_size:].t())
        act_part = act_part.view(horizon, n, -1)
        w_s = w_sa[:, :s_size].t()
        feat = torch.empty(n, horizon, belief.shape[-1] + s_size, device=belief.device)
        steps: dict[str, list[torch.Tensor]] = {m: [] for m in decode}
        h, s = belief, state
        for k in range(horizon):
            h, mean, std = self.fast_transition(h, torch.addmm(act_part[k], s, w_s), noise is None)
            s = mean if noise is None else torch.addcmul(mean, std, noise[k])
            step = torch.cat([h, s], -1)[:, None]  # (N, 1, belief + state)
            feat[:, k : k + 1] = step
            for m, y in self.decode_features(step, decode, actions[:, k : k + 1], True).items():
                steps[m].append(y)
        return feat, {m: torch.cat(v, 1) for m, v in steps.items()}

    def fast_transition(
        self, belief: torch.Tensor, pre_activation: torch.Tensor, mean_only: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``transition`` from the pre-activation of ``f(s, a)`` (``W [s, a] + b``), with the
        GRU cell written out (PyTorch's gate order r, z, n) and the CPU-fast ``fast_elu`` /
        ``fast_tanh``. ``mean_only``: the prior's std is not computed (``None``)."""
        x = fast_elu(pre_activation)
        gru = self.gru
        gi = torch.addmm(gru.bias_ih, x, gru.weight_ih.t())
        gh = torch.addmm(gru.bias_hh, belief, gru.weight_hh.t())
        b = belief.shape[-1]
        rz = torch.sigmoid(gi[:, : 2 * b] + gh[:, : 2 * b])
        r, z = rz[:, :b], rz[:, b:]
        cand = fast_tanh(torch.addcmul(gi[:, 2 * b :], r, gh[:, 2 * b :]))
        h = torch.addcmul(cand, z, belief - cand)  # (1 - z) * n + z * h
        first, _, last = self.prior_net
        hidden = fast_elu(torch.addmm(first.bias, h, first.weight.t()))
        s = self.cfg.state_size
        if mean_only:
            return h, torch.addmm(last.bias[:s], hidden, last.weight[:s].t()), None
        mean, std = self._gaussian(torch.addmm(last.bias, hidden, last.weight.t()))
        return h, mean, std

    def decode(
        self,
        beliefs: torch.Tensor,
        states: torch.Tensor,
        modalities: tuple[str, ...] | None = None,
        actions: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Means of ``p(o^i_t | h_t, s_t)`` for ``(B, T, .)`` beliefs and states, in model space
        (normalised; ``angular_velocity`` is a quaternion ``mean + std * output``, not unit-norm:
        normalise it to use it). ``actions`` ``(B, T, 2)``: the normalised action that entered
        each step, ``a_{t-1}`` for frame ``t`` (``previous_actions`` of a filtered window, the
        rolled actions of ``imagine``); needed by the decoders in ``reads_action``."""
        return self.decode_features(torch.cat([beliefs, states], -1), modalities, actions)

    def decode_features(
        self,
        feat: torch.Tensor,
        modalities: tuple[str, ...] | None = None,
        actions: torch.Tensor | None = None,
        fast: bool = False,
    ) -> dict[str, torch.Tensor]:
        """``decode`` from the features ``[h_t, s_t]`` ``(B, T, belief + state)``; ``fast``:
        the vector decoders through ``fast_mlp`` (inference)."""
        b, t = feat.shape[:2]
        out = {}
        for m in self.modalities if modalities is None else modalities:
            x = feat
            if m in self.reads_action and actions is None:
                raise ValueError(
                    f"the {m} decoder reads a_(t-1) (model.decoder_action, command_residual)"
                )
            if m in self.action_decoders:
                x = torch.cat([feat, actions], -1)
            dec = self.decoders[m]
            x = x.reshape(b * t, -1)
            y = fast_mlp(dec, x) if fast and isinstance(dec, nn.Sequential) else dec(x)
            y = y.view(b, t, *y.shape[1:])
            if m == "angular_velocity":
                base = self.quat_mean
                if self.cfg.command_residual:
                    base = self.command_kinematics(m, actions)
                y = base + self.quat_std * y
            elif m == "linear_velocity" and self.cfg.command_residual:
                y = self.command_kinematics(m, actions) + y
            out[m] = y
        return out
