"""Non-learned velocity predictors: ``control`` and ``constant-velocity``.

Like every predictor of the zoo (``models/protocol.py``), they answer
``predict_episode(window, condition, starts, horizon)``: from an episode-long window (the
loader's layout, ``(N, ...)`` tensors) and start frames ``t``, the velocity features of frames
``t+1 .. t+H`` — linear ``(S, H, 3)`` m/s in the base frame and relative rotation quaternions
``(S, H, 4)`` — using only the observations of the ``condition``'s modalities up to ``t`` and
the actions ``a_t .. a_{t+H-1}``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from forestdata.models.config import MODALITY_NAMES
from forestdata.models.distributions import control_velocities
from forestdata.models.protocol import OnlineModel, Predictor, TrainOptions

from forestdata.errors import InputError

if TYPE_CHECKING:
    from forestdata.models.protocol import ZooEntry

    from forestdata.loader import ForestDataset


def action_windows(actions: torch.Tensor, starts: np.ndarray, horizon: int) -> torch.Tensor:
    """``a_t .. a_{t+H-1}`` for every start: ``(S, H, 2)`` from ``(N, 2)`` actions."""
    idx = torch.as_tensor(starts)[:, None] + torch.arange(horizon)[None, :]
    return actions[idx]


class Baseline(Predictor):
    """A predictor with nothing to fit: no folder, and the same object under every fold."""

    learned = False

    @classmethod
    def train_folder(
        cls, entry: ZooEntry, data: str | Path | ForestDataset, out: Path, options: TrainOptions
    ) -> Path:
        raise InputError(
            f"{entry.name!r} is a baseline with nothing to train; evaluate it directly"
        )

    @classmethod
    def load_folder(cls, folder: str | Path | None = None, device: str = "auto") -> Baseline:
        return cls()


class ControlBaseline(Baseline):
    """``control``: the robot is always at its commanded velocity (the action integrated)."""

    name = "control"
    ablation = False  # reads no observation: the same under every condition

    def predict_episode(
        self, window: dict, condition: tuple[str, ...], starts: np.ndarray, horizon: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return control_velocities(action_windows(window["action"].float(), starts, horizon))

    def online(self, condition: tuple[str, ...]) -> OnlineModel:
        return CommandsOnline()


class CommandsOnline(OnlineModel):
    """``control`` online: reads nothing, predicts the commands (a kinematic model)."""

    def observe(self, window: dict) -> None:
        return None

    def rollout(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return control_velocities(torch.as_tensor(actions, dtype=torch.float32))


class ConstantVelocityBaseline(Baseline):
    """``constant-velocity``: the last measured linear and angular velocity, held for H steps.

    "Last measured" is the latest frame ``<= t`` where both velocity features are available
    (zero velocity before the first one).
    """

    name = "constant-velocity"
    required: tuple[str, ...] = ("linear_velocity", "angular_velocity")
    ablation = False

    def predict_episode(
        self, window: dict, condition: tuple[str, ...], starts: np.ndarray, horizon: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        avail = window["available"].bool()
        ok = (
            avail[:, MODALITY_NAMES.index("linear_velocity")]
            & avail[:, MODALITY_NAMES.index("angular_velocity")]
        ).numpy()
        n = len(ok)
        # index of the latest available frame <= t (-1 where none)
        last = np.where(ok, np.arange(n), -1)
        last = np.maximum.accumulate(last)[np.asarray(starts)]
        lin = torch.zeros(len(starts), 3)
        rot = torch.zeros(len(starts), 4)
        rot[:, 0] = 1.0
        has = torch.as_tensor(last >= 0)
        idx = torch.as_tensor(np.maximum(last, 0))
        lin[has] = window["linear_velocity"].float()[idx][has]
        rot[has] = window["angular_velocity"].float()[idx][has]
        return (
            lin[:, None].expand(-1, horizon, -1).clone(),
            rot[:, None].expand(-1, horizon, -1).clone(),
        )
