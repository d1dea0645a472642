"""The paper's evaluation of one predictor on some episodes: pose errors (``metrics``) per
modality condition and horizon, pooled over the episodes.

Which conditions a predictor is evaluated under follows its protocol attributes
(``applicable``): the modalities it requires, the ones it reads, whether it supports ablation.
Leave-one-trajectory-out folds are scheduled by ``folds``; their results are merged, tabulated
and plotted by ``report``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from forestdata.models.calibration import sampled_scores, summarize_calibration
from forestdata.models.config import CONDITIONS
from forestdata.models.data import episode_window
from forestdata.models.metrics import (
    HORIZONS,
    SPLITS,
    pose_errors,
    scored_starts,
    summarize,
    terrain_windows,
)
from forestdata.models.protocol import META_FILE, Predictor
from forestdata.models.zoo import get_entry

from forestdata.errors import InputError

#: The per-start lists of a result (one entry per scored start); the rest is its summary.
PER_START = ("pose_error", "transition", "terrain_window", "region_level", "energy_score")


def applicable(predictor: Predictor, condition: tuple[str, ...]) -> bool:
    """A predictor is evaluated under a condition if it has the modalities it requires; the
    ones without ablation support (``rssm-concat``, and the baselines, whose predictions are the
    same under every condition) only under ``all``; a learned model only under conditions that
    keep at least one of its modalities."""
    if not set(predictor.required) <= set(condition):
        return False
    known = predictor.modalities  # a learned model's modalities (None: reads no observation)
    if known is not None and not set(known) & set(condition):
        return False
    return predictor.ablation or tuple(condition) == CONDITIONS["all"]


def get_predictor(name: str, folder: Path | None = None, device: str = "auto") -> Predictor:
    """A baseline by name, or the trained model of entry ``name`` in ``folder`` (a learned RSSM:
    a folder or a hub repo id)."""
    entry = get_entry(name)
    if entry.learned and folder is None:
        raise InputError(f"{name} is a learned model: give its trained folder")
    return entry.model.load_folder(folder if entry.learned else None, device)


def predictor_of(spec: str | Path, device: str = "auto") -> Predictor:
    """A baseline by name (``control``), or the trained folder ``spec`` of any learned entry
    (its ``meta.json`` names the entry)."""
    folder = Path(spec)
    if not folder.is_dir():
        entry = get_entry(str(spec))  # an unknown name is an UnknownNameError
        if entry.learned:
            raise InputError(f"{spec} is a learned model: give its trained folder")
        return entry.model.load_folder(None)
    meta = folder / META_FILE
    if not meta.is_file():
        raise InputError(f"{folder}: not a trained model folder (no {META_FILE})")
    return get_predictor(json.loads(meta.read_text())["model"], folder, device)


def evaluate_predictor(
    predictor: Predictor,
    ds,
    episodes: list[int],
    conditions: dict[str, tuple[str, ...]] | None = None,
    horizons: dict[str, int] | None = None,
    stride: int = 1,
    progress: bool = False,
    samples: int = 0,
) -> dict[str, dict[str, Any]]:
    """Errors of one predictor on some episodes: ``{condition: {horizon: {...}}}`` with the
    pooled error lists and their summary. ``progress``: a bar on stderr, one step per
    condition, horizon and episode scored. ``samples=K > 0``: for a predictor that
    ``can_sample``, also the calibration of ``K`` samples (``models/calibration.py``):
    per scored start ``region_level`` and ``energy_score``, and their ``calibration``
    summary (episode ``e``'s draws seeded with ``e``)."""
    from tqdm import tqdm

    conditions = conditions or CONDITIONS
    horizons = horizons or HORIZONS
    out: dict[str, dict[str, Any]] = {}
    # a predictor may read more than the loader's window (the gbm-truth oracle: truth.*)
    windows = {e: {**episode_window(ds, e), **predictor.window_extras(ds, e)} for e in episodes}
    terrain = {e: ds.arrays(e).get("truth.terrain") for e in episodes}
    split = all(t is not None for t in terrain.values())
    kept = {c: cond for c, cond in conditions.items() if applicable(predictor, cond)}
    bar = tqdm(
        total=len(kept) * len(horizons) * len(episodes),
        desc=f"scoring {predictor.name}".rstrip(),
        unit="run",
        disable=not progress,
    )
    sampled = samples if predictor.can_sample else 0
    for cname, cond in kept.items():
        out[cname] = {}
        for hname, h in horizons.items():
            scored = []
            for e in episodes:
                bar.set_postfix_str(f"{cname} {hname}", refresh=False)
                scored.append(_score_episode(predictor, windows[e], cond, h, stride, sampled, e))
                if split:
                    scored[-1]["terrain_window"] = terrain_windows(
                        terrain[e], scored[-1]["starts"], h
                    )
                bar.update(1)
            out[cname][hname] = _pooled(scored, split, sampled)
    bar.close()
    return out


def _score_episode(
    predictor: Predictor,
    window: dict,
    condition: tuple[str, ...],
    horizon: int,
    stride: int,
    samples: int,
    seed: int,
) -> dict[str, Any]:
    """One episode's ``pose_errors`` and, with ``samples``, its ``sampled_scores``."""
    r = pose_errors(predictor, window, condition, horizon, stride)
    if samples:
        starts, _ = scored_starts(window, horizon, stride)
        r.update(sampled_scores(predictor, window, condition, starts, horizon, samples, seed))
    return r


def _pooled(scored: list[dict[str, Any]], split: bool, samples: int) -> dict[str, Any]:
    """The result of one condition and horizon from its episodes' ``_score_episode``."""
    pe_all = np.concatenate([r["pose_error"] for r in scored])
    ve_all = np.concatenate([r["velocity_error"] for r in scored])
    res = {
        "pose_error": pe_all.tolist(),
        "velocity_error_mean": float(ve_all.mean()) if ve_all.size else float("nan"),
        # starts not scored: their horizon crosses a pose break or an invalid pose
        "skipped_starts": sum(r["skipped"] for r in scored),
        **summarize(pe_all),
    }
    if split:  # per scored start: its terrain window (metrics.SPLITS)
        window = np.concatenate([r["terrain_window"] for r in scored])
        res["terrain_window"] = window.tolist()
        res["splits"] = {s: summarize(pe_all[window == i]) for i, s in enumerate(SPLITS)}
    if samples:
        levels = np.concatenate([r["region_level"] for r in scored])
        scores = np.concatenate([r["energy_score"] for r in scored])
        res["region_level"], res["energy_score"] = levels.tolist(), scores.tolist()
        res["calibration"] = {**summarize_calibration(levels, scores), "samples": samples}
    return res
