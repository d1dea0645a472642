"""A trained model folder: its file names, the hub metadata every forestdata model carries, and
the weights' format (``model.safetensors``), the name of a model's folder per training seed
(``seed_key``). Shared by the trainer (``rssm_train``), the
inference API (``predictor``) and the one-pass fits (``fitting``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import torch
from forestdata.models.protocol import META_FILE

if TYPE_CHECKING:
    from forestdata.models.rssm import MRSSM

CONFIG_FILE = "config.json"
STATS_FILE = "normalization.json"
WEIGHTS_FILE = "model.safetensors"
#: The weights as a torch state dict, the folder format before safetensors: still written by
#: ``forestdata train`` beside ``model.safetensors`` and read when that is missing; not published.
LEGACY_WEIGHTS_FILE = "model.pt"
CARD_FILE = "README.md"
#: Files of a trained folder that ``save_pretrained`` / ``push_to_hub`` copy as they are.
PUBLISHED_FILES = (META_FILE, CARD_FILE, "curves.csv", "curves.png")
#: The hub metadata of every forestdata model: ``ModelHubMixin``'s and the model card's.
LIBRARY_NAME, MODEL_LICENSE, PIPELINE_TAG = "forestdata", "apache-2.0", "robotics"
HUB_TAGS = ("robotics", "dynamics-model", "rssm", "forestdata")


def pick_device(name: str = "auto") -> torch.device:
    """``auto``: CUDA when present, CPU otherwise."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def save_weights(model: MRSSM, folder: Path) -> None:
    """Write ``folder/model.safetensors``."""
    from safetensors.torch import save_model

    save_model(model, str(Path(folder) / WEIGHTS_FILE))


def load_weights(model: MRSSM, folder: Path, device: torch.device) -> None:
    """Load ``folder/model.safetensors`` (``model.pt`` in folders older than safetensors)."""
    folder = Path(folder)
    if (folder / WEIGHTS_FILE).is_file():
        from safetensors.torch import load_model as load_safetensors

        load_safetensors(model, str(folder / WEIGHTS_FILE), strict=True, device=str(device))
    else:
        state = torch.load(folder / LEGACY_WEIGHTS_FILE, map_location=device, weights_only=True)
        model.load_state_dict(state)


#: Between a model's name and its seed index in a ``seed_key``.
SEED_MARK = ".seed"


def seed_key(name: str, k: int) -> str:
    """The name of model ``name``'s ``k``-th training seed in a fold file and in the fold's
    folder: ``name`` itself for ``k`` = 0, ``<name>.seed<k>`` after (``models/folds.py``)."""
    return name if k == 0 else f"{name}{SEED_MARK}{k}"


def split_seed_key(key: str) -> tuple[str, int]:
    """``(model, k)`` of a ``seed_key``."""
    name, mark, k = key.rpartition(SEED_MARK)
    return (name, int(k)) if mark and k.isdigit() else (key, 0)
