"""The paper's error measure: pose error at a horizon, per start frame, and its statistics.

For a start frame ``t`` and horizon ``H``: a predictor (``models/protocol.py``) predicts the
velocities of frames ``t+1..t+H`` from the condition's modalities up to ``t`` and the commanded
actions ``a_t..a_{t+H-1}``; they are integrated from the TRUE pose at ``t`` (``pose.*``):
``p_{k+1} = p_k + R_k v_{k+1} dt``, ``R_{k+1} = R_k q_{k+1}``. The error is the Euclidean norm
of the translation error of the pose at ``t+H`` (metres). Only starts whose horizon stays on
valid poses of one pose segment are scored.

Terrain windows: with the simulator's ``truth.terrain`` (the class under the robot), a scored
start ``t`` is ``ahead`` (the class changes in frames ``t+1..t+H``: the class ahead differs from
the one under the robot at ``t``, which proprioception up to ``t`` cannot know), ``behind``
(no change ahead, but one in frames ``t-H+1..t``: the robot is on the new class already and
has felt it for less than a horizon) or ``steady`` (neither).
"""

from __future__ import annotations

import numpy as np
import torch
from forestdata.models.config import MODALITY_NAMES
from forestdata.models.data import label_of
from forestdata.models.distributions import integrate_poses
from forestdata.models.protocol import Predictor

from forestdata.loader import one_segment
from forestdata.schema import DT

HORIZONS: dict[str, int] = {"1s": 10, "3s": 30}

#: The window splits by terrain change (datasets with ``truth.terrain``), in the order of the
#: codes ``terrain_windows`` returns: 0 ahead, 1 behind, 2 steady.
SPLITS = ("ahead", "behind", "steady")

#: Frames of context before the first evaluated start (the filter's warm-up), 1 s.
MIN_CONTEXT = 10


def start_frames(n_frames: int, horizon: int, stride: int = 1, min_context: int = MIN_CONTEXT):
    """Start frames ``t`` with ``t + horizon`` inside the episode."""
    return np.arange(min(min_context, max(n_frames - horizon - 1, 0)), n_frames - horizon, stride)


def scorable(window: dict, starts: np.ndarray, horizon: int) -> np.ndarray:
    """Per start ``t``, whether its horizon can be scored: every pose in ``[t, t + horizon]``
    valid (``pose_valid``) and in one pose segment (``pose_segment``): an error measured across
    a lidar gap or a restarted map would compare poses in frames that do not line up.
    ``window``: the episode's window (``episode_window``), ``(N, ...)`` tensors."""
    n = len(window["action"])
    # a window dict without them (built by hand): every pose valid, one segment
    valid = np.asarray(window.get("pose_valid", np.ones(n, dtype=bool)), dtype=bool)
    segment = np.asarray(window.get("pose_segment", np.zeros(n, dtype=np.int64)))
    invalid_before = np.concatenate([[0], np.cumsum(~valid)])  # invalid poses in [0, k)
    stops = starts + horizon + 1
    no_invalid = invalid_before[stops] == invalid_before[starts]
    return no_invalid & one_segment(segment, starts, horizon + 1)


def terrain_transitions(terrain: np.ndarray, starts: np.ndarray, horizon: int) -> np.ndarray:
    """Per start ``t``, whether the terrain class changes in frames ``[t, t + horizon]``.
    ``terrain`` (N,): the class index per frame (``truth.terrain``)."""
    terrain = np.asarray(terrain).reshape(-1)
    changes = np.concatenate([[0], np.cumsum(terrain[1:] != terrain[:-1])])  # changes in [0, k]
    starts = np.asarray(starts, dtype=np.int64)
    return changes[starts + horizon] != changes[starts]


def terrain_windows(terrain: np.ndarray, starts: np.ndarray, horizon: int) -> np.ndarray:
    """Per start ``t``, the index in ``SPLITS`` of its window (module docstring): 0 ``ahead``
    (a change in frames ``t+1..t+H``), 1 ``behind`` (none ahead, one in ``t-H+1..t``), 2
    ``steady``. ``terrain`` (N,): the class index per frame."""
    terrain = np.asarray(terrain).reshape(-1)
    starts = np.asarray(starts, dtype=np.int64)
    ahead = terrain_transitions(terrain, starts, horizon)
    changes = np.concatenate([[0], np.cumsum(terrain[1:] != terrain[:-1])])
    behind = ~ahead & (changes[starts] != changes[np.maximum(starts - horizon, 0)])
    return np.where(ahead, 0, np.where(behind, 1, 2)).astype(np.int8)


def scored_starts(window: dict, horizon: int, stride: int = 1) -> tuple[np.ndarray, int]:
    """The start frames scored at this horizon (``start_frames`` that are ``scorable``) and
    how many others were skipped."""
    starts = start_frames(len(window["action"]), horizon, stride)
    keep = scorable(window, starts, horizon)
    return starts[keep], int((~keep).sum())


def pose_errors(
    predictor: Predictor, window: dict, condition: tuple[str, ...], horizon: int, stride: int = 1
) -> dict[str, np.ndarray]:
    """Translation error (m) of the predicted pose at ``t+H`` for every start ``t``, and the
    mean linear-velocity error (m/s) over the horizon, for the starts whose horizon stays on
    valid poses of one segment (``scorable``; ``skipped``: how many others). Returns
    ``{"starts", "pose_error", "velocity_error", "skipped"}``."""
    starts, skipped = scored_starts(window, horizon, stride)
    if len(starts) == 0:
        out = {k: np.zeros(0) for k in ("starts", "pose_error", "velocity_error")}
        return {**out, "skipped": skipped}
    lin, rot = predictor.predict_episode(window, condition, starts, horizon)
    pos = window["pose_position"].double()
    ori = window["pose_orientation"].double()
    idx = torch.as_tensor(starts)
    pred, _ = integrate_poses(pos[idx], ori[idx], lin.double(), rot.double(), DT)
    err = (pred[:, -1] - pos[idx + horizon]).norm(dim=-1)
    future = idx[:, None] + 1 + torch.arange(horizon)[None]
    vel_true = label_of(window, "linear_velocity").double()[future]
    vel_ok = window["available"][future][..., MODALITY_NAMES.index("linear_velocity")]
    verr = ((lin.double() - vel_true).norm(dim=-1) * vel_ok).sum(1) / vel_ok.sum(1).clamp_min(1)
    return {
        "starts": starts,
        "pose_error": err.numpy(),
        "velocity_error": verr.numpy(),
        "skipped": skipped,
    }


def summarize(errors: np.ndarray) -> dict[str, float]:
    """Median, first and third quartiles, mean and RMSE of an error sample (metres)."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        return {
            "n": 0,
            "median": float("nan"),
            "q1": float("nan"),
            "q3": float("nan"),
            "mean": float("nan"),
            "rmse": float("nan"),
        }
    q1, med, q3 = np.percentile(e, [25, 50, 75])
    return {
        "n": int(e.size),
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "mean": float(e.mean()),
        "rmse": float(np.sqrt((e**2).mean())),
    }
