"""Reading a forestdata dataset: the LeRobotDataset, the episode metadata, model-ready windows.

``load_episodes(root)`` opens the dataset with lerobot (``.lerobot``) and reads the forestdata
episode metadata (``.episodes``: trajectory, site, quality per episode). Here an episode is a
whole trajectory: a long trajectory the writer split into several LeRobot episodes ("parts",
``forestdata.dataset.MAX_EPISODE_FRAMES``) is joined back into one, so windows run across
the part boundaries. For training, the
frames are preloaded once into memory as numpy arrays (``.arrays(ep)``; camera frames decoded
from PNG once, kept as uint8), so that the training loop never decodes an image: ``.windows``
returns a torch ``Dataset`` of fixed-length windows cut from those arrays.

Where the episode metadata comes from (``read_metadata``): ``meta/forestdata_episodes.json``, the
writer's side file, when it matches lerobot's own episode metadata (``meta/episodes/``: count,
lengths and the trajectory identity each row carries, ``forestdata.dataset.EPISODE_COLUMNS``).
lerobot's dataset tools write a new root without the side file, and some of them
(``delete_episodes``, ``split_dataset`` in lerobot 0.4.4) drop the extra episode columns too
(``merge_datasets`` keeps them). So: a side file that does not match is an error unless the
episode rows carry the identity, which is then used instead (with a warning naming the file and
the mismatch); without a side file the identity in the episode rows is used (the label-quality
figures then are recomputed from lerobot's per-episode statistics); with neither, every LeRobot
episode is read as a trajectory of its own (``episode-NNN``, with a warning: parts of one
trajectory can no longer be joined).

Time indices: window item ``[k]`` is dataset frame ``start + k`` of its episode, so
``action[k]`` is the command applied over ``[t_k, t_k + dt)`` and every observation ``[k]`` was
measured over ``(t_k - dt, t_k]`` (see ``forestdata.schema``).
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forestdata.dataset import (
    DEFAULT_REPO_ID,
    EPISODE_COLUMNS,
    EPISODE_META_FORMAT,
    TASK_FORMAT,
    read_episode_meta,
)
from forestdata.errors import InputError, UnknownNameError
from forestdata.hub import resolve_dataset
from forestdata.schema import (
    EPISODE_META_FILE,
    FPS,
    HEIGHTMAP_CHANNELS,
    LABEL_KEYS,
    MODALITIES,
    MODEL_MODALITIES,
    Schema,
    availability_fraction,
)

IMAGE_KEY = "observation.images.front"
HEIGHTMAP_MASK_KEY = "observation.lidar.heightmap_mask"


def _column_numpy(column, shape: tuple[int, ...]) -> np.ndarray:
    """A fixed-shape (nested) list column of a parquet table as a writable array ``(N,
    *shape)``, chunk by chunk (one copy of the values, not two)."""
    import pyarrow as pa

    def values(chunk) -> np.ndarray:
        if isinstance(chunk, pa.ExtensionArray):
            chunk = chunk.storage
        while pa.types.is_list(chunk.type) or pa.types.is_fixed_size_list(chunk.type):
            chunk = chunk.flatten()
        return chunk.to_numpy(zero_copy_only=False).reshape(-1, *shape)

    parts = [values(c) for c in column.chunks]  # views of the arrow buffers where it can
    return np.concatenate(parts) if parts else np.array(values(column.combine_chunks()))


def _decode_images(column) -> np.ndarray:
    """PNG bytes (LeRobot ``image`` struct column) to uint8 ``(N, 3, H, W)`` RGB."""
    import cv2

    images = []
    for item in column.to_pylist():
        bgr = cv2.imdecode(np.frombuffer(item["bytes"], dtype=np.uint8), cv2.IMREAD_COLOR)
        images.append(bgr[:, :, ::-1].transpose(2, 0, 1))
    return np.ascontiguousarray(np.stack(images))


@dataclass
class ForestDataset:
    """A loaded forestdata dataset.

    ``episodes[i]`` is the metadata of episode (trajectory) ``i``: ``episode_index`` (= ``i``),
    ``trajectory``, ``site``, ``num_frames``, ``quality``..., and ``lerobot_episodes``, the
    LeRobot episode indices of its parts in order (``[i]`` when it was written whole). Arrays
    are read from the parquet files on first use and kept in memory.
    """

    root: Path
    schema: Schema
    episodes: list[dict]
    repo_id: str
    camera_storage: str = "image"
    _arrays: dict[int, dict[str, np.ndarray]] | None = field(default=None, repr=False)
    _lerobot: object | None = field(default=None, repr=False)

    @property
    def lerobot(self):
        """The dataset opened by lerobot's own reader (``LeRobotDataset``)."""
        if self._lerobot is None:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            self._lerobot = LeRobotDataset(self.repo_id, root=self.root)
        return self._lerobot

    @property
    def trajectories(self) -> list[str]:
        return [e["trajectory"] for e in self.episodes]

    @property
    def sites(self) -> list[str]:
        return sorted({e["site"] for e in self.episodes})

    def select(
        self,
        sites: list[str] | None = None,
        trajectories: list[str] | None = None,
        exclude_trajectories: list[str] | None = None,
    ) -> list[int]:
        """Episode indices of the given sites / trajectories, minus the excluded trajectories."""
        known = set(self.trajectories)
        for t in (trajectories or []) + (exclude_trajectories or []):
            if t not in known:
                raise UnknownNameError(f"{self.root}: no trajectory '{t}' (have {sorted(known)})")
        for s in sites or []:
            if s not in self.sites:
                raise UnknownNameError(f"{self.root}: no site '{s}' (have {self.sites})")
        return [
            e["episode_index"]
            for e in self.episodes
            if (sites is None or e["site"] in sites)
            and (trajectories is None or e["trajectory"] in trajectories)
            and e["trajectory"] not in (exclude_trajectories or [])
        ]

    def _load(self) -> dict[int, dict[str, np.ndarray]]:
        if self._arrays is None:
            if self.camera_storage != "image":
                raise InputError(
                    f"{self.root}: the camera is stored as video; the forestdata loader reads PNG "
                    "frames only (read it with LeRobotDataset(..., video_backend='pyav'), or "
                    "convert without video)"
                )
            import pyarrow as pa
            import pyarrow.parquet as pq

            files = sorted((self.root / "data").glob("*/*.parquet"))
            if not files:
                raise FileNotFoundError(f"{self.root}/data: no parquet files")
            names = set(pq.read_schema(files[0]).names)

            def read(key: str) -> pa.ChunkedArray:
                # one column of every file at a time, in global index order: memory holds the
                # finished arrays and one column's arrow data, not the whole table
                col = pa.chunked_array(
                    [c for f in files for c in pq.read_table(f, columns=[key]).column(0).chunks]
                )
                return col if in_order else col.take(order)

            index = np.concatenate(
                [pq.read_table(f, columns=["index"]).column(0).to_numpy() for f in files]
            )
            order = np.argsort(index, kind="stable")
            in_order = bool(np.array_equal(order, np.arange(len(order))))
            ep_index = read("episode_index").to_numpy()
            columns = {}
            for key, f in self.schema.features.items():
                if f.components and key not in names:
                    continue  # a dataset written before the derived feature: computed below
                if f.stand_in and key not in names:
                    continue  # a dataset written before the feature: its stand-in's, below
                if f.default is not None and key not in names:
                    # a dataset written before the feature (pose.valid: all valid, pose.segment:
                    # one segment)
                    columns[key] = f.default_frames(len(index))
                    continue
                col = read(key)
                columns[key] = (
                    _decode_images(col) if f.dtype == "image" else _column_numpy(col, f.shape)
                )
                del col
            self.schema.fill_stand_ins(columns)
            for f in self.schema.derived:
                if f.key not in columns:
                    columns[f.key] = np.concatenate([columns[k] for k in f.components], axis=-1)
            self._arrays = {}
            for e in self.episodes:  # rows are in global index order: parts follow each other
                sel = np.flatnonzero(np.isin(ep_index, e["lerobot_episodes"]))
                if len(sel) != e["num_frames"]:
                    raise InputError(
                        f"{self.root}: episode {e['episode_index']} ('{e['trajectory']}') has "
                        f"{len(sel)} frames in data/, its metadata says {e['num_frames']}"
                    )
                if len(sel) and sel[-1] - sel[0] + 1 == len(sel):
                    sel = slice(sel[0], sel[-1] + 1)  # contiguous rows: views, not copies
                self._arrays[e["episode_index"]] = {k: v[sel] for k, v in columns.items()}
        return self._arrays

    def arrays(self, episode_index: int) -> dict[str, np.ndarray]:
        """All features of one episode, ``key -> (N, *shape)`` (camera: uint8 ``(N, 3, H, W)``)."""
        return self._load()[episode_index]

    def stats(self, episode_indices: list[int]) -> dict[str, dict[str, np.ndarray]]:
        """Normalisation statistics over the given episodes only, from available frames only.

        Keys: the model modality names (``MODEL_MODALITIES``) and ``action``; each holds
        ``mean`` and ``std`` per channel (last axis for vectors, channel axis for images and
        heightmaps; heightmap cells outside the mask are left out; camera in [0, 1]).
        """
        if not episode_indices:
            raise ValueError("stats need at least one episode")
        eps = [self.arrays(i) for i in episode_indices]
        out = {}
        actions = np.concatenate([e["action"] for e in eps])
        out["action"] = {"mean": actions.mean(0), "std": actions.std(0)}
        for name, (key, flag) in MODEL_MODALITIES.items():
            j = MODALITIES.index(flag)
            if key == IMAGE_KEY:
                sums, sq, count = np.zeros(3), np.zeros(3), 0
                for e in eps:
                    x = e[key][e["observation.available"][:, j]].astype(np.float64) / 255.0
                    sums += x.sum(axis=(0, 2, 3))
                    sq += (x**2).sum(axis=(0, 2, 3))
                    count += x.shape[0] * x.shape[2] * x.shape[3]
                mean = sums / max(count, 1)
                std = np.sqrt(np.maximum(sq / max(count, 1) - mean**2, 0.0))
            elif key == "observation.lidar.heightmap":
                mean, std = np.zeros(len(HEIGHTMAP_CHANNELS)), np.ones(len(HEIGHTMAP_CHANNELS))
                keeps = [e["observation.available"][:, j] for e in eps]
                masks = [e[HEIGHTMAP_MASK_KEY][k] for e, k in zip(eps, keeps, strict=True)]
                for c in range(len(HEIGHTMAP_CHANNELS)):  # a channel at a time: less memory
                    v = np.concatenate(
                        [e[key][k, c][m] for e, k, m in zip(eps, keeps, masks, strict=True)]
                    )
                    if v.size:
                        mean[c], std[c] = v.mean(), v.std()
            else:
                x = np.concatenate([e[key][e["observation.available"][:, j]] for e in eps])
                mean = x.mean(0) if len(x) else np.zeros(x.shape[1:])
                std = x.std(0) if len(x) else np.ones(x.shape[1:])
            out[name] = {"mean": np.asarray(mean, np.float32), "std": np.asarray(std, np.float32)}
        for v in out.values():
            v["std"] = np.maximum(v["std"], 1e-6).astype(np.float32)
            v["mean"] = v["mean"].astype(np.float32)
        return out

    def windows(
        self,
        episode_indices: list[int],
        length: int,
        stride: int = 1,
        across_breaks: bool = False,
    ) -> WindowDataset:
        """Fixed-length windows ``(T=length, ...)`` cut from the given episodes, each inside one
        pose segment (``pose.segment``; ``across_breaks``: anywhere, e.g. a whole episode)."""
        arrays = {i: self.arrays(i) for i in episode_indices}
        return WindowDataset(arrays, length, stride, across_breaks)

    def memory_bytes(self) -> int:
        """Bytes held by the preloaded arrays."""
        return sum(a.nbytes for ep in self._load().values() for a in ep.values())


class WindowDataset:
    """A torch-style dataset of windows; item = dict of tensors with a leading time axis ``T``.

    Keys: ``action`` (T, 2); the model modalities ``linear_velocity`` (T, 3),
    ``angular_velocity`` (T, 4), ``accelerometer`` (T, 3), ``lidar`` (T, 3, n, n) float32,
    ``camera`` (T, 3, H, W) float32 in [0, 1]; the velocity labels ``linear_velocity_label``
    (T, 3), ``angular_velocity_label`` (T, 4) (``schema.LABEL_KEYS``); ``lidar_mask`` (T, n,
    n) bool; ``available`` (T, 5) bool in ``MODALITIES`` order; ``pose_position`` (T, 3),
    ``pose_orientation`` (T, 4), ``pose_valid`` (T,) bool, ``pose_segment`` (T,) int64;
    ``episode`` and ``start`` (ints).

    Windows start every ``stride`` frames and never span a break of the pose's continuity
    (all ``T`` frames in one ``pose.segment``) unless ``across_breaks``.
    """

    def __init__(
        self,
        arrays: dict[int, dict[str, np.ndarray]],
        length: int,
        stride: int = 1,
        across_breaks: bool = False,
    ):
        if length < 1 or stride < 1:
            raise ValueError(f"window length and stride must be >= 1, got {length}, {stride}")
        self.arrays, self.length = arrays, length
        self.index = []
        for ep, a in arrays.items():
            starts = np.arange(0, len(a["action"]) - length + 1, stride)
            if not across_breaks:
                starts = starts[one_segment(a["pose.segment"][:, 0], starts, length)]
            self.index += [(ep, int(s)) for s in starts]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        return self.batch([i], squeeze=True)

    def batch(self, indices: list[int], squeeze: bool = False) -> dict:
        """Windows ``indices`` stacked into tensors ``(B, T, ...)`` with one copy per key.

        Faster than a DataLoader's per-item collate: the camera is converted to float once
        per batch. ``squeeze`` drops the batch axis (a single item).
        """
        import torch

        picks = [self.index[i] for i in indices]
        keys = {name: key for name, (key, _) in MODEL_MODALITIES.items()}
        keys.update({name: key for name, key in LABEL_KEYS.values()})
        keys.update(
            action="action",
            lidar_mask=HEIGHTMAP_MASK_KEY,
            available="observation.available",
            pose_position="pose.position",
            pose_orientation="pose.orientation",
            pose_valid="pose.valid",
            pose_segment="pose.segment",
        )
        item = {}
        for name, key in keys.items():
            x = np.stack([self.arrays[ep][key][s : s + self.length] for ep, s in picks])
            if key in ("pose.valid", "pose.segment"):
                x = x[..., 0]  # (B, T): one value per frame
            item[name] = torch.from_numpy(x[0] if squeeze else x)
        item["camera"] = item["camera"].float().div_(255.0)
        episodes = [ep for ep, _ in picks]
        starts = [s for _, s in picks]
        item["episode"] = episodes[0] if squeeze else torch.tensor(episodes)
        item["start"] = starts[0] if squeeze else torch.tensor(starts)
        return item


def one_segment(segment: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """Per start frame ``s`` of ``starts``, whether frames ``[s, s + length)`` lie in one pose
    segment. ``segment`` (N,): ``pose.segment`` per frame, which never decreases."""
    starts = np.asarray(starts, dtype=np.int64)
    return segment[starts] == segment[starts + length - 1]


def window_of_frames(frames: list[dict[str, np.ndarray]], schema: Schema | None = None) -> dict:
    """Dataset frames (``key -> array`` in the dataset's feature shapes, the camera uint8
    ``(3, H, W)``; the online front end's frames) as one window in the loader's layout
    (``(T, ...)`` tensors, ``WindowDataset``), derived features computed as the writer does."""
    if not frames:
        raise ValueError("a window needs at least one frame")
    arrays = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
    schema = schema or Schema()
    for f in schema.derived:
        if f.key not in arrays and all(k in arrays for k in f.components):
            arrays[f.key] = np.concatenate([arrays[k] for k in f.components], axis=-1)
    schema.fill_stand_ins(arrays)  # online frames hold no labels
    windows = WindowDataset({0: arrays}, length=len(frames), across_breaks=True)
    return windows.batch([0], squeeze=True)


def written_before_causal_inputs(root: str | os.PathLike) -> bool:
    """Whether the dataset at ``root`` lacks ``label.velocity.*``: written before the causal
    velocities (cache format 1), its ``observation.velocity.*`` are the smoothed labels, so a
    model trained on it reads information from after each frame. False where no dataset is
    written at ``root`` yet."""
    path = Path(root) / "meta" / "info.json"
    if not path.is_file():
        return False
    info = json.loads(path.read_text())
    return "label.velocity.linear" not in info.get("features", {})


def load_episodes(root: str | os.PathLike) -> ForestDataset:
    """Open a forestdata dataset root (written by ``forestdata.dataset``)."""
    root = resolve_dataset(root)  # a folder, or a hub repo id through the hub cache
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    meta = read_metadata(root)
    return ForestDataset(
        root=root,
        schema=Schema.from_dict(meta["schema"]),
        episodes=join_parts(meta["episodes"], root),
        repo_id=meta["repo_id"],
        camera_storage=meta.get("camera_storage", "image"),
    )


def join_parts(entries: list[dict], root: str | os.PathLike = "") -> list[dict]:
    """One metadata entry per trajectory from the per-LeRobot-episode entries of
    ``meta/forestdata_episodes.json``: frame counts summed, availability pooled, the
    converter's quality figures (per trajectory) kept, ``lerobot_episodes`` listing the parts."""
    groups: dict[str, list[dict]] = {}
    for e in entries:
        groups.setdefault(e["trajectory"], []).append(e)
    out = []
    for name, parts in groups.items():
        parts = sorted(parts, key=lambda e: e.get("part_index", 0))
        count = parts[0].get("part_count", 1)
        offsets = np.cumsum([0] + [p["num_frames"] for p in parts])[:-1]
        if [p.get("part_index", 0) for p in parts] != list(range(count)) or [
            p.get("trajectory_frame_offset", 0) for p in parts
        ] != offsets.tolist():
            raise InputError(
                f"{root}: the parts of trajectory '{name}' are incomplete or out of order "
                f"(LeRobot episodes {[p['episode_index'] for p in parts]})"
            )
        n = int(sum(p["num_frames"] for p in parts))
        joined = {k: v for k, v in parts[0].items() if k not in PART_KEYS}
        joined.update(
            episode_index=len(out),
            lerobot_episodes=[p["episode_index"] for p in parts],
            num_frames=n,
            duration_s=float(sum(p["duration_s"] for p in parts)),
        )
        quality = dict(parts[0]["quality"])
        quality["modality_fraction"] = availability_fraction(parts)
        lidar = [p["num_frames"] * p["quality"]["modality_fraction"]["lidar"] for p in parts]
        quality["heightmap_coverage"] = float(
            sum(w * p["quality"]["heightmap_coverage"] for w, p in zip(lidar, parts, strict=True))
            / max(sum(lidar), 1e-9)
        )
        joined["quality"] = quality
        out.append(joined)
    return out


#: Keys of a part's metadata entry that do not describe the joined trajectory.
PART_KEYS = ("part_index", "part_count", "trajectory_frame_offset")


# --- the episode metadata, checked against lerobot's --------------------------------------------


def read_metadata(root: str | os.PathLike) -> dict:
    """The forestdata metadata of a dataset root, in the form of ``meta/forestdata_episodes.json``
    (one entry per LeRobot episode), from that file or from lerobot's episode metadata (see the
    module notes). Raises ``InputError`` naming the side file and the mismatch when the side
    file does not match and lerobot's episode rows carry no trajectory identity."""
    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(
            f"{root}/meta/info.json not found: {root} is not a finished forestdata dataset "
            "(a LeRobot dataset written by forestdata.dataset.DatasetWriter)"
        )
    rows = lerobot_episode_rows(root)
    identity = bool(rows) and all(c in rows[0] for c in EPISODE_COLUMNS)
    side = root / "meta" / EPISODE_META_FILE
    if side.is_file():
        meta = read_episode_meta(root)
        problem = _mismatch(meta["episodes"], rows, identity)
        if problem is None:
            return meta
        if not identity:
            raise InputError(
                f"{side} does not match the dataset ({problem}), and meta/episodes/ carries no "
                "trajectory identity (lerobot's delete_episodes and split_dataset drop it): "
                f"remove {side.name} to read every LeRobot episode as a trajectory of its own"
            )
        warnings.warn(
            f"{side} does not match the dataset ({problem}); using the trajectory identity of "
            "meta/episodes/ instead",
            stacklevel=2,
        )
    elif not identity:
        warnings.warn(
            f"{root}: no meta/{EPISODE_META_FILE} and no trajectory identity in meta/episodes/ "
            "(a dataset written anew by lerobot's tools, e.g. delete_episodes): every LeRobot "
            "episode is read as a trajectory of its own (episode-NNN); parts of one trajectory "
            "are not joined",
            stacklevel=2,
        )
    return _metadata_from_lerobot(root, rows)


def lerobot_episode_rows(root: Path) -> list[dict]:
    """lerobot's episode metadata (``meta/episodes/*/*.parquet``), one dict per LeRobot episode
    in index order: ``episode_index``, ``length``, ``tasks``, the ``EPISODE_COLUMNS`` where
    present, and the per-episode means and counts of ``observation.available`` and the
    heightmap mask (from the ``stats/`` columns)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    wanted = ["episode_index", "length", "tasks", *EPISODE_COLUMNS]
    wanted += [
        f"stats/{k}/{s}"
        for k in ("observation.available", "observation.lidar.heightmap_mask")
        for s in ("mean", "count")
    ]
    tables = []
    for path in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        names = set(pq.read_schema(path).names)
        tables.append(pq.read_table(path, columns=[c for c in wanted if c in names]))
    if not tables:
        return []
    rows = pa.concat_tables(tables, promote_options="default").to_pylist()
    return sorted(rows, key=lambda r: r["episode_index"])


def _mismatch(entries: list[dict], rows: list[dict], identity: bool) -> str | None:
    """How the side file's entries disagree with lerobot's episode rows, or ``None``."""
    if len(entries) != len(rows):
        return f"it lists {len(entries)} LeRobot episodes, meta/episodes/ has {len(rows)}"
    for e, r in zip(entries, rows, strict=True):
        i = r["episode_index"]
        if e["episode_index"] != i or e["num_frames"] != r["length"]:
            return (
                f"it lists episode {e['episode_index']} with {e['num_frames']} frames where "
                f"meta/episodes/ has episode {i} with {r['length']}"
            )
        mine = (e["trajectory"], e.get("part_index", 0))
        if identity and mine != (r["trajectory"], r["part_index"]):
            return (
                f"it lists episode {i} as trajectory '{mine[0]}' part {mine[1]}, meta/episodes/ "
                f"as '{r['trajectory']}' part {r['part_index']}"
            )
    return None


def _metadata_from_lerobot(root: Path, rows: list[dict]) -> dict:
    """Side-file-like metadata from ``meta/info.json`` and lerobot's episode rows."""
    info = json.loads((root / "meta" / "info.json").read_text())
    features = info["features"]
    schema = Schema.from_lerobot_features(features)
    return {
        "format": EPISODE_META_FORMAT,
        "codebase_version": info.get("codebase_version"),
        "repo_id": DEFAULT_REPO_ID,
        "schema": schema.to_dict(),
        "camera_storage": features["observation.images.front"]["dtype"],
        "max_episode_frames": None,
        "units": {},
        "episodes": [_entry_from_row(r) for r in rows],
        "source": "meta/episodes",
    }


def _entry_from_row(row: dict) -> dict:
    """A side-file entry from one lerobot episode row (label quality from its statistics)."""
    i, n = row["episode_index"], row["length"]
    task = (row.get("tasks") or [""])[0]
    prefix = TASK_FORMAT.split("{site}")[0]
    site = row.get("site") or (task[len(prefix) :] if task.startswith(prefix) else "unknown")
    available = row.get("stats/observation.available/mean") or [float("nan")] * len(MODALITIES)
    mask, lidar = (
        row.get("stats/observation.lidar.heightmap_mask/mean"),
        row.get("stats/observation.lidar.heightmap_mask/count", [0]),
    )
    return {
        "episode_index": i,
        "trajectory": row.get("trajectory") or f"episode-{i:03d}",
        "part_index": row.get("part_index", 0),
        "part_count": row.get("part_count", 1),
        "trajectory_frame_offset": row.get("trajectory_frame_offset", 0),
        "site": site,
        "task": task,
        "num_frames": n,
        "duration_s": n / FPS,
        "quality": {
            "modality_fraction": dict(zip(MODALITIES, map(float, available), strict=True)),
            "heightmap_coverage": float(np.mean(mask)) if mask and lidar[0] else 0.0,
        },
    }
