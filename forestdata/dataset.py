"""Writing episodes to a LeRobot (v3.0 hub format) dataset, with lerobot's own writer.

The writer validates every episode against the schema (``forestdata.schema``) before anything
is written, writes through ``LeRobotDataset.create / add_frame / save_episode / finalize``, then
adds the forestdata episode metadata (``meta/forestdata_episodes.json``) and the dataset card
(``README.md``). Everything is written into a hidden temporary sibling of the root and renamed
into place only once complete, so a root that exists is always a finished dataset.

Fill values: wherever a frame's availability flag for a modality is false, the writer stores the
modality's fill value (``FILL_VALUE``; the identity quaternion for quaternions; a black image;
an all-false heightmap mask), whatever the input held there, so that no stale copy can pass for
data. Heightmap cells outside ``observation.lidar.heightmap_mask`` hold ``FILL_VALUE`` too.

Derived features (``observation.state``) are computed here from their components, after the
fill values. Features with ``Feature.flat`` are handed to lerobot flattened.

Statistics (``meta/stats.json`` and each episode's ``stats/*`` columns of
``meta/episodes/*.parquet``, what lerobot's normalisation and its dataset tools read) are in
lerobot's own format (``min, max, mean, std, count, q01 ... q99`` per value; images per channel
in [0, 1], from a sample of frames as lerobot takes it) but computed over the frames that hold
real data only (``Schema.modalities_of``): fill values never enter them. An episode with no such
frame for a feature has ``count`` 0, ``min`` +inf and ``max`` -inf, so that lerobot's
count-weighted aggregation (``aggregate_stats``, also run by ``delete_episodes`` and
``split_dataset``) gives the statistics of the available frames exactly. (Heightmap cells outside
the mask enter as their stored 0 within a lidar frame: lerobot's format has one count per
feature.) lerobot's own per-episode computation is replaced by this one for the schema's
features while ``save_episode`` runs (``_lerobot_episode_hooks``).

Each LeRobot episode's row of ``meta/episodes/*.parquet`` also carries the trajectory identity
(``EPISODE_COLUMNS``: trajectory, site, part index and count, frame offset), which
``forestdata.loader`` reads when ``meta/forestdata_episodes.json`` is missing or out of date.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forestdata.card import dataset_card
from forestdata.errors import InputError
from forestdata.schema import (
    CODEBASE_VERSION,
    EPISODE_META_FILE,
    FPS,
    MODALITIES,
    Feature,
    Schema,
)

EPISODE_META_FORMAT = "forestdata-episodes/1"
DEFAULT_REPO_ID = "local/forestdata"
DEFAULT_ROBOT_TYPE = "husky"
DEFAULT_LICENSE = "apache-2.0"
#: The default task text of an episode (``Episode.meta["task"]`` overrides it).
TASK_FORMAT = "traverse forest site {site}"
#: The trajectory identity written into each LeRobot episode's row of ``meta/episodes/``.
EPISODE_COLUMNS = ("trajectory", "site", "part_index", "part_count", "trajectory_frame_offset")
# Longest LeRobot episode the writer makes (frames at FPS = 10: 2 minutes). A longer trajectory
# is written as consecutive LeRobot episodes ("parts", same ``trajectory`` in the metadata),
# because lerobot's ``save_episode`` holds several copies of an episode in memory (about
# 0.5 MB a frame with a 64 x 64 heightmap): writing memory stays bounded whatever the length.
# ``forestdata.loader`` joins the parts back into one trajectory.
MAX_EPISODE_FRAMES = 1200


class DatasetValidationError(ValueError):
    """An episode does not match the schema; the message names the episode, key and frame."""


@dataclass
class Episode:
    """One trajectory: ``frames[key]`` is an array ``(N, *feature.shape)`` for every schema key
    (or anything with ``shape``, ``dtype`` and slicing, e.g. a memory-mapped ``.npy``: the
    writer reads it part by part).

    Derived features (``Schema.derived``: ``observation.state``) need not be given; the writer
    computes them from their components and replaces any value given.

    ``meta`` keys: ``trajectory`` (unique in the dataset), ``site``; optional ``task`` (default
    ``TASK_FORMAT``), ``sources`` (list of ``{"file", "sha256"}``),
    ``start_time`` (unix seconds), ``profile``, ``settings`` (dict), ``quality`` (dict of
    label-quality figures).
    """

    frames: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)


def _fill_for(f: Feature) -> np.ndarray:
    if f.quaternion:
        return np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)
    if f.dtype == "image":
        return np.zeros(f.shape, dtype=np.uint8)
    if f.dtype == "bool":
        return np.zeros(f.shape, dtype=bool)
    return np.full(f.shape, f.fill, dtype=f.dtype)


def _check_structure(episode: Episode, schema: Schema, name: str) -> int:
    """Keys, meta, shapes and dtypes of an episode (read from the arrays' headers, so that
    memory-mapped arrays are not read); returns the number of frames."""
    frames = episode.frames
    n = len(frames["action"]) if "action" in frames else 0
    for key in schema.keys:  # features added to the format later: their default when absent
        f = schema.features[key]
        if key not in frames and f.default is not None:
            frames[key] = f.default_frames(n)
    schema.fill_stand_ins(frames)  # a source without separate labels
    expected, got = set(schema.keys), set(frames) - {f.key for f in schema.derived}
    if expected - got:
        raise DatasetValidationError(f"{name}: missing key(s) {sorted(expected - got)}")
    if got - expected:
        raise DatasetValidationError(
            f"{name}: unknown key(s) {sorted(got - expected)} (the schema has {sorted(expected)})"
        )
    for key in ("trajectory", "site"):
        if not str(episode.meta.get(key, "")):
            raise DatasetValidationError(f"{name}: meta['{key}'] is missing or empty")
    n = len(frames["action"])
    if n < 2:
        raise DatasetValidationError(f"{name}: an episode needs at least 2 frames, got {n}")
    for key in schema.keys:
        f, a = schema.features[key], frames[key]
        if not hasattr(a, "shape"):
            a = np.asarray(a)
        want_dtype = np.dtype("uint8" if f.dtype == "image" else f.dtype)
        if tuple(a.shape) != (n, *f.shape):
            raise DatasetValidationError(
                f"{name}: '{key}' expected shape (N={n}, {', '.join(map(str, f.shape))}), "
                f"got {tuple(a.shape)}"
            )
        if np.dtype(a.dtype) != want_dtype:
            raise DatasetValidationError(
                f"{name}: '{key}' expected dtype {want_dtype}, got {a.dtype}"
            )
    return n


def real_frames(frames: dict[str, np.ndarray], schema: Schema, key: str) -> np.ndarray:
    """Per frame, whether ``frames[key]`` holds real data (all its modalities available)."""
    available = frames["observation.available"]
    keep = np.ones(len(available), dtype=bool)
    for m in schema.modalities_of(key):
        keep &= available[:, MODALITIES.index(m)]
    return keep


def _validated_frames(
    episode: Episode, schema: Schema, name: str, start: int, stop: int
) -> dict[str, np.ndarray]:
    """Frames ``[start, stop)`` of a structurally checked episode, copied, with fill values
    applied and the derived features computed; raises on non-finite values or non-unit
    quaternions where available (the message gives the frame index within the episode)."""
    out = {k: np.array(episode.frames[k][start:stop]) for k in schema.keys}
    n = stop - start
    mask = out["observation.lidar.heightmap_mask"]
    for key in schema.keys:
        f, a = schema.features[key], out[key]
        real = real_frames(out, schema, key)
        if f.modality:
            a[~real] = _fill_for(f)
        if key == "observation.lidar.heightmap":
            a[np.broadcast_to(~mask[:, None], a.shape)] = f.fill
        if a.dtype.kind == "f":
            bad = ~np.isfinite(a.reshape(n, -1)).all(axis=1) & real
            if bad.any():
                t = int(np.argmax(bad))
                raise DatasetValidationError(
                    f"{name}: '{key}' holds a non-finite value at frame {start + t} "
                    f"(of {int(bad.sum())} such frames in frames {start}-{stop - 1}) where it "
                    "is marked available"
                )
        if f.quaternion:
            norm = np.linalg.norm(a, axis=1)
            bad = (np.abs(norm - 1.0) > 1e-3) & real
            if bad.any():
                t = int(np.argmax(bad))
                raise DatasetValidationError(
                    f"{name}: '{key}' is not a unit quaternion at frame {start + t} "
                    f"(norm {norm[t]:.4f})"
                )
            a[a[:, 0] < 0] *= -1.0  # (w, x, y, z) with w >= 0
    for f in schema.derived:
        out[f.key] = np.concatenate([out[k] for k in f.components], axis=-1)
    return out


def validate_episode(
    episode: Episode, schema: Schema, name: str = "episode"
) -> dict[str, np.ndarray]:
    """Check an episode against the schema and return its frames with fill values applied.

    Raises ``DatasetValidationError`` naming the key, the expected and the received
    shape/dtype, or the first frame holding a non-finite value in an available field.
    """
    n = _check_structure(episode, schema, name)
    return _validated_frames(episode, schema, name, 0, n)


# --- statistics in lerobot's format, over real data only ----------------------------------------

#: Columns of a feature's values taken at once by ``_value_stats`` (bounds its temporary memory).
_STATS_BLOCK = 2048


def _value_stats(values: np.ndarray, count: int, fill: np.ndarray) -> dict[str, np.ndarray]:
    """lerobot's statistics of ``values`` ``(samples, d)``, per column: ``min, max, mean, std,
    count`` and the quantiles of ``lerobot.datasets.compute_stats.DEFAULT_QUANTILES`` (exact
    here). No sample: ``count`` 0, the fill value as mean and quantiles, +inf / -inf as min / max
    (neutral in lerobot's count-weighted aggregation)."""
    from lerobot.datasets.compute_stats import DEFAULT_QUANTILES

    names = [f"q{int(q * 100):02d}" for q in DEFAULT_QUANTILES]
    d = values.shape[1]
    if len(values) == 0:
        fill = np.broadcast_to(np.asarray(fill, np.float64), (d,)).copy()
        out = {"min": np.full(d, np.inf), "max": np.full(d, -np.inf), "mean": fill}
        out.update(std=np.zeros(d), count=np.array([0]), **{q: fill.copy() for q in names})
        return out
    if values.dtype == bool:
        values = values.view(np.uint8)
    out = {k: np.empty(d) for k in ("min", "max", "mean", "std", *names)}
    for j in range(0, d, _STATS_BLOCK):
        v = values[:, j : j + _STATS_BLOCK]
        cols = slice(j, j + v.shape[1])
        out["min"][cols], out["max"][cols] = v.min(axis=0), v.max(axis=0)
        out["mean"][cols] = v.mean(axis=0, dtype=np.float64)
        out["std"][cols] = v.std(axis=0, dtype=np.float64)
        for q, row in zip(names, np.quantile(v, DEFAULT_QUANTILES, axis=0), strict=True):
            out[q][cols] = row
    out["count"] = np.array([count])
    return out


def episode_stats(frames: dict[str, np.ndarray], schema: Schema) -> dict[str, dict]:
    """The statistics of one LeRobot episode's schema features in lerobot's format, over the
    frames that hold real data (``real_frames``): vectors per value (flat features per stored
    value), the camera per channel ``(3, 1, 1)`` in [0, 1] over a sample of frames taken as
    lerobot takes it (``sample_indices``; every frame up to 100)."""
    from lerobot.datasets.compute_stats import sample_indices

    out = {}
    for key, f in schema.features.items():
        x = frames[key][real_frames(frames, schema, key)]
        if f.dtype == "image":
            x = x[sample_indices(len(x))] if len(x) else x
            st = _value_stats(x.transpose(0, 2, 3, 1).reshape(-1, 3), len(x), np.zeros(3))
            out[key] = {k: v if k == "count" else v.reshape(3, 1, 1) / 255 for k, v in st.items()}
        else:
            parts = [schema.features[k] for k in f.components] or [f]
            fill = np.concatenate([_fill_for(p).reshape(-1) for p in parts])
            out[key] = _value_stats(x.reshape(len(x), len(fill)), len(x), fill)
    return out


def accumulate_stats(total: dict | None, episode: dict[str, dict]) -> dict[str, dict]:
    """The running ``meta/stats.json``: lerobot's ``aggregate_stats`` (what its tools compute
    over all episodes; exact pairwise too) of ``total`` and one more episode's statistics, except
    that a feature without real data on one side (count 0) is the other side's statistics
    (lerobot's 0 / 0 would give NaN, and NaN would stay)."""
    from lerobot.datasets.compute_stats import aggregate_stats

    if total is None:
        return episode
    out = dict(total)
    for key, new in episode.items():
        old = total.get(key)
        if old is None or int(old["count"].sum()) == 0:
            out[key] = new
        elif int(new["count"].sum()) > 0:
            out[key] = aggregate_stats([{key: old}, {key: new}])[key]
    return out


def finished_stats(total: dict[str, dict]) -> dict[str, dict]:
    """``accumulate_stats``'s total as written: a feature without real data in any episode gets
    its fill value as min and max too (finite, instead of +inf / -inf)."""
    out = {}
    for key, st in total.items():
        out[key] = dict(st)
        if int(st["count"].sum()) == 0:
            out[key]["min"] = out[key]["max"] = st["mean"]
    return out


@contextmanager
def _lerobot_episode_hooks(
    ds, stats: dict[str, dict], columns: dict[str, Any], saved: Callable[[dict], None]
) -> Iterator[None]:
    """While lerobot's ``save_episode`` runs: its per-episode statistics of the schema features
    are ``stats`` (its own computation still runs for its default features: index, timestamp
    ...), the episode's row of ``meta/episodes/`` gets ``columns``, and ``saved`` receives the
    episode's complete statistics as lerobot saves them. (It swaps lerobot's module function
    for the duration: one writer at a time in a process.)"""
    import lerobot.datasets.lerobot_dataset as lerobot_module

    compute = lerobot_module.compute_episode_stats
    save = ds.meta.save_episode

    def compute_episode_stats(buffer: dict, features: dict) -> dict:
        return {**compute({k: v for k, v in buffer.items() if k not in stats}, features), **stats}

    def save_episode(index, length, tasks, episode_stats, metadata) -> None:
        saved(episode_stats)
        save(index, length, tasks, episode_stats, {**metadata, **columns})

    lerobot_module.compute_episode_stats = compute_episode_stats
    ds.meta.save_episode = save_episode
    try:
        with np.errstate(invalid="ignore", divide="ignore"):  # count-0 running aggregates
            yield
    finally:
        lerobot_module.compute_episode_stats = compute
        del ds.meta.save_episode  # back to the class's method


def part_bounds(n: int, max_frames: int | None) -> list[tuple[int, int]]:
    """``[start, stop)`` frame ranges of the LeRobot episodes a trajectory of ``n`` frames is
    written as: one, or ``ceil(n / max_frames)`` consecutive parts of near-equal length."""
    if max_frames is None or n <= max_frames:
        return [(0, n)]
    if max_frames < 2:
        raise InputError(f"max_episode_frames must be >= 2, got {max_frames}")
    count = -(-n // max_frames)
    edges = np.linspace(0, n, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _episode_summary(
    meta: dict, frames: dict[str, np.ndarray], index: int, part: tuple[int, int, int]
) -> dict:
    """The metadata entry of one LeRobot episode: ``part`` is ``(part_index, part_count,
    trajectory_frame_offset)`` (``(0, 1, 0)`` for a trajectory written whole)."""
    n = len(frames["action"])
    available = frames["observation.available"]
    lidar = available[:, MODALITIES.index("lidar")]
    coverage = (
        float(frames["observation.lidar.heightmap_mask"][lidar].mean()) if lidar.any() else 0.0
    )
    quality = {
        "modality_fraction": {m: float(available[:, i].mean()) for i, m in enumerate(MODALITIES)},
        "heightmap_coverage": coverage,
    }
    quality.update(meta.get("quality", {}))
    return {
        "episode_index": index,
        "trajectory": str(meta["trajectory"]),
        "part_index": part[0],
        "part_count": part[1],
        "trajectory_frame_offset": part[2],
        "site": str(meta["site"]),
        "task": meta.get("task") or TASK_FORMAT.format(site=meta["site"]),
        "num_frames": n,
        "duration_s": n / FPS,
        "start_time": meta.get("start_time"),
        "sources": list(meta.get("sources", [])),
        "profile": meta.get("profile"),
        "settings": meta.get("settings", {}),
        "quality": quality,
    }


@contextmanager
def _scheduling_kept() -> Iterator[None]:
    """The process's scheduling policy as it was before the block: lerobot's AV1 encoder
    (SVT-AV1, for ``use_videos``) sets its threads' priority and leaves the calling process
    under ``SCHED_FIFO``; the processes it spawns later inherit it and starve the threads they
    wait on (a leave-one-out study's workers spun for minutes). A process may always go back."""
    if not hasattr(os, "sched_getscheduler"):  # not Linux
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if os.sched_getscheduler(0) != policy:
            os.sched_setscheduler(0, policy, param)


class DatasetWriter:
    """Streaming writer: ``add_episode`` one trajectory at a time, then ``finalize``.

    ``use_videos`` stores the camera as an AV1 video per episode instead of PNG frames (smaller;
    encoding needs no system library, decoding needs FFmpeg's shared libraries for torchcodec or
    ``LeRobotDataset(..., video_backend="pyav")``; the forestdata loader reads PNG frames only).

    ``max_episode_frames``: a trajectory longer than this is written as several consecutive
    LeRobot episodes (see ``MAX_EPISODE_FRAMES``); ``None`` writes every trajectory whole.

    ``robot_type`` (``info.json`` and the card; e.g. a conversion profile's ``robot``) and
    ``license`` (the card's, a hub licence identifier): empty or ``None`` means the default.

    Use as a context manager: leaving the block by an exception removes everything written;
    leaving it normally finalizes. ``root`` must not exist unless ``overwrite`` is true (the old
    dataset is replaced only once the new one is complete).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        schema: Schema,
        *,
        repo_id: str = DEFAULT_REPO_ID,
        overwrite: bool = False,
        robot_type: str | None = DEFAULT_ROBOT_TYPE,
        license: str | None = DEFAULT_LICENSE,
        description: str = "",
        use_videos: bool = False,
        max_episode_frames: int | None = MAX_EPISODE_FRAMES,
    ) -> None:
        self.root = Path(root).absolute()
        if self.root.exists() and not overwrite:
            raise FileExistsError(
                f"{self.root} already exists; pass overwrite=True (CLI: --overwrite) to replace it"
            )
        self.schema, self.repo_id = schema, repo_id
        self.card = {
            "license": license or DEFAULT_LICENSE,
            "robot_type": robot_type or DEFAULT_ROBOT_TYPE,
            "description": description,
        }
        self._tmp = self.root.parent / f".{self.root.name}.partial-{uuid.uuid4().hex[:8]}"
        self.root.parent.mkdir(parents=True, exist_ok=True)
        self._episodes: list[dict] = []
        self._stats: dict | None = None  # meta/stats.json so far (accumulate_stats)
        self._lerobot = None
        self._use_videos = use_videos
        self.max_episode_frames = max_episode_frames

    def _dataset(self):
        if self._lerobot is None:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            features = self.schema.lerobot_features()
            if self._use_videos:
                features["observation.images.front"]["dtype"] = "video"
            self._lerobot = LeRobotDataset.create(
                self.repo_id,
                FPS,
                features=features,
                root=self._tmp,
                robot_type=self.card["robot_type"],
                use_videos=self._use_videos,
                image_writer_threads=0,
            )
        return self._lerobot

    def add_episode(self, episode: Episode) -> list[int]:
        """Validate and write one trajectory; returns its LeRobot episode indices (one per
        part). The whole trajectory is validated before its first frame is written."""
        index = len(self._episodes)
        trajectory = str(episode.meta.get("trajectory", "?"))
        name = f"episode {index} ('{trajectory}')"
        n = _check_structure(episode, self.schema, name)
        if any(e["trajectory"] == trajectory for e in self._episodes):
            raise DatasetValidationError(f"{name}: trajectory '{trajectory}' is already written")
        bounds = part_bounds(n, self.max_episode_frames)
        for start, stop in bounds:  # first pass: check everything, keep nothing
            _validated_frames(episode, self.schema, name, start, stop)
        ds = self._dataset()
        image_key = "observation.images.front"
        written = []
        for k, (start, stop) in enumerate(bounds):
            frames = _validated_frames(episode, self.schema, name, start, stop)
            i = len(self._episodes)
            summary = _episode_summary(episode.meta, frames, i, (k, len(bounds), start))
            stats = episode_stats(frames, self.schema)
            for key, f in self.schema.features.items():
                if f.flat:
                    frames[key] = frames[key].reshape(len(frames[key]), -1)
            for t in range(stop - start):
                frame = {key: v[t] for key, v in frames.items()}
                frame[image_key] = np.ascontiguousarray(frame[image_key].transpose(1, 2, 0))
                frame["task"] = summary["task"]
                ds.add_frame(frame)
            del frames
            columns = {c: summary[c] for c in EPISODE_COLUMNS}
            with _lerobot_episode_hooks(ds, stats, columns, self._saved), _scheduling_kept():
                ds.save_episode()
            self._episodes.append(summary)
            written.append(i)
        return written

    def _saved(self, episode_stats: dict) -> None:
        self._stats = accumulate_stats(self._stats, episode_stats)

    def finalize(self) -> Path:
        """Close lerobot's writer, add metadata and card, and move the dataset into place."""
        if not self._episodes:
            raise DatasetValidationError(f"{self.root}: no episode was added")
        from lerobot.datasets.utils import write_stats

        with _scheduling_kept():
            self._dataset().finalize()
        write_stats(finished_stats(self._stats), self._tmp)  # lerobot's, without NaN
        meta = {
            "format": EPISODE_META_FORMAT,
            "codebase_version": CODEBASE_VERSION,
            "repo_id": self.repo_id,
            "schema": self.schema.to_dict(),
            "camera_storage": "video" if self._use_videos else "image",
            "max_episode_frames": self.max_episode_frames,
            "units": {k: f.unit for k, f in self.schema.features.items()},
            "episodes": self._episodes,
        }
        (self._tmp / "meta" / EPISODE_META_FILE).write_text(json.dumps(meta, indent=1))
        info = json.loads((self._tmp / "meta" / "info.json").read_text())
        (self._tmp / "README.md").write_text(dataset_card(meta, info=info, **self.card))
        if self.root.exists():  # overwrite: swap only now that the new dataset is complete
            old = self.root.parent / f".{self.root.name}.old-{uuid.uuid4().hex[:8]}"
            self.root.rename(old)
            self._tmp.rename(self.root)
            shutil.rmtree(old)
        else:
            self._tmp.rename(self.root)
        return self.root

    def abort(self) -> None:
        """Remove everything written so far."""
        if self._lerobot is not None:
            try:  # close lerobot's open parquet writers first, or they write again on exit
                self._lerobot.finalize()
            except Exception:  # noqa: BLE001 - the dataset is being thrown away
                pass
            self._lerobot = None
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finalize()
        else:
            self.abort()


def write_dataset(
    root: str | os.PathLike,
    episodes: Iterable[Episode],
    schema: Schema,
    *,
    repo_id: str = DEFAULT_REPO_ID,
    overwrite: bool = False,
    **card: Any,
) -> Path:
    """Write a whole dataset from episodes; nothing is left behind if any episode fails."""
    writer = DatasetWriter(root, schema, repo_id=repo_id, overwrite=overwrite, **card)
    with writer:
        for episode in episodes:
            writer.add_episode(episode)
    return writer.root


def read_episode_meta(root: str | os.PathLike) -> dict:
    """The forestdata metadata of a dataset root (``meta/forestdata_episodes.json``)."""
    path = Path(root) / "meta" / EPISODE_META_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: {root} is not a finished forestdata dataset "
            "(written by forestdata.dataset.DatasetWriter)"
        )
    meta = json.loads(path.read_text())
    if meta.get("format") != EPISODE_META_FORMAT:
        raise InputError(f"{path}: unknown format {meta.get('format')!r}")
    return meta
