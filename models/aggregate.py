"""The fold files of a leave-one-trajectory-out run merged into results (``report.collect``
writes them): per model, condition, horizon and terrain window, the per-fold statistics, the
headline with its 95 % interval, the worst fold's ratio to ``control``; and the named paired
comparisons (``--compare A:B``).

Per fold, a model's training seeds (``folder.seed_key``: ``<model>``, ``<model>.seed1`` ...)
are averaged: each statistic of the fold (median, quartiles, mean, RMSE of the final
translation error, m) is the mean over its seeds, and ``seed_medians`` keeps the seeds'
medians. The headline is the mean over folds of the fold median (folds with no scored start
left out); its interval and the comparisons are ``models/stats.py``'s bootstrap over folds
with the seeds inside. ``pooled``: every scored start of every fold and seed together.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from forestdata.models.folder import split_seed_key
from forestdata.models.metrics import SPLITS, summarize
from forestdata.models.stats import RESAMPLES, RNG_SEED, mean_interval, paired_difference

from forestdata.errors import InputError

STATS = ("n", "median", "q1", "q3", "mean", "rmse")
#: What every interval of the results is (results.json ``interval_method``).
INTERVAL_METHOD = {
    "level": 0.95,
    "method": "expanded percentile bootstrap over folds, the seeds' mean inside a fold",
    "resamples": RESAMPLES,
    "rng_seed": RNG_SEED,
}

Key = tuple[str, str, str, str | None]  # model, condition, horizon, terrain window (None: all)


def _windows(r: dict[str, Any]) -> np.ndarray | None:
    """Per scored start, its terrain window (index in ``SPLITS``); a result written before the
    three windows (``transition`` only) has its ``ahead`` starts only (the rest -1)."""
    if "terrain_window" in r:
        return np.asarray(r["terrain_window"], dtype=np.int64)
    if "transition" in r:
        return np.where(np.asarray(r["transition"], dtype=bool), SPLITS.index("ahead"), -1)
    return None


#: Per fold, one (errors (m), starts not scored) pair per training seed.
Seeds = dict[int, list[tuple[np.ndarray, int]]]


def gather(folds: list[dict[str, Any]]) -> dict[Key, Seeds]:
    """``{(model, condition, horizon, window): {fold: [(errors, skipped) of each seed]}}``
    from the fold files; window None: every scored start."""
    out: dict[Key, Seeds] = {}

    def add(key: Key, fold: int, errors: np.ndarray, skipped: int) -> None:
        out.setdefault(key, {}).setdefault(fold, []).append((errors, skipped))

    for f in folds:
        for key, conds in f["models"].items():
            model, _ = split_seed_key(key)
            for cname, hs in conds.items():
                for hname, r in hs.items():
                    errors = np.asarray(r["pose_error"], dtype=float)
                    add((model, cname, hname, None), f["fold"], errors, r.get("skipped_starts", 0))
                    windows = _windows(r)
                    if windows is None:
                        continue
                    for i, name in enumerate(SPLITS):
                        if (windows == -1).any() and name != "ahead":
                            continue  # a result of before the three windows: ahead only
                        add((model, cname, hname, name), f["fold"], errors[windows == i], 0)
    return out


def _fold_stats(seeds: list[tuple[np.ndarray, int]]) -> dict[str, Any]:
    """A fold's statistics: each the mean over its seeds; ``seed_medians`` the seeds'."""
    per_seed = [summarize(e) for e, _ in seeds]
    stats: dict[str, Any] = {k: float(np.mean([s[k] for s in per_seed])) for k in STATS}
    stats["n"] = int(per_seed[0]["n"])
    stats["skipped_starts"] = int(seeds[0][1])
    stats["seed_medians"] = [s["median"] for s in per_seed]
    return stats


def entry(by_fold: Seeds, trajectories: dict[int, str]) -> dict[str, Any]:
    """One (model, condition, horizon, window)'s results from its folds' seed errors."""
    per_fold = [
        {"fold": k, "trajectory": trajectories[k], **_fold_stats(by_fold[k])}
        for k in sorted(by_fold)
    ]
    est = mean_interval([f["seed_medians"] for f in per_fold if f["n"]])
    pooled = np.concatenate([e for k in sorted(by_fold) for e, _ in by_fold[k]])
    skipped = sum(f["skipped_starts"] for f in per_fold)
    return {
        "pooled": {**summarize(pooled), "skipped_starts": skipped},
        "per_fold": per_fold,
        "headline_median": est.value,
        "interval": [est.low, est.high],
        "seeds": max(len(by_fold[k]) for k in by_fold),
    }


def add_worst_fold(entries: dict[Key, dict[str, Any]]) -> None:
    """Beside every entry: its highest fold median over ``control``'s on the same fold (all
    modalities, same horizon and window), ``worst_fold_ratio``, and that fold, ``worst_fold``."""
    for (_, _, h, split), e in entries.items():
        ref = entries.get(("control", "all", h, split))
        if ref is None:
            continue
        control = {f["fold"]: f["median"] for f in ref["per_fold"] if f["n"]}
        ratios = {
            f["fold"]: f["median"] / control[f["fold"]]
            for f in e["per_fold"]
            if f["n"] and control.get(f["fold"])
        }
        if ratios:
            worst = max(ratios, key=ratios.get)
            e["worst_fold_ratio"], e["worst_fold"] = float(ratios[worst]), worst


def parse_comparison(spec: str) -> tuple[tuple[str, str], tuple[str, str]]:
    """``A:B`` with ``A`` and ``B`` each ``model`` or ``model/condition`` (condition
    ``all`` when not given) -> ``((model, condition), (model, condition))``."""
    sides = spec.split(":")
    if len(sides) != 2 or not all(sides):
        raise InputError(f"--compare {spec!r}: expected A:B (each MODEL or MODEL/CONDITION)")
    out = []
    for side in sides:
        model, _, cond = side.partition("/")
        out.append((model, cond or "all"))
    return out[0], out[1]


def _fold_values(entries: dict[Key, dict], key: Key) -> dict[int, list[float]]:
    return {f["fold"]: f["seed_medians"] for f in entries[key]["per_fold"] if f["n"]}


def comparisons(entries: dict[Key, dict[str, Any]], specs: list[str]) -> list[dict[str, Any]]:
    """Each ``--compare`` spec at every horizon both sides were scored at: the paired
    difference A - B (m), its interval and ``better | worse | tie`` (better: A lower)."""
    rows = []
    for spec in specs:
        a, b = parse_comparison(spec)
        for side in (a, b):
            if not any(k[:2] == side for k in entries):
                known = sorted({f"{m}/{c}" for m, c, _, _ in entries})
                raise InputError(f"--compare {spec!r}: no results for {'/'.join(side)} "
                                 f"(results: {', '.join(known)})")  # fmt: skip
        for h in sorted({k[2] for k in entries}):
            ka, kb = (*a, h, None), (*b, h, None)
            if ka not in entries or kb not in entries:
                continue
            est = paired_difference(_fold_values(entries, ka), _fold_values(entries, kb))
            rows.append({"a": "/".join(a), "b": "/".join(b), "horizon": h, **est.to_dict()})
    return rows


def merge(folds: list[dict[str, Any]], compare: list[str] | None = None) -> dict[str, Any]:
    """``results.json``'s content from the fold files (module docstring)."""
    trajectories = {f["fold"]: f["trajectory"] for f in folds}
    entries = {key: entry(by_fold, trajectories) for key, by_fold in gather(folds).items()}
    add_worst_fold(entries)
    results: dict[str, Any] = {
        "site": folds[0]["site"],
        "folds": [{"fold": f["fold"], "trajectory": f["trajectory"]} for f in folds],
        "interval_method": INTERVAL_METHOD,
        "models": {},
    }
    for (model, cname, hname, split), e in entries.items():
        if split is not None:
            continue
        splits = {s: entries[(model, cname, hname, s)] for s in SPLITS
                  if (model, cname, hname, s) in entries}  # fmt: skip
        if splits:
            e["splits"] = splits
        results["models"].setdefault(model, {}).setdefault(cname, {})[hname] = e
    results["comparisons"] = comparisons(entries, compare or [])
    return results


def fmt_interval(e: dict[str, Any], digits: int = 3) -> str:
    """``0.087 [0.080, 0.095]`` of an entry (``-`` without an interval)."""
    lo, hi = e.get("interval", [math.nan, math.nan])
    head = f"{e['headline_median']:.{digits}f}"
    return head if math.isnan(lo) else f"{head} [{lo:.{digits}f}, {hi:.{digits}f}]"
