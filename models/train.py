"""Training a zoo entry: ``forestdata train --model NAME --data ROOT --out DIR``.

The entry's ``Predictor`` class does the work (``train_folder``): one pass for ``ridge`` and
``gbm`` (``models/fitted.py``), the training loop for an RSSM entry (``models/rssm_train.py``,
which documents the folder it writes)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from forestdata.models.protocol import TrainOptions
from forestdata.models.zoo import get_entry

if TYPE_CHECKING:
    from forestdata.loader import ForestDataset


def train(
    model_name: str,
    data_root: str | Path | ForestDataset,
    out_dir: str | Path,
    preset: str = "study",
    exclude_trajectories: list[str] | None = None,
    sites: list[str] | None = None,
    steps: int | None = None,
    resume: bool = False,
    config_file: Path | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
) -> Path:
    """Train zoo entry ``model_name`` on the episodes of ``data_root`` (minus the excluded
    trajectories; only ``sites`` when given) and write the model folder ``out_dir``, through
    the entry's ``Predictor.train_folder`` (an ``MRSSM`` entry: ``train_rssm``).

    ``data_root``: a dataset root, or a ``ForestDataset`` already loaded (``load_episodes``):
    its preloaded arrays are used as they are, so that callers training several models on one
    dataset (``folds.run_fold``) read and decode it once."""
    entry = get_entry(model_name)
    options = TrainOptions(
        preset=preset,
        exclude_trajectories=exclude_trajectories,
        sites=sites,
        steps=steps,
        resume=resume,
        config_file=config_file,
        overrides=overrides,
        progress=progress,
    )
    return entry.model.train_folder(entry, data_root, Path(out_dir), options)
