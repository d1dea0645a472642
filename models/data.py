"""From loader windows to model inputs: normalisation, availability masks, image pooling.

A window (``forestdata.loader``'s ``windows`` item, batched) is a dict of tensors ``(B, T, ...)``:
``action`` (2), ``linear_velocity`` (3), ``angular_velocity`` (4, quaternion w,x,y,z),
``accelerometer`` (3), ``lidar`` (3, n, n), ``lidar_mask`` (n, n) bool, ``camera`` (3, H, W)
in [0, 1], the velocity labels ``linear_velocity_label`` (3), ``angular_velocity_label`` (4)
(the reconstruction targets of the two velocities: the inputs are causal, the labels smoothed;
a window without them uses the inputs), ``available`` (5) bool in ``MODALITY_NAMES`` order,
``pose_position`` (3), ``pose_orientation`` (4), ``pose_valid`` () bool, ``pose_segment`` () int64.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from forestdata.models.config import IMAGE_MODALITIES, MODALITY_NAMES

from forestdata.schema import LABEL_KEYS

#: Names with normalisation statistics (loader ``stats`` names).
STAT_NAMES: tuple[str, ...] = ("action", *MODALITY_NAMES)
#: Vector modalities scaled by one std per modality when ``model.isotropic_vectors``.
ISOTROPIC_NAMES: tuple[str, ...] = ("linear_velocity", "accelerometer")


class Normalizer:
    """Per-channel mean/std of the training episodes (available frames only), for ``STAT_NAMES``.

    Vectors are normalised per component, or, for the names in ``isotropic``, by one std per
    modality (the RMS of its components' stds: errors then keep their physical proportions);
    images per channel. A std below ``1e-6`` counts as 1 (a constant channel is only centred).
    """

    def __init__(
        self, stats: dict[str, dict[str, np.ndarray]], isotropic: tuple[str, ...] = ()
    ) -> None:
        self.stats: dict[str, dict[str, np.ndarray]] = {}
        for name in STAT_NAMES:
            if name not in stats:
                raise KeyError(f"normalisation statistics lack {name!r}: have {sorted(stats)}")
            mean = np.asarray(stats[name]["mean"], dtype=np.float32).reshape(-1)
            std = np.asarray(stats[name]["std"], dtype=np.float32).reshape(-1)
            if name in isotropic:
                std = np.full_like(std, np.sqrt(np.mean(np.square(std))))
            std = np.where(np.isfinite(std) & (std > 1e-6), std, 1.0).astype(np.float32)
            mean = np.where(np.isfinite(mean), mean, 0.0).astype(np.float32)
            self.stats[name] = {"mean": mean, "std": std}

    def _ms(self, name: str, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.stats[name]
        mean = torch.as_tensor(s["mean"], device=x.device, dtype=x.dtype)
        std = torch.as_tensor(s["std"], device=x.device, dtype=x.dtype)
        if name in IMAGE_MODALITIES:
            mean, std = mean.view(-1, 1, 1), std.view(-1, 1, 1)
        return mean, std

    def normalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        mean, std = self._ms(name, x)
        return (x - mean) / std

    def denormalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        mean, std = self._ms(name, x)
        return x * std + mean

    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        return {
            k: {"mean": v["mean"].tolist(), "std": v["std"].tolist()} for k, v in self.stats.items()
        }

    def save(self, path: Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path: Path) -> Normalizer:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"normalisation statistics {path} do not exist")
        return cls(json.loads(path.read_text()))


@dataclass
class ModelInputs:
    """Model-ready tensors of a batch of windows, ``(B, T, ...)``.

    ``obs[m]``: encoder input of modality ``m`` (normalised; images avg-pooled to the model
    size; lidar with its pooled mask as a 4th channel). ``targets[m]``: reconstruction target
    (normalised; the velocities' labels, ``angular_velocity``'s as the raw unit quaternion).
    ``weights[m]``: per-pixel weight of the lidar target (pooled heightmap mask), absent for
    other modalities. ``available``: ``(B, T, M)`` bool over the model's modalities.
    ``action``: normalised ``(B, T, 2)``.
    """

    obs: dict[str, torch.Tensor]
    targets: dict[str, torch.Tensor]
    weights: dict[str, torch.Tensor]
    available: torch.Tensor
    action: torch.Tensor

    @property
    def batch_shape(self) -> tuple[int, int]:
        return tuple(self.action.shape[:2])  # type: ignore[return-value]


def _pool(x: torch.Tensor, size: int) -> torch.Tensor:
    """``(B, T, C, S, S)`` -> ``(B, T, C, size, size)`` by average pooling (identity if equal)."""
    b, t = x.shape[:2]
    flat = x.reshape(b * t, *x.shape[2:])
    if flat.shape[-1] != size:
        flat = F.adaptive_avg_pool2d(flat, size)
    return flat.reshape(b, t, *flat.shape[1:])


def pool_arrays(
    arrays: dict[str, np.ndarray], size: int, chunk: int = 512
) -> dict[str, np.ndarray]:
    """A copy of one episode's loader arrays with the camera and heightmap average-pooled to
    the model's ``size`` once, so that training batches skip the pooling: the camera as float32
    (still 0..255), the heightmap as the mean over the occupied cells of each pooled cell and
    its mask as the occupied fraction (float32). ``prepare_inputs`` gives the same inputs for
    these arrays as for the originals."""
    from forestdata.loader import HEIGHTMAP_MASK_KEY, IMAGE_KEY

    hm_key = "observation.lidar.heightmap"
    out = dict(arrays)
    cam, hm = arrays[IMAGE_KEY], arrays[hm_key]
    mask = arrays[HEIGHTMAP_MASK_KEY]
    cams, hms, masks = [], [], []
    for i in range(0, len(cam), chunk):
        c = torch.from_numpy(cam[i : i + chunk].astype(np.float32))
        cams.append(F.adaptive_avg_pool2d(c, size) if c.shape[-1] != size else c)
        m = torch.from_numpy(mask[i : i + chunk].astype(np.float32)).unsqueeze(1)
        x = torch.from_numpy(hm[i : i + chunk].astype(np.float32))
        if x.shape[-1] != size:
            pm = F.adaptive_avg_pool2d(m, size)
            x = F.adaptive_avg_pool2d(x * m, size) / pm.clamp_min(1e-6)
            m = pm
        hms.append(x)
        masks.append(m[:, 0])
    out[IMAGE_KEY] = torch.cat(cams).numpy()
    out[hm_key] = torch.cat(hms).numpy()
    out[HEIGHTMAP_MASK_KEY] = torch.cat(masks).numpy()
    return out


def episode_window(ds, episode: int) -> dict:
    """The whole episode as one window (the loader's layout, ``(N, ...)`` tensors), across
    its pose breaks (``pose_valid``, ``pose_segment`` say where the poses hold)."""
    n = len(ds.arrays(episode)["action"])
    return ds.windows([episode], length=n, stride=n, across_breaks=True).batch([0], squeeze=True)


def label_of(window: dict, m: str) -> torch.Tensor:
    """The target of vector modality ``m`` in a window: its velocity label
    (``schema.LABEL_KEYS``) where the window has one, else the modality itself."""
    label = LABEL_KEYS.get(m, (m,))[0]
    return window[label] if label in window else window[m]


def prepare_inputs(
    batch: dict[str, torch.Tensor],
    normalizer: Normalizer,
    modalities: tuple[str, ...],
    image_size: int,
    device: torch.device | str = "cpu",
) -> ModelInputs:
    """Turn a batched window dict (``(B, T, ...)`` tensors) into ``ModelInputs``.

    Values of frames whose modality is unavailable are zeroed (they are never used: the masks
    keep them out of fusion and losses).
    """
    avail_all = batch["available"].to(device).bool()
    idx = [MODALITY_NAMES.index(m) for m in modalities]
    available = avail_all[..., idx]
    obs, targets, weights = {}, {}, {}
    for j, m in enumerate(modalities):
        x = batch[m].to(device).float()
        present = available[..., j]
        if m in IMAGE_MODALITIES:
            # pool first (cheaper), then normalise: a per-channel affine map commutes with
            # averaging
            keep = present.view(*present.shape, 1, 1, 1)
            if m == "lidar":
                mask = batch["lidar_mask"].to(device).float().unsqueeze(2)  # (B, T, 1, n, n)
                pooled_mask = _pool(mask, image_size)
                # mean over the occupied cells of each pooled cell
                x = _pool(x * mask, image_size) / pooled_mask.clamp_min(1e-6)
                x = torch.where(keep, normalizer.normalize(m, x), torch.zeros_like(x))
                x = x * (pooled_mask > 0)
                obs[m] = torch.cat([x, pooled_mask], dim=2)
                targets[m] = x
                weights[m] = pooled_mask
            else:
                x = _pool(x, image_size)
                x = torch.where(keep, normalizer.normalize(m, x), torch.zeros_like(x))
                obs[m] = targets[m] = x
        else:
            keep = present.unsqueeze(-1)
            obs[m] = torch.where(keep, normalizer.normalize(m, x), torch.zeros_like(x))
            # the target: the velocity label where the window has it (LABEL_KEYS), the input
            # itself for the other vectors
            y = label_of(batch, m).to(device).float()
            if m == "angular_velocity":
                identity = torch.tensor([1.0, 0.0, 0.0, 0.0], device=x.device)
                targets[m] = torch.where(keep, y, identity.expand_as(y))
            else:
                targets[m] = torch.where(keep, normalizer.normalize(m, y), torch.zeros_like(y))
    action = normalizer.normalize("action", batch["action"].to(device).float())
    return ModelInputs(obs, targets, weights, available, action)


def collate(items: list[dict]) -> dict[str, torch.Tensor]:
    """Stack window dicts into a batch (``(B, T, ...)``); ints become ``(B,)`` tensors."""
    out = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        out[k] = torch.stack(vals) if torch.is_tensor(vals[0]) else torch.as_tensor(vals)
    return out
