"""``forestdata info ROOT``: a plain-text summary of a dataset from its metadata
(``forestdata.loader.read_metadata``: the side file, or lerobot's episode metadata where the
side file is gone, e.g. after lerobot's dataset tools), and a warning line per trajectory whose
measured motion is mostly standstill or back-and-forth manoeuvres (``forestdata.motion``, from
the frames' velocity columns, so that it holds for any dataset, converted before the motion
figures existed or rewritten by lerobot's tools)."""

from __future__ import annotations

import os
from pathlib import Path

from forestdata.loader import join_parts, read_metadata
from forestdata.motion import dataset_motion, motion_warnings
from forestdata.schema import EPISODE_META_FILE, FPS, availability_fraction, part_label


def summarize(root: str | os.PathLike) -> str:
    """Episodes, trajectories, sites, duration, frames, availability and label quality of a
    dataset folder or hub repo id (``forestdata.hub.resolve_dataset``)."""
    from forestdata.hub import resolve_dataset

    root = resolve_dataset(root)
    meta = read_metadata(root)
    eps = meta["episodes"]
    frames = sum(e["num_frames"] for e in eps)
    lines = [
        f"dataset      {Path(root)}  ({meta['repo_id']}, LeRobot {meta['codebase_version']})",
        f"trajectories {len({e['trajectory'] for e in eps})} ({len(eps)} LeRobot episodes)",
        f"sites        {', '.join(sorted({e['site'] for e in eps}))}",
        f"duration     {frames / FPS / 60:.1f} min ({frames} frames at {FPS} fps)",
        f"truth.*      {'yes' if meta['schema']['with_truth'] else 'no'}",
        f"metadata     {meta.get('source', 'meta/' + EPISODE_META_FILE)}",
        "availability " + "  ".join(f"{m} {v:.3f}" for m, v in availability_fraction(eps).items()),
        "",
        f"{'ep':>3}  {'trajectory':<24} {'part':>5} {'site':<20} {'dur s':>7}  {'coverage':>8}",
    ]
    for e in eps:
        q = e["quality"]
        lines.append(
            f"{e['episode_index']:>3}  {e['trajectory']:<24} "
            f"{part_label(e):>5} {e['site']:<20} "
            f"{e['duration_s']:>7.1f}  {q['heightmap_coverage']:>8.3f}"
        )
        if e.get("part_index", 0) == 0:  # the converter's figures are per trajectory
            flat = _flatten({k: v for k, v in q.items() if k not in SHOWN})
            lines += [f"       {k} = {_fmt(v)}" for k, v in flat.items()]
    trajectories = join_parts(eps, root)
    for i, m in dataset_motion(root, trajectories).items():
        name = trajectories[i]["trajectory"]
        lines += [f"warning: trajectory '{name}': motion {w}" for w in motion_warnings(m)]
    return "\n".join(lines)


#: Quality entries already shown in the summary columns.
SHOWN = ("modality_fraction", "heightmap_coverage")


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)
