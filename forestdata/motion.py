"""How a trajectory moves: the share of standstill and of short back-and-forth manoeuvres.

A pure function over forward velocity ``v`` (m/s) and yaw rate ``w`` (rad/s) on a uniform time
grid (the dataset's 0.1 s grid, or any step ``dt``): it runs on a simulator's commands as well
as on a converted dataset's measured velocity (``observation.velocity.*``, where available).

- **standstill**: a frame with ``|v| < STANDSTILL_SPEED`` and ``|w| < STANDSTILL_YAW_RATE``.
- **oscillation** (a robot rocking forward and back, e.g. an operator's un-sticking manoeuvre
  beside a trunk): the forward velocity's sign, with a dead band of ``+-REVERSAL_SPEED`` (a
  reversal is a change from above ``+REVERSAL_SPEED`` to below ``-REVERSAL_SPEED`` or back;
  frames in the dead band or without data keep the last sign); an *episode* is a chain of at
  least ``OSCILLATION_MIN_REVERSALS`` reversals, each at most ``OSCILLATION_MAX_GAP`` after
  the previous one, and lasts from its first reversal to its last.

A trajectory is flagged (``motion_warnings``) when its standstill share exceeds
``STANDSTILL_WARN``, its oscillation share exceeds ``OSCILLATION_WARN``, or one episode lasts
longer than ``OSCILLATION_EPISODE_WARN``: data a model learns little driving from, and where a
learned model can be worse than the commands.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

STANDSTILL_SPEED = 0.05  # m/s: |forward velocity| below this ...
STANDSTILL_YAW_RATE = 0.05  # rad/s: ... and |yaw rate| below this is standstill
REVERSAL_SPEED = 0.05  # m/s: the dead band of the forward velocity's sign
OSCILLATION_MAX_GAP = 5.0  # s: at most this between two reversals of one episode
OSCILLATION_MIN_REVERSALS = 4  # reversals of an episode (two forward-and-back cycles)
STANDSTILL_WARN = 0.5  # share of the frames with data
OSCILLATION_WARN = 0.25  # share of the trajectory's duration
OSCILLATION_EPISODE_WARN = 30.0  # s


@dataclass(frozen=True)
class MotionSummary:
    """The motion figures of one trajectory (fractions of its frames / duration, seconds)."""

    frames: int  # frames with data
    standstill_fraction: float  # of the frames with data
    oscillation_fraction: float  # of the duration (frames x dt)
    longest_oscillation_s: float  # the longest episode (0 without any)
    oscillation_episodes: int

    def record(self) -> dict:
        """The figures as a JSON-ready dict (the converter's ``quality.motion``)."""
        return {k: round(v, 4) if isinstance(v, float) else v for k, v in asdict(self).items()}


def reversal_times(v: np.ndarray, dt: float, valid: np.ndarray | None = None) -> np.ndarray:
    """Times (s from frame 0) at which the forward velocity ``v`` (m/s, step ``dt`` s) changes
    sign across the dead band ``+-REVERSAL_SPEED``; frames where ``valid`` is False are skipped."""
    v = np.asarray(v, dtype=np.float64)
    ok = np.ones(len(v), bool) if valid is None else np.asarray(valid, bool)
    sign = np.where(v > REVERSAL_SPEED, 1, np.where(v < -REVERSAL_SPEED, -1, 0)) * ok
    idx = np.flatnonzero(sign)
    signed = sign[idx]
    flips = np.flatnonzero(signed[1:] != signed[:-1]) + 1
    return idx[flips] * dt


def oscillation_episodes(reversals: np.ndarray) -> list[tuple[float, float]]:
    """The episodes ``(start s, end s)`` among sorted reversal times (module docstring)."""
    episodes, first = [], 0
    for k in range(1, len(reversals) + 1):
        if k == len(reversals) or reversals[k] - reversals[k - 1] > OSCILLATION_MAX_GAP:
            if k - first >= OSCILLATION_MIN_REVERSALS:
                episodes.append((float(reversals[first]), float(reversals[k - 1])))
            first = k
    return episodes


def motion_summary(
    v: np.ndarray, w: np.ndarray, dt: float, valid: np.ndarray | None = None
) -> MotionSummary:
    """Standstill and oscillation of forward velocity ``v`` (m/s) and yaw rate ``w`` (rad/s),
    shape (N,), on a grid of step ``dt`` s; ``valid`` (N,) marks the frames holding data."""
    v, w = np.asarray(v, dtype=np.float64), np.asarray(w, dtype=np.float64)
    ok = np.ones(len(v), bool) if valid is None else np.asarray(valid, bool)
    still = (np.abs(v) < STANDSTILL_SPEED) & (np.abs(w) < STANDSTILL_YAW_RATE)
    n = int(ok.sum())
    episodes = oscillation_episodes(reversal_times(v, dt, ok))
    lengths = [b - a for a, b in episodes]
    duration = max(len(v) * dt, dt)
    return MotionSummary(
        frames=n,
        standstill_fraction=float(still[ok].sum() / n) if n else 0.0,
        oscillation_fraction=float(sum(lengths) / duration),
        longest_oscillation_s=float(max(lengths, default=0.0)),
        oscillation_episodes=len(episodes),
    )


def motion_warnings(s: MotionSummary | dict) -> list[str]:
    """Why the motion ``s`` (a summary or its ``record()``) is flagged; empty when it is not
    (or when ``s`` is empty: a dataset converted before the figures existed)."""
    d = s.record() if isinstance(s, MotionSummary) else s
    out: list[str] = []
    if not d:
        return out
    if d["standstill_fraction"] > STANDSTILL_WARN:
        out.append(
            f"mostly standstill ({100 * d['standstill_fraction']:.0f} % of the frames, more than "
            f"{100 * STANDSTILL_WARN:.0f} %)"
        )
    if (
        d["oscillation_fraction"] > OSCILLATION_WARN
        or d["longest_oscillation_s"] > OSCILLATION_EPISODE_WARN
    ):
        out.append(
            f"back-and-forth manoeuvres {100 * d['oscillation_fraction']:.0f} % of the time, the "
            f"longest {d['longest_oscillation_s']:.0f} s (limits {100 * OSCILLATION_WARN:.0f} %, "
            f"{OSCILLATION_EPISODE_WARN:.0f} s)"
        )
    return out


def measured_motion(
    linear: np.ndarray, angular: np.ndarray, available: np.ndarray, dt: float
) -> MotionSummary:
    """The motion of a converted episode: its measured forward velocity (``linear[:, 0]`` of
    ``observation.velocity.linear`` (N, 3), m/s) and yaw rate (from the rotation quaternions
    ``observation.velocity.angular`` (N, 4) over ``dt`` s), on the frames whose
    ``observation.available`` (N, 5) flags linear velocity."""
    from forestdata.geometry import yaw_rate
    from forestdata.schema import MODALITIES

    valid = np.asarray(available, bool)[:, MODALITIES.index("velocity_linear")]
    v = np.asarray(linear, dtype=np.float64)[:, 0]
    return motion_summary(v, yaw_rate(angular, dt), dt, valid)


#: the frame columns ``measured_motion`` reads, in its argument order
MOTION_COLUMNS = (
    "observation.velocity.linear",
    "observation.velocity.angular",
    "observation.available",
)


def dataset_motion(root: str | Path, episodes: list[dict]) -> dict[int, MotionSummary]:
    """``measured_motion`` of each trajectory of the dataset at ``root`` (its ``data/*/*.parquet``
    files), keyed by ``episode_index``; ``episodes`` are joined metadata entries
    (``forestdata.loader.join_parts``: ``episode_index``, ``lerobot_episodes``); empty without
    frame files."""
    import pyarrow.parquet as pq

    from forestdata.schema import DT

    files = sorted((Path(root) / "data").glob("*/*.parquet"))
    if not files:  # metadata only (e.g. a partial hub download): nothing to judge
        return {}
    keys = ("index", "episode_index", *MOTION_COLUMNS)
    tables = [pq.read_table(f, columns=list(keys)) for f in files]
    cols = {k: np.concatenate([_numpy(t.column(k)) for t in tables]) for k in keys}
    order = np.argsort(cols["index"], kind="stable")
    cols = {k: v[order] for k, v in cols.items()}
    out = {}
    for e in episodes:
        sel = np.isin(cols["episode_index"], e["lerobot_episodes"])
        out[e["episode_index"]] = measured_motion(*(cols[k][sel] for k in MOTION_COLUMNS), DT)
    return out


def _numpy(column) -> np.ndarray:
    """A parquet column of scalars or fixed-length lists as an array ``(N,)`` or ``(N, K)``."""
    import pyarrow as pa

    arr = column.combine_chunks()
    if pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        return arr.flatten().to_numpy(zero_copy_only=False).reshape(len(arr), -1)
    return arr.to_numpy(zero_copy_only=False)
