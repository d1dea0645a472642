"""Zoo models fitted in one pass over the training episodes (no training loop): ``ridge``,
``gbm``. They share their folder: ``<stem>.json`` (the fit's meta) and one file of fitted
parameters ``<stem><fits_suffix>``, each written atomically, then the folder's ``meta.json``
(what it was fitted on; written last, its presence marks a finished fit)."""

from __future__ import annotations

import json
import os
import time
from abc import abstractmethod
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, ClassVar

from forestdata.models.fitting import data_meta, loaded_dataset, training_episodes
from forestdata.models.protocol import META_FILE, Predictor, TrainOptions

if TYPE_CHECKING:
    from forestdata.models.protocol import ZooEntry

    from forestdata.loader import ForestDataset


def write_atomically(target: Path, write) -> None:
    """Write ``target`` through ``write(fh)`` on a binary file beside it, then rename it into
    place: an interrupted save leaves the old file or none, never half of one."""
    tmp = target.with_suffix(target.suffix + ".tmp")
    with open(tmp, "wb") as fh:
        write(fh)
    os.replace(tmp, target)


class FittedModel(Predictor):
    """A ``Predictor`` fitted in one pass by ``fit(ds, episodes, **entry.settings)``, holding
    ``fits`` (its parameters, written by ``write_fits`` / read by ``read_fits``) and ``meta``
    (JSON). Subclasses set ``stem`` and ``fits_suffix`` and implement ``fit``,
    ``predict_episode``, ``write_fits`` and ``read_fits``."""

    stem: ClassVar[str]  # the folder's file names: <stem>.json, <stem><fits_suffix>
    fits_suffix: ClassVar[str]

    def __init__(self, fits: dict, meta: dict[str, Any]):
        """``meta["modalities"]``: those it was fitted on (absent: it reads no observation);
        ``meta["horizons"]``: the horizons (frames) it was fitted for (absent: any)."""
        self.fits, self.meta = fits, meta
        read = meta.get("modalities")
        self.modalities: tuple[str, ...] | None = None if read is None else tuple(read)
        self.horizons: tuple[int, ...] = tuple(meta.get("horizons", ()))

    @classmethod
    @abstractmethod
    def fit(cls, ds: ForestDataset, episodes: list[int], **settings: Any) -> FittedModel:
        """Fit on ``episodes`` of ``ds``; ``settings``: the zoo entry's."""

    @abstractmethod
    def write_fits(self, fh: IO[bytes]) -> None:
        """Write ``self.fits`` to the binary file ``fh``."""

    @classmethod
    @abstractmethod
    def read_fits(cls, path: Path) -> dict:
        """The ``fits`` that ``write_fits`` wrote to ``path``."""

    @classmethod
    def from_saved(cls, folder: Path, fits: dict, meta: dict[str, Any]) -> FittedModel:
        """The model of a saved ``fits`` and ``meta`` (``folder``: where they were read)."""
        return cls(fits, meta)

    # -- the folder --------------------------------------------------------------------------
    def save(self, folder: Path) -> Path:
        """Write ``folder/<stem><fits_suffix>`` (the fits) and ``folder/<stem>.json``, each
        atomically. Returns the fits' path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{self.stem}{self.fits_suffix}"
        write_atomically(path, self.write_fits)
        meta = json.dumps(self.meta, indent=1).encode()
        write_atomically(folder / f"{self.stem}.json", lambda fh: fh.write(meta))
        return path

    @classmethod
    def load(cls, folder: Path) -> FittedModel:
        """The model saved in ``folder`` by ``save``."""
        folder = Path(folder)
        fits_path, meta_path = folder / f"{cls.stem}{cls.fits_suffix}", folder / f"{cls.stem}.json"
        if not fits_path.is_file() or not meta_path.is_file():
            raise FileNotFoundError(
                f"{folder}: no {cls.stem} model ({fits_path.name} / {meta_path.name} missing)"
            )
        meta = json.loads(meta_path.read_text())
        return cls.from_saved(folder, cls.read_fits(fits_path), meta)

    # -- the zoo protocol --------------------------------------------------------------------
    @classmethod
    def train_folder(
        cls, entry: ZooEntry, data: str | Path | ForestDataset, out: Path, options: TrainOptions
    ) -> Path:
        """Fit ``entry`` on the selected episodes of ``data``; write ``out`` with the fit and
        ``meta.json`` (last)."""
        ds, out = loaded_dataset(data), Path(out)
        episodes = training_episodes(ds, options)
        t0 = time.perf_counter()
        model = cls.fit(ds, episodes, **entry.settings)
        out.mkdir(parents=True, exist_ok=True)
        model.save(out)
        meta = {
            **data_meta(entry, ds, episodes, options),
            "steps_done": 0,
            "wall_time_s": time.perf_counter() - t0,
        }
        (out / META_FILE).write_text(json.dumps(meta, indent=1))
        return out

    @classmethod
    def load_folder(cls, folder: str | Path | None, device: str = "auto") -> FittedModel:
        if folder is None:
            raise FileNotFoundError(f"{cls.stem}: a fitted model needs its folder")
        return cls.load(Path(folder))
