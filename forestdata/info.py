"""``forestdata info ROOT``: a plain-text summary of a dataset from its metadata."""

from __future__ import annotations

import os
from pathlib import Path

from forestdata.dataset import availability_fraction, read_episode_meta
from forestdata.schema import FPS


def summarize(root: str | os.PathLike) -> str:
    """Episodes, trajectories, sites, duration, frames, availability and label quality."""
    meta = read_episode_meta(root)
    eps = meta["episodes"]
    frames = sum(e["num_frames"] for e in eps)
    lines = [
        f"dataset      {Path(root)}  ({meta['repo_id']}, LeRobot {meta['codebase_version']})",
        f"episodes     {len(eps)}",
        f"sites        {', '.join(sorted({e['site'] for e in eps}))}",
        f"duration     {frames / FPS / 60:.1f} min ({frames} frames at {FPS} fps)",
        f"truth.*      {'yes' if meta['schema']['with_truth'] else 'no'}",
        "availability " + "  ".join(f"{m} {v:.3f}" for m, v in availability_fraction(eps).items()),
        "",
        f"{'ep':>3}  {'trajectory':<24} {'site':<20} {'dur s':>7}  quality",
    ]
    for e in eps:
        q = {k: v for k, v in e["quality"].items() if k != "modality_fraction"}
        quality = "  ".join(f"{k}={_fmt(v)}" for k, v in q.items())
        lines.append(
            f"{e['episode_index']:>3}  {e['trajectory']:<24} {e['site']:<20} "
            f"{e['duration_s']:>7.1f}  {quality}"
        )
    return "\n".join(lines)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    return str(v)
