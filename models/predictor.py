"""Inference API: load a trained model, filter a sequence to a state, predict futures.

    from forestdata.models import load_model
    model = load_model("runs/mrssm-newelbo")          # the folder ``forestdata train`` wrote,
    model = load_model("owner/name")                  # or a hub model repository
    state = model.filter(window, modalities=("camera",))  # window: loader layout, (T, ...)
    out = model.predict(state, actions)               # actions (N, H, 2): N candidate sequences
    out["linear_velocity"]   # (N, H, 3) m/s, base frame, frames t+1..t+H
    out["angular_velocity"]  # (N, H, 4) unit quaternions, relative rotation per step
    draws = model.predict(state, actions, samples=8, seed=0)  # K = 8 prior samples:
    draws["linear_velocity"]  # (8, N, H, 3); predict_poses(..., samples=8) (8, N, H, 3 / 4)

Time indices: ``filter`` ends at the last frame ``t`` of the window; ``actions[:, k]`` is
``a_{t+k}`` (applied over ``[t+k, t+k+1)``), so ``out[..][:, k]`` is the feature of frame
``t+k+1``.

On disk and on the hub (huggingface_hub's ``ModelHubMixin``: ``DynamicsModel.from_pretrained``
a folder or repo id, ``save_pretrained``, ``push_to_hub``), a model is ``model.safetensors``
(the weights), ``config.json`` (``Config``), ``normalization.json``, ``meta.json`` and the
model card ``README.md``.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch
from forestdata.models.baselines import action_windows
from forestdata.models.config import Config
from forestdata.models.data import ModelInputs, Normalizer, collate, prepare_inputs
from forestdata.models.distributions import integrate_poses, quaternion_normalize
from forestdata.models.folder import (
    CONFIG_FILE,
    HUB_TAGS,
    LEGACY_WEIGHTS_FILE,
    LIBRARY_NAME,
    MODEL_LICENSE,
    PIPELINE_TAG,
    PUBLISHED_FILES,
    STATS_FILE,
    WEIGHTS_FILE,
    load_weights,
    pick_device,
    save_weights,
)
from forestdata.models.protocol import META_FILE, OnlineModel, Predictor, TrainOptions
from forestdata.models.rssm import MRSSM, Filtered
from huggingface_hub import ModelHubMixin

from forestdata import hub
from forestdata.errors import InputError
from forestdata.schema import DT

if TYPE_CHECKING:
    from forestdata.models.protocol import ZooEntry

    from forestdata.loader import ForestDataset


@dataclass
class LatentState:
    """The filtered state at frame ``t``: ``h_t`` ``(B, belief)`` and ``s_t`` ``(B, state)``
    (the posterior's mean); ``state_std``: the posterior's std of ``s_t``, which a sampled
    prediction draws the start from (``None``: the start is the mean)."""

    belief: torch.Tensor
    state: torch.Tensor
    state_std: torch.Tensor | None = None


class DynamicsModel(
    ModelHubMixin,
    Predictor,
    library_name=LIBRARY_NAME,
    license=MODEL_LICENSE,
    pipeline_tag=PIPELINE_TAG,
    tags=list(HUB_TAGS),
):
    """A trained RSSM / MRSSM with its normalisation, ready for filtering and prediction: the
    zoo's ``Predictor`` of every ``MRSSM`` entry (trained by ``rssm_train.train_rssm``).

    ``folder``: the trained folder it was loaded from, whose card, meta and curves
    ``save_pretrained`` publishes with it."""

    seeded: ClassVar[bool] = True  # weights and batches drawn from ``train.seed``
    can_sample: ClassVar[bool] = True  # prior samples (``sample_episode``)

    def __init__(
        self,
        model: MRSSM,
        normalizer: Normalizer,
        config: Config,
        name: str = "model",
        device: torch.device | str = "cpu",
        folder: Path | None = None,
    ) -> None:
        self.device = torch.device(device)
        self.folder = folder
        self.model = model.to(self.device).eval()
        self.normalizer = normalizer
        self.config = config
        self.name = name
        self.required: tuple[str, ...] = (
            tuple(config.model.modalities) if config.model.fusion == "concat" else ()
        )
        self.ablation = config.model.fusion == "poe"
        self.modalities: tuple[str, ...] = tuple(model.modalities)

    # -- inputs ------------------------------------------------------------------------------
    def inputs(self, window: dict, modalities: tuple[str, ...] | None = None) -> ModelInputs:
        """Model inputs of a window (``(T, ...)`` or batched ``(B, T, ...)``), with the
        availability restricted to ``modalities`` (default: all the model knows)."""
        if window["action"].dim() == 2:
            window = collate([window])
        inp = prepare_inputs(
            window,
            self.normalizer,
            self.model.modalities,
            self.config.model.image_size,
            self.device,
        )
        if modalities is not None:
            missing = set(self.model.modalities) - set(modalities)
            if missing and self.config.model.fusion == "concat":
                raise InputError(
                    f"{self.name}: concatenation fusion needs all of {self.model.modalities}; "
                    f"{sorted(missing)} removed"
                )
            keep = torch.tensor(
                [m in modalities for m in self.model.modalities], device=self.device
            )
            inp.available = inp.available & keep
        return inp

    # -- filtering ---------------------------------------------------------------------------
    @torch.no_grad()
    def filter_sequence(self, window: dict, modalities: tuple[str, ...] | None = None) -> Filtered:
        """Posterior means at every frame of the window (``(B, T, ...)``)."""
        inp = self.inputs(window, modalities)
        return self.model.filter(inp, sample=False)

    @torch.no_grad()
    def filter(self, window: dict, modalities: tuple[str, ...] | None = None) -> LatentState:
        """Filter a sequence under a modality subset to the state at its last frame."""
        f = self.filter_sequence(window, modalities)
        return LatentState(f.beliefs[:, -1], f.states[:, -1])

    # -- prediction --------------------------------------------------------------------------
    @torch.no_grad()
    def predict(
        self,
        state: LatentState,
        actions: torch.Tensor,
        images: bool = False,
        samples: int | None = None,
        seed: int | torch.Generator | None = None,
        observation_noise: bool = False,
    ) -> dict[str, torch.Tensor]:
        """Predict ``H`` steps for ``N`` candidate action sequences at once.

        ``actions``: ``(N, H, 2)`` (or ``(H, 2)``) raw commands ``[m/s, rad/s]``; a state of
        batch 1 is shared by all candidates. Returns ``linear_velocity`` ``(N, H, 3)`` m/s,
        ``angular_velocity`` ``(N, H, 4)`` unit quaternions and, with ``images``, ``camera``
        ``(N, H, 3, S, S)`` in [0, 1] and ``lidar`` ``(N, H, 3, S, S)`` in dataset units
        (for the modalities the model has).

        ``samples=K``: ``K`` draws of the prior ``p(s_t | h_t)`` at every imagined step per
        candidate, the start ``s_t`` drawn from the posterior when ``state.state_std`` is
        given (else the given mean; ``sample_episode`` gives it), every
        output with a leading sample axis ``(K, N, H, ...)``; ``None``: the prior means (one
        roll-out). ``seed``: an int (a fresh generator) or a ``torch.Generator``; ``None``:
        torch's global generator. ``observation_noise``: add the decoder's learned Gaussian
        noise (``obs_log_std``, floored at ``obs_min_std``) to ``linear_velocity``'s samples;
        the quaternion decoder has no likelihood scale, so rotations stay decoder means.
        """
        actions = torch.as_tensor(actions, dtype=torch.float32, device=self.device)
        if actions.dim() == 2:
            actions = actions[None]
        if samples is not None and (int(samples) != samples or samples < 1):
            raise ValueError(f"{self.name}: samples must be a positive integer, not {samples!r}")
        n, horizon = actions.shape[:2]
        k = 1 if samples is None else int(samples)
        h, s = state.belief.to(self.device), state.state.to(self.device)
        std = None if state.state_std is None else state.state_std.to(self.device)
        if h.shape[0] == 1 and n > 1:
            h, s = h.expand(n, -1), s.expand(n, -1)
            std = None if std is None else std.expand(n, -1)
        actions = self.normalizer.normalize("action", actions)
        gen = torch.Generator(self.device).manual_seed(seed) if isinstance(seed, int) else seed
        noise = None
        if samples is not None:  # rows sample-major: row i * N + j is sample i of candidate j
            size = (horizon, k * n, self.config.model.state_size)
            noise = torch.randn(size, generator=gen, device=self.device)
        wanted = self._decoded(images)
        # one sample of every candidate per roll-out: N rows at a time stay in the CPU's caches
        blocks = []
        for i in range(k):
            block_noise = None if noise is None else noise[:, i * n : (i + 1) * n]
            start = s
            if samples is not None and std is not None:  # s_t drawn from the posterior
                start = s + std * torch.randn(s.shape, generator=gen, device=self.device)
            vectors = tuple(m for m in wanted if m not in ("camera", "lidar"))
            feat, dec = self.model.rollout(h, start, actions, block_noise, vectors)
            images_ = tuple(m for m in wanted if m in ("camera", "lidar"))
            blocks.append({**dec, **self.model.decode_features(feat, images_, actions)})
        dec = {m: torch.cat([b[m] for b in blocks]) for m in wanted}
        lin = dec["linear_velocity"]
        if (
            observation_noise
            and samples is not None
            and "linear_velocity" in self.model.obs_log_std
        ):
            floor = math.log(self.config.model.obs_min_std)
            sigma = self.model.obs_log_std["linear_velocity"].clamp_min(floor).exp()
            lin = lin + sigma * torch.randn(lin.shape, generator=gen, device=self.device)
        out = {
            "linear_velocity": self.normalizer.denormalize("linear_velocity", lin),
            "angular_velocity": quaternion_normalize(dec["angular_velocity"]),
        }
        for m in ("camera", "lidar"):
            if m in dec:
                out[m] = self.normalizer.denormalize(m, dec[m])
        if samples is None:
            return out
        return {m: v.view(k, n, *v.shape[1:]) for m, v in out.items()}

    def _decoded(self, images: bool) -> tuple[str, ...]:
        """The decoders ``predict`` runs: both velocities, and the images with ``images``."""
        wanted = [m for m in ("linear_velocity", "angular_velocity") if m in self.model.modalities]
        if images:
            wanted += [m for m in ("camera", "lidar") if m in self.model.modalities]
        if "linear_velocity" not in wanted or "angular_velocity" not in wanted:
            raise ValueError(f"{self.name}: the model does not decode both velocities")
        return tuple(wanted)

    @torch.no_grad()
    def predict_poses(
        self,
        state: LatentState,
        actions: torch.Tensor,
        position: torch.Tensor,
        orientation: torch.Tensor,
        samples: int | None = None,
        seed: int | torch.Generator | None = None,
        observation_noise: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predicted map-frame poses at ``t+1..t+H`` from the pose at ``t`` (``(3,)``/``(4,)``
        or ``(N, .)``): positions ``(N, H, 3)`` m, orientations ``(N, H, 4)``; with
        ``samples=K`` (see ``predict``) ``(K, N, H, 3)`` and ``(K, N, H, 4)``."""
        out = self.predict(state, actions, False, samples, seed, observation_noise)
        lin, rot = out["linear_velocity"], out["angular_velocity"]
        k = 1 if samples is None else lin.shape[0]
        n, horizon = lin.shape[-3], lin.shape[-2]
        p = torch.as_tensor(position, dtype=torch.float32, device=self.device).expand(n, 3)
        q = torch.as_tensor(orientation, dtype=torch.float32, device=self.device).expand(n, 4)
        pos, ori = integrate_poses(
            p.repeat(k, 1), q.repeat(k, 1), lin.reshape(k * n, horizon, 3),
            rot.reshape(k * n, horizon, 4), DT,
        )  # fmt: skip
        if samples is None:
            return pos, ori
        return pos.view(k, n, horizon, 3), ori.view(k, n, horizon, 4)

    @torch.no_grad()
    def predict_episode(
        self,
        window: dict,
        condition: tuple[str, ...],
        starts: np.ndarray,
        horizon: int,
        chunk: int = 1024,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The evaluator's interface (see ``baselines``): filter the whole episode once with the
        condition's modalities, then roll the prior from the posterior at every start ``t``."""
        return self._episode(window, condition, starts, horizon, chunk, None, None)

    @torch.no_grad()
    def sample_episode(
        self,
        window: dict,
        condition: tuple[str, ...],
        starts: np.ndarray,
        horizon: int,
        samples: int,
        seed: int = 0,
        chunk: int = 1024,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``predict_episode`` with ``samples`` prior draws per start (``predict``): velocities
        ``(K, S, H, 3)`` m/s and rotations ``(K, S, H, 4)``; ``seed`` fixes the draws."""
        gen = torch.Generator(self.device).manual_seed(seed)
        rows = max(1, chunk // samples)
        return self._episode(window, condition, starts, horizon, rows, samples, gen)

    def _episode(
        self,
        window: dict,
        condition: tuple[str, ...],
        starts: np.ndarray,
        horizon: int,
        chunk: int,
        samples: int | None,
        gen: torch.Generator | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Filter the episode once, then ``predict`` from the posterior at the starts, ``chunk``
        starts per call; the results concatenated along the start axis."""
        f = self.filter_sequence(window, condition)
        starts_t = torch.as_tensor(starts, device=self.device)
        actions = action_windows(window["action"].float().to(self.device), starts, horizon)
        lins, rots = [], []
        for i in range(0, len(starts), chunk):
            sl = slice(i, i + chunk)
            idx = starts_t[sl]
            std = None if samples is None else f.post_std[0, idx]
            st = LatentState(f.beliefs[0, idx], f.states[0, idx], std)
            out = self.predict(st, actions[sl], samples=samples, seed=gen)
            lins.append(out["linear_velocity"].cpu())
            rots.append(out["angular_velocity"].cpu())
        axis = 0 if samples is None else 1
        return torch.cat(lins, axis), torch.cat(rots, axis)

    def online(self, condition: tuple[str, ...]) -> OnlineModel:
        return RSSMOnline(self, condition)

    # -- the zoo protocol (class side) --------------------------------------------------------
    @classmethod
    def train_folder(
        cls, entry: ZooEntry, data: str | Path | ForestDataset, out: Path, options: TrainOptions
    ) -> Path:
        """Train ``entry``'s ``MRSSM`` (``rssm_train.train_rssm``: checkpoints, resume, curves,
        card)."""
        from forestdata.models.rssm_train import train_rssm

        return train_rssm(entry, data, out, options)

    @classmethod
    def load_folder(cls, folder: str | Path | None, device: str = "auto") -> DynamicsModel:
        """A trained folder, or a hub repo id (``load_model``)."""
        if folder is None:
            raise FileNotFoundError("an RSSM entry needs its trained folder")
        return load_model(folder, device)

    @classmethod
    def is_trained(cls, folder: Path, steps: int | None = None) -> bool:
        """A finished run (``meta.json``) with at least ``steps`` steps when given."""
        meta = Path(folder) / META_FILE
        return meta.is_file() and (
            steps is None or json.loads(meta.read_text())["steps_done"] >= steps
        )

    @classmethod
    def training_cost(cls, settings: dict[str, Any]) -> int:
        """The objectives with a sub-sampled filter (``mvae``, ``newelbo``: two filters a batch,
        about 0.6 s a step on one core with the study preset) above a single filter (0.4 s)."""
        return 2 if settings.get("model.objective") in ("mvae", "newelbo") else 1

    @classmethod
    def write_results(cls, folder: Path, markdown: str) -> None:
        """Into the results section of the folder's model card (``rssm_train.write_model_card``)."""
        from forestdata.models.rssm_train import write_model_card

        write_model_card(folder, results=markdown)

    # -- loading and saving ------------------------------------------------------------------
    @classmethod
    def load(cls, folder: str | Path, device: str = "auto") -> DynamicsModel:
        """Load the model that ``forestdata train`` wrote into ``folder``."""
        folder = Path(folder)
        missing = [f for f in (CONFIG_FILE, STATS_FILE, WEIGHTS_FILE) if not (folder / f).is_file()]
        if WEIGHTS_FILE in missing and (folder / LEGACY_WEIGHTS_FILE).is_file():
            missing.remove(WEIGHTS_FILE)
        if missing:
            raise FileNotFoundError(f"{folder}: no {missing[0]}; is this a trained model folder?")
        config = Config.from_dict(json.loads((folder / CONFIG_FILE).read_text()))
        meta = (
            json.loads((folder / META_FILE).read_text()) if (folder / META_FILE).is_file() else {}
        )
        dev = pick_device(device)
        model = MRSSM(config.model)
        load_weights(model, folder, dev)
        stats = Normalizer.load(folder / STATS_FILE)
        return cls(model, stats, config, meta.get("model", "model"), dev, folder)

    def _save_pretrained(self, save_directory: Path) -> None:
        """``ModelHubMixin``: weights, config and statistics from this object; card, meta and
        curves copied from the trained folder (without one, the mixin writes a default card)."""
        save_weights(self.model, save_directory)
        (save_directory / CONFIG_FILE).write_text(json.dumps(self.config.to_dict(), indent=1))
        self.normalizer.save(save_directory / STATS_FILE)
        for f in PUBLISHED_FILES if self.folder is not None else ():
            if (self.folder / f).is_file():
                shutil.copyfile(self.folder / f, save_directory / f)

    @classmethod
    def _from_pretrained(
        cls,
        *,
        model_id: str,
        revision: str | None,
        cache_dir: str | Path | None,
        force_download: bool,
        proxies: dict | None,
        resume_download: bool | None,
        local_files_only: bool,
        token: str | bool | None,
        device: str = "auto",
        **config_values: Any,
    ) -> DynamicsModel:
        """``ModelHubMixin``: a local folder, or the hub repository's files (through the hub
        cache). ``config_values`` (what the mixin read from ``config.json``) are read again
        by ``load``."""
        if Path(model_id).is_dir():
            return cls.load(model_id, device)
        folder = hub.snapshot(
            model_id,
            "model",
            revision=revision,
            cache_dir=cache_dir,
            force_download=force_download,
            proxies=proxies,
            local_files_only=local_files_only,
            token=token,
            allow_patterns=[CONFIG_FILE, STATS_FILE, WEIGHTS_FILE, *PUBLISHED_FILES],
        )
        return cls.load(folder, device)


class RSSMOnline(OnlineModel):
    """An RSSM online: the filter runs on as frames come (its state and last action kept, so
    observing frames in pieces gives the state of filtering them at once); a rollout is the
    prior's mean from the newest state (``DynamicsModel.predict``)."""

    def __init__(self, model: DynamicsModel, condition: tuple[str, ...]) -> None:
        self.model, self.condition = model, condition
        self.state: LatentState | None = None
        self.previous_action: torch.Tensor | None = None  # normalised a_{t}, (1, 2)

    @torch.no_grad()
    def observe(self, window: dict) -> None:
        inp = self.model.inputs(window, self.condition)
        start = None if self.state is None else (self.state.belief, self.state.state)
        f = self.model.model.filter(
            inp, start=start, sample=False, previous_action=self.previous_action
        )
        self.state = LatentState(f.beliefs[:, -1], f.states[:, -1])
        self.previous_action = inp.action[:, -1]

    def rollout(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.state is None:
            raise InputError(f"{self.model.name}: no frame observed yet")
        out = self.model.predict(self.state, actions)
        return out["linear_velocity"], out["angular_velocity"]


def load_model(folder: str | Path, device: str = "auto") -> DynamicsModel:
    """Load a trained model in one call: a folder (``DynamicsModel.load``), or, when no such
    folder exists, a hub repo id ``owner/name`` (``DynamicsModel.from_pretrained``)."""
    if Path(folder).exists() or not hub.is_repo_id(folder):
        return DynamicsModel.load(folder, device)
    return DynamicsModel.from_pretrained(str(folder), device=device)


# --- publishing ----------------------------------------------------------------------------


def is_model_folder(folder: str | Path) -> bool:
    """A folder that ``forestdata train`` wrote for a learned RSSM / MRSSM entry."""
    folder = Path(folder)
    weights = (folder / WEIGHTS_FILE).is_file() or (folder / LEGACY_WEIGHTS_FILE).is_file()
    return (folder / CONFIG_FILE).is_file() and weights


def push_model(folder: str | Path, repo_id: str, private: bool = False) -> str:
    """Upload the trained model ``folder`` to the hub model repository ``repo_id`` through
    ``ModelHubMixin.push_to_hub`` (the files of ``DynamicsModel.save_pretrained``)."""
    hub.check_repo_id(repo_id)
    if not is_model_folder(folder):
        raise FileNotFoundError(
            f"{folder}: not a trained model folder (config.json and model.safetensors); only "
            "learned RSSM / MRSSM entries are published this way"
        )
    model = DynamicsModel.load(folder, device="cpu")
    hub.hub_call(repo_id, model.push_to_hub, repo_id, private=private)
    return f"https://huggingface.co/{repo_id}"
