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
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forestdata.card import dataset_card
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

    ``meta`` keys: ``trajectory`` (unique in the dataset), ``site``; optional ``task`` (default
    ``traverse forest site {site}``), ``sources`` (list of ``{"file", "sha256"}``),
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
    expected, got = set(schema.keys), set(frames)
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
    for key, f in schema.features.items():
        a = frames[key]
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


def _validated_frames(
    episode: Episode, schema: Schema, name: str, start: int, stop: int
) -> dict[str, np.ndarray]:
    """Frames ``[start, stop)`` of a structurally checked episode, copied, with fill values
    applied; raises on non-finite values or non-unit quaternions where available (the
    message gives the frame index within the episode)."""
    out = {k: np.array(episode.frames[k][start:stop]) for k in schema.keys}
    n = stop - start
    available = out["observation.available"]
    mask = out["observation.lidar.heightmap_mask"]
    for key, f in schema.features.items():
        a = out[key]
        present = (
            available[:, MODALITIES.index(f.modality)] if f.modality else np.ones(n, dtype=bool)
        )
        if f.modality:
            a[~present] = _fill_for(f)
        if key == "observation.lidar.heightmap":
            a[np.broadcast_to(~mask[:, None], a.shape)] = f.fill
        if a.dtype.kind == "f":
            bad = ~np.isfinite(a.reshape(n, -1)).all(axis=1) & present
            if bad.any():
                t = int(np.argmax(bad))
                raise DatasetValidationError(
                    f"{name}: '{key}' holds a non-finite value at frame {start + t} "
                    f"(of {int(bad.sum())} such frames in frames {start}-{stop - 1}) where it "
                    "is marked available"
                )
        if f.quaternion:
            norm = np.linalg.norm(a, axis=1)
            bad = (np.abs(norm - 1.0) > 1e-3) & present
            if bad.any():
                t = int(np.argmax(bad))
                raise DatasetValidationError(
                    f"{name}: '{key}' is not a unit quaternion at frame {start + t} "
                    f"(norm {norm[t]:.4f})"
                )
            a[a[:, 0] < 0] *= -1.0  # (w, x, y, z) with w >= 0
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


def part_bounds(n: int, max_frames: int | None) -> list[tuple[int, int]]:
    """``[start, stop)`` frame ranges of the LeRobot episodes a trajectory of ``n`` frames is
    written as: one, or ``ceil(n / max_frames)`` consecutive parts of near-equal length."""
    if max_frames is None or n <= max_frames:
        return [(0, n)]
    if max_frames < 2:
        raise ValueError(f"max_episode_frames must be >= 2, got {max_frames}")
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
        "task": meta.get("task") or f"traverse forest site {meta['site']}",
        "num_frames": n,
        "duration_s": n / FPS,
        "start_time": meta.get("start_time"),
        "sources": list(meta.get("sources", [])),
        "profile": meta.get("profile"),
        "settings": meta.get("settings", {}),
        "quality": quality,
    }


class DatasetWriter:
    """Streaming writer: ``add_episode`` one trajectory at a time, then ``finalize``.

    ``use_videos`` stores the camera as an AV1 video per episode instead of PNG frames (smaller;
    encoding needs no system library, decoding needs FFmpeg's shared libraries for torchcodec or
    ``LeRobotDataset(..., video_backend="pyav")``; the forestdata loader reads PNG frames only).

    ``max_episode_frames``: a trajectory longer than this is written as several consecutive
    LeRobot episodes (see ``MAX_EPISODE_FRAMES``); ``None`` writes every trajectory whole.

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
        robot_type: str = "husky",
        license: str = "apache-2.0",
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
        self.card = {"license": license, "robot_type": robot_type, "description": description}
        self._tmp = self.root.parent / f".{self.root.name}.partial-{uuid.uuid4().hex[:8]}"
        self.root.parent.mkdir(parents=True, exist_ok=True)
        self._episodes: list[dict] = []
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
            for t in range(stop - start):
                frame = {key: v[t] for key, v in frames.items()}
                frame[image_key] = np.ascontiguousarray(frame[image_key].transpose(1, 2, 0))
                frame["task"] = summary["task"]
                ds.add_frame(frame)
            del frames
            ds.save_episode()
            self._episodes.append(summary)
            written.append(i)
        return written

    def finalize(self) -> Path:
        """Close lerobot's writer, add metadata and card, and move the dataset into place."""
        if not self._episodes:
            raise DatasetValidationError(f"{self.root}: no episode was added")
        self._dataset().finalize()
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
        (self._tmp / "README.md").write_text(dataset_card(meta, **self.card))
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
        raise ValueError(f"{path}: unknown format {meta.get('format')!r}")
    return meta
