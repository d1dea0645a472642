"""Merging finished forestdata datasets ("shards") into one, with lerobot's own aggregation.

``merge_datasets`` checks that the shards can be one dataset (each a finished forestdata
dataset; one schema, camera storage, part length, robot type and conversion profile; no
trajectory twice), then:

- data, videos and ``meta/episodes/*.parquet``: ``lerobot.datasets.aggregate.aggregate_datasets``
  (episode and frame indices renumbered in shard order; each episode's row keeps its per-episode
  statistics ``stats/*`` and its trajectory identity, ``forestdata.dataset.EPISODE_COLUMNS``);
- ``meta/stats.json``: the shards' ``stats.json`` combined by ``forestdata.dataset.
  accumulate_stats`` (lerobot's count-weighted aggregation, with a feature that holds no real
  data in a shard, ``count`` 0, left out instead of entering with its fill value);
- ``meta/forestdata_episodes.json``: the shards' episode entries in shard order, each
  ``episode_index`` renumbered as lerobot renumbers it;
- the card (``README.md``) rendered again from the merged metadata, and the shards' report
  figures (``reports/*.png``) copied.

Everything is written into a hidden temporary sibling of the root and renamed into place once
complete, as ``DatasetWriter`` does.
"""

from __future__ import annotations

import json
import shutil
import uuid
from pathlib import Path

import numpy as np

from forestdata.card import dataset_card
from forestdata.dataset import accumulate_stats, finished_stats, read_episode_meta
from forestdata.errors import InputError
from forestdata.schema import EPISODE_META_FILE

#: Top-level fields of ``meta/forestdata_episodes.json`` that must agree between shards.
SAME_FIELDS = ("schema", "camera_storage", "max_episode_frames")


class MergeError(InputError):
    """Shards that cannot be merged: not a dataset, or datasets of different kinds."""


def _shard_meta(root: Path) -> tuple[dict, dict]:
    """``(forestdata metadata, lerobot info.json)`` of a finished shard, else a ``MergeError``
    naming the file that is missing or unreadable."""
    info_path = root / "meta" / "info.json"
    side = root / "meta" / EPISODE_META_FILE
    for path in (info_path, side):
        if not path.is_file():
            raise MergeError(f"{path} not found: shard {root} is not a finished forestdata dataset")
    try:
        return read_episode_meta(root), json.loads(info_path.read_text())
    except (json.JSONDecodeError, InputError) as e:
        raise MergeError(f"shard {root}: unreadable metadata ({e})") from e


def _profiles(meta: dict) -> set[str]:
    return {str(e.get("profile")) for e in meta["episodes"]}


def check_shards(roots: list[Path]) -> list[tuple[dict, dict]]:
    """The metadata of each shard, once they are known to merge: the first shard is the
    reference, and the first field another one differs in is named with both shards."""
    if not roots:
        raise MergeError("no shard to merge")
    metas = [_shard_meta(Path(r)) for r in roots]
    (ref, ref_info), first = metas[0], roots[0]
    seen: dict[str, Path] = {}
    for root, (meta, info) in zip(roots, metas, strict=True):
        differs = [f for f in SAME_FIELDS if meta.get(f) != ref.get(f)]
        if info.get("robot_type") != ref_info.get("robot_type"):
            differs.append("robot_type")
        if info.get("fps") != ref_info.get("fps"):
            differs.append("fps")
        if differs:
            raise MergeError(
                f"shards {first} and {root} differ in {', '.join(differs)}: they cannot be one "
                "dataset (convert them with the same profile and options)"
            )
        if _profiles(meta) != _profiles(ref):
            raise MergeError(
                f"shards {first} and {root} were converted with different profiles "
                f"({', '.join(sorted(_profiles(ref)))} vs {', '.join(sorted(_profiles(meta)))})"
            )
        for trajectory in {e["trajectory"] for e in meta["episodes"]}:
            if trajectory in seen:
                raise MergeError(
                    f"trajectory '{trajectory}' is in both shards {seen[trajectory]} and {root}"
                )
            seen[trajectory] = root
    return metas


def _merged_stats(roots: list[Path]) -> dict:
    """``meta/stats.json`` of the merged dataset from the shards' (see the module docstring)."""
    from lerobot.datasets.utils import load_stats

    total = None
    for root in roots:
        stats = {k: {s: np.asarray(v) for s, v in st.items()} for k, st in load_stats(root).items()}
        total = accumulate_stats(total, stats)
    return finished_stats(total)


def _merged_side_meta(metas: list[tuple[dict, dict]], repo_id: str) -> dict:
    """The shards' ``forestdata_episodes.json`` as one: episodes in shard order, renumbered."""
    out = {**metas[0][0], "repo_id": repo_id, "episodes": []}
    for meta, _ in metas:
        offset = len(out["episodes"])
        for e in sorted(meta["episodes"], key=lambda e: e["episode_index"]):
            out["episodes"].append({**e, "episode_index": offset + e["episode_index"]})
    return out


def merge_datasets(
    roots: list[str | Path],
    out_root: str | Path,
    *,
    repo_id: str,
    license: str | None = None,
    description: str = "",
    overwrite: bool = False,
) -> Path:
    """Merge the finished datasets ``roots`` (in this order) into the dataset ``out_root``.

    ``repo_id``, ``license`` and ``description``: the merged dataset's (``info.json`` and the
    card); the robot type is the shards' own. ``out_root`` must not exist unless
    ``overwrite``; it is replaced only once the merged dataset is complete."""
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.utils import write_stats

    from forestdata.dataset import DEFAULT_LICENSE

    roots = [Path(r).absolute() for r in roots]
    out_root = Path(out_root).absolute()
    if out_root.exists() and not overwrite:
        raise FileExistsError(f"{out_root} already exists; pass --overwrite to replace it")
    metas = check_shards(roots)
    tmp = out_root.parent / f".{out_root.name}.partial-{uuid.uuid4().hex[:8]}"
    try:
        repo_ids = [m["repo_id"] for m, _ in metas]
        aggregate_datasets(repo_ids, repo_id, roots=roots, aggr_root=tmp)
        write_stats(_merged_stats(roots), tmp)
        meta = _merged_side_meta(metas, repo_id)
        (tmp / "meta" / EPISODE_META_FILE).write_text(json.dumps(meta, indent=1))
        info = json.loads((tmp / "meta" / "info.json").read_text())
        card = dataset_card(
            meta,
            info=info,
            license=license or DEFAULT_LICENSE,
            robot_type=info["robot_type"],
            description=description,
        )
        (tmp / "README.md").write_text(card)
        for root in roots:
            for figure in sorted((root / "reports").glob("*.png")):
                (tmp / "reports").mkdir(exist_ok=True)
                shutil.copy2(figure, tmp / "reports" / figure.name)
        if out_root.exists():
            old = out_root.parent / f".{out_root.name}.old-{uuid.uuid4().hex[:8]}"
            out_root.rename(old)
            tmp.rename(out_root)
            shutil.rmtree(old)
        else:
            tmp.rename(out_root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_root
