"""The zoo protocol: what every model of the zoo implements, and what the trainer passes it.

A zoo entry (``models/zoo.py``) names one ``Predictor`` class. The evaluator (``evaluate``,
``folds``) and the trainer (``train.train``) call only what is declared here, so adding a model
is one ``Predictor`` subclass and one ``ZooEntry`` line.

Two sides:

- the trained predictor, an instance (what the evaluator calls): ``predict_episode`` (and,
  where ``can_sample``, ``sample_episode``: samples of its predictive distribution), the
  modalities it cannot do without (``required``), the ones it reads (``modalities``), whether
  it is evaluated under modality ablation (``ablation``) and any dataset keys it reads beyond
  the loader's window (``window_extras``);
- the entry's class (what the trainer and the fold scheduler call): ``learned``,
  ``train_folder`` (fit on the selected episodes and save the model folder, ``meta.json``
  last), ``load_folder`` (the predictor saved there), ``is_trained``, ``training_cost``,
  ``seeded`` (trained once per training seed) and ``write_results`` (an evaluation's table
  into the folder's model card, where it has one).

Time indices of ``predict_episode`` (the same for every predictor): from an episode-long
window (the loader's layout, ``(N, ...)`` tensors) and start frames ``t``, the velocity features
of frames ``t+1 .. t+H`` (linear ``(S, H, 3)`` m/s in the base frame, relative rotation
quaternions ``(S, H, 4)``), using only the observations of the ``condition``'s modalities up to
``t`` and the actions ``a_t .. a_{t+H-1}``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch

from forestdata.errors import InputError

if TYPE_CHECKING:
    from forestdata.loader import ForestDataset

#: The file of a model folder whose presence marks a finished fit (written last).
META_FILE = "meta.json"


@dataclass(frozen=True)
class TrainOptions:
    """What ``forestdata train`` asks of an entry's ``train_folder``: the episode selection
    (``sites``, ``exclude_trajectories``) and, for a training loop, its preset, step count,
    resumption, config file and ``--set`` overrides; ``progress``: a bar on stderr. An entry
    fitted in one pass ignores the loop's options."""

    preset: str = "study"
    exclude_trajectories: list[str] | None = None
    sites: list[str] | None = None
    steps: int | None = None
    resume: bool = False
    config_file: Path | None = None
    overrides: dict[str, Any] | None = None
    progress: bool = True


class Predictor(ABC):
    """A model of the zoo (see the module docstring). Subclasses set ``name`` (the zoo entry's
    name), and override ``required``, ``ablation`` and ``modalities`` where the defaults do
    not hold."""

    #: Fitted on training trajectories (per LOO fold); False: nothing to fit (baselines).
    learned: ClassVar[bool] = True
    name: str = ""
    #: Modalities without which it cannot predict: evaluated only under conditions holding them.
    required: tuple[str, ...] = ()
    #: Evaluated under every modality condition (True) or under ``all`` only (False: one fit
    #: of every modality, or predictions that are the same under every condition).
    ablation: bool = False
    #: The modalities it reads (those of its training data); ``None``: it reads no observation
    #: beyond ``required``. A condition keeping none of them is not evaluated.
    modalities: tuple[str, ...] | None = None
    #: Its training draws from ``train.seed`` (a training loop from random weights and
    #: batches): the fold scheduler trains it once per training seed; False: one fit per fold
    #: (a baseline, a closed-form or otherwise seed-fixed fit).
    seeded: ClassVar[bool] = False
    #: It draws samples of its predictive distribution (``sample_episode``); False: a point
    #: predictor, left out of the calibration measures (``models/calibration.py``).
    can_sample: ClassVar[bool] = False

    # -- what the evaluator calls -----------------------------------------------------------
    @abstractmethod
    def predict_episode(
        self, window: dict, condition: tuple[str, ...], starts: np.ndarray, horizon: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Velocities ``(S, H, 3)`` m/s and rotations ``(S, H, 4)`` of frames ``t+1..t+H``
        for every start ``t`` (module docstring)."""

    def sample_episode(
        self,
        window: dict,
        condition: tuple[str, ...],
        starts: np.ndarray,
        horizon: int,
        samples: int,
        seed: int = 0,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``samples`` draws ``K`` of the predictive distribution of ``predict_episode``'s
        outputs: velocities ``(K, S, H, 3)`` m/s and rotations ``(K, S, H, 4)``, the same
        time indices; ``seed`` fixes the draws. Only where ``can_sample``."""
        raise NotImplementedError(f"{self.name or type(self).__name__} does not sample")

    def window_extras(self, ds: ForestDataset, episode: int) -> dict[str, torch.Tensor]:
        """Keys it reads beyond ``episode_window`` (the evaluator adds them to the window)."""
        return {}

    # -- what a planner calls ----------------------------------------------------------------
    def online(self, condition: tuple[str, ...]) -> OnlineModel:
        """This model driven online under the ``condition``'s modalities (``OnlineModel``)."""
        raise InputError(f"{self.name}: this zoo entry cannot be driven online for planning")

    # -- what the trainer and the fold scheduler call --------------------------------------
    @classmethod
    @abstractmethod
    def train_folder(
        cls, entry: ZooEntry, data: str | Path | ForestDataset, out: Path, options: TrainOptions
    ) -> Path:
        """Fit ``entry`` (this class, configured by ``entry.settings``) on the episodes of
        ``data`` that ``options`` select and write its model folder ``out``, ``meta.json``
        last. Returns ``out``."""

    @classmethod
    @abstractmethod
    def load_folder(cls, folder: str | Path | None, device: str = "auto") -> Predictor:
        """The predictor that ``train_folder`` wrote into ``folder`` (``None`` for a class
        with nothing to fit)."""

    @classmethod
    def is_trained(cls, folder: Path, steps: int | None = None) -> bool:
        """Whether ``folder`` holds a finished fit (``steps``: the training steps asked for,
        for a class with a training loop)."""
        return (Path(folder) / META_FILE).is_file()

    @classmethod
    def training_cost(cls, settings: dict[str, Any]) -> int:
        """Relative training cost of an entry of this class (the fold scheduler starts the
        costliest first): -1 nothing to train, 0 a one-pass fit, more for a training loop."""
        return 0 if cls.learned else -1

    @classmethod
    def write_results(cls, folder: Path, markdown: str) -> None:
        """Record an evaluation's table (``report.summary_markdown``) in the model folder;
        nothing for a class whose folder has no model card."""
        return None


class OnlineModel(ABC):
    """A predictor as a planner holds it: it ``observe``s the frames as they come and
    predicts ``N`` candidate futures from the newest one.

    ``observe(window)``: the frames since the last call, the loader's window layout
    (``(T, ...)`` tensors, oldest first). ``rollout(actions)``: for candidate commands
    ``a_t..a_{t+H-1}`` ``(N, H, 2)`` [m/s, rad/s] from the newest frame ``t``, the velocity
    features of frames ``t+1..t+H`` (linear ``(N, H, 3)`` m/s in the base frame, relative
    rotations ``(N, H, 4)``): ``predict_episode``'s layout, one start and ``N`` futures."""

    @abstractmethod
    def observe(self, window: dict) -> None: ...

    @abstractmethod
    def rollout(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


class RecentFrames(OnlineModel):
    """An ``OnlineModel`` whose prediction reads the last ``keep`` frames: it holds them."""

    def __init__(self, keep: int) -> None:
        self.keep = keep
        self.window: dict[str, torch.Tensor] = {}

    def observe(self, window: dict) -> None:
        for k, v in window.items():
            if isinstance(v, torch.Tensor) and v.dim() >= 1:
                old = self.window.get(k)
                joined = v if old is None else torch.cat([old, v])
                self.window[k] = joined[-self.keep :]


@dataclass(frozen=True)
class ZooEntry:
    """``model``: the ``Predictor`` class that trains, saves and loads it: ``DynamicsModel``
    (the one ``MRSSM`` class, configured by ``settings``), ``RidgeModel`` (closed-form residual
    regression, ``models/ridge.py``), ``GBMModel`` (gradient-boosted residual regression,
    ``models/gbm.py``, configured by ``settings``) or a baseline (nothing to fit)."""

    name: str
    description: str
    model: type[Predictor]
    # DynamicsModel: ModelConfig / TrainConfig overrides; GBMModel: GBMSettings fields
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def learned(self) -> bool:
        """Fitted on training trajectories (per LOO fold)."""
        return self.model.learned
