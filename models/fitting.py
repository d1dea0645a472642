"""What every zoo class's ``train_folder`` shares: the dataset, its training episodes and the
part of ``meta.json`` that says what a model was fitted on."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from forestdata.models.folder import MODEL_LICENSE
from forestdata.models.protocol import TrainOptions

from forestdata.errors import InputError
from forestdata.loader import ForestDataset, load_episodes

if TYPE_CHECKING:
    from forestdata.models.protocol import ZooEntry


def loaded_dataset(data: str | Path | ForestDataset) -> ForestDataset:
    """``data`` itself when already loaded (its arrays are reused), else the dataset at it."""
    return data if isinstance(data, ForestDataset) else load_episodes(data)


def training_episodes(ds: ForestDataset, options: TrainOptions) -> list[int]:
    """The episodes of ``ds`` that ``options`` select (its sites, minus its excluded
    trajectories); an empty selection is an error."""
    episodes = ds.select(sites=options.sites, exclude_trajectories=options.exclude_trajectories)
    if not episodes:
        raise InputError(f"{ds.root}: no training episodes left after the selection")
    return episodes


def training_data_name(ds: ForestDataset) -> str:
    """The training data as ``meta.json`` names it: its hub repo id, else its folder's name
    (never a path of this machine: ``meta.json`` is published with the model)."""
    from forestdata.hub import is_local_id

    return ds.repo_id if ds.repo_id and not is_local_id(ds.repo_id) else Path(ds.root).name


def data_meta(
    entry: ZooEntry, ds: ForestDataset, episodes: list[int], options: TrainOptions
) -> dict[str, Any]:
    """The part of ``meta.json`` that says what a model was fitted on."""
    return {
        "model": entry.name,
        "description": entry.description,
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "data_root": training_data_name(ds),
        "dataset": ds.repo_id,
        "license": MODEL_LICENSE,
        "sites": sorted({ds.episodes[e]["site"] for e in episodes}),
        "site_filter": options.sites,
        "train_trajectories": [ds.episodes[e]["trajectory"] for e in episodes],
        "excluded_trajectories": list(options.exclude_trajectories or []),
        "train_frames": int(sum(len(ds.arrays(e)["action"]) for e in episodes)),
    }
