"""The paper's comparisons (issue 24 items 3, 5, 6) decided by intervals over folds, from the
collected results of ``models.report.collect`` (``results.json``).

A comparison of A with B is the paired difference of their per-fold seed means of the fold
median error (``models/stats.py``): ``better`` where its 95 % interval lies below 0 (A's error
lower), ``worse`` above, ``tie`` where it holds 0. A ratio against a threshold (the paper's
0.45x ``control``) is decided the same way against the threshold. ``docs/results.md`` and its
summary are written from these rows (``forestdata/results.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from forestdata.models.stats import Estimate, mean_interval, paired_difference, paired_ratio

#: The paper's 3 s comparisons (issue 24 item 3): (label, A, B); A and B are (model, condition).
FOREST_COMPARISONS: tuple[tuple[str, tuple[str, str], tuple[str, str]], ...] = (
    ("all: `mrssm-newelbo` below `rssm-concat`", ("mrssm-newelbo", "all"), ("rssm-concat", "all")),
    ("proprioception only: `mrssm-newelbo` below `ridge`",
     ("mrssm-newelbo", "proprioception"), ("ridge", "proprioception")),
    ("vision only: `mrssm-newelbo` below `ridge`",
     ("mrssm-newelbo", "vision"), ("ridge", "vision")),
)  # fmt: skip
#: ``mrssm-newelbo`` with every modality at 3 s, at most this ratio to ``control``.
FOREST_RATIO_TARGET = 0.45
#: At windows with a terrain change ahead: all modalities at least this much lower than
#: proprioception (issue 24 item 5), the interval of the difference excluding 0.
ANTICIPATION_GAIN = 0.30
#: A learned entry on every fold under every condition: at most this ratio to ``control``.
WORST_FOLD_TARGET = 1.0


@dataclass(frozen=True)
class Row:
    """One comparison: its label, the estimate (a difference in m, or a ratio) and whether it
    is a ratio."""

    label: str
    estimate: Estimate
    ratio: bool = False

    @property
    def verdict(self) -> str:
        return self.estimate.verdict


def entry(res: dict, model: str, cond: str, h: str, split: str | None = None) -> dict | None:
    """The results entry of ``model`` under ``cond`` at horizon ``h`` (a split's), or None."""
    try:
        r = res["models"][model][cond][h]
        return r["splits"][split] if split else r
    except KeyError:
        return None


def fold_values(
    res: dict, model: str, cond: str, h: str, split: str | None = None
) -> dict[int, list[float]]:
    """``{fold: the seeds' fold medians}`` (m) of one entry; folds with no scored window left
    out; results written before seeds: the one median."""
    r = entry(res, model, cond, h, split)
    if r is None:
        return {}
    return {
        f["fold"]: list(f.get("seed_medians", [f["median"]]))
        for f in r["per_fold"]
        if f["n"] and not math.isnan(f["median"])
    }


def difference(res: dict, a: tuple[str, str], b: tuple[str, str], h: str,
               split: str | None = None) -> Estimate:  # fmt: skip
    """A minus B (m), paired over folds, with its interval and verdict."""
    return paired_difference(fold_values(res, *a, h, split), fold_values(res, *b, h, split))


def ratio(res: dict, a: tuple[str, str], b: tuple[str, str], h: str, split: str | None = None,
          threshold: float = 1.0) -> Estimate:  # fmt: skip
    """A over B, paired over folds, with its interval and verdict against ``threshold``."""
    return paired_ratio(
        fold_values(res, *a, h, split), fold_values(res, *b, h, split), threshold=threshold
    )


def forest_rows(res: dict, h: str = "3s") -> list[Row]:
    """The paper's forest comparisons at ``h``: the ratio to ``control``, the named pairs, and
    ``mrssm-newelbo`` against ``mrssm-mvae`` under every condition both were scored under."""
    rows = [
        Row(
            f"all: `mrssm-newelbo` <= {FOREST_RATIO_TARGET}x `control`",
            ratio(
                res, ("mrssm-newelbo", "all"), ("control", "all"), h, threshold=FOREST_RATIO_TARGET
            ),  # fmt: skip
            ratio=True,
        )
    ]
    rows += [Row(label, difference(res, a, b, h)) for label, a, b in FOREST_COMPARISONS]
    if "rssm-concat-matched" in res["models"]:  # does compute explain the concatenation's lead?
        rows.append(
            Row(
                "all: `mrssm-newelbo` below `rssm-concat-matched` (the same filtering compute)",
                difference(res, ("mrssm-newelbo", "all"), ("rssm-concat-matched", "all"), h),
            )
        )
    conds = res["models"].get("mrssm-newelbo", {})
    for c in [c for c in conds if c in res["models"].get("mrssm-mvae", {})]:
        rows.append(
            Row(
                f"{c}: `mrssm-newelbo` below `mrssm-mvae`",
                difference(res, ("mrssm-newelbo", c), ("mrssm-mvae", c), h),
            )
        )
    return rows


def faithful_rows(
    study: dict, faithful: dict, h: str, model: str = "mrssm-newelbo"
) -> list[tuple[str, Estimate, Estimate, Estimate]]:
    """What the project's additions buy (issue 24 item 4): ``model`` under the ``study`` preset
    (``study``: the forest study's results) against the ``faithful`` preset (``faithful``: the
    same folds, its own results), paired over folds with the same training seeds (the study's
    first seeds, as many as the faithful run has). Per condition both have: (condition, the
    study preset's headline, the faithful preset's, study minus faithful: ``better`` where the
    study preset is lower)."""
    rows = []
    for c in faithful["models"].get(model, {}):
        if entry(study, model, c, h) is None or entry(faithful, model, c, h) is None:
            continue
        ours, theirs = fold_values(study, model, c, h), fold_values(faithful, model, c, h)
        ours = {f: ours[f][: len(v)] for f, v in theirs.items() if f in ours}
        theirs = {f: v for f, v in theirs.items() if f in ours}
        folds = sorted(ours)
        rows.append((
            c,
            mean_interval([ours[f] for f in folds]),
            mean_interval([theirs[f] for f in folds]),
            paired_difference(ours, theirs),
        ))  # fmt: skip
    return rows


def anticipation_rows(res: dict, h: str = "1s", split: str = "ahead") -> list[tuple[Row, Row]]:
    """At the ``split`` windows: all modalities (``mrssm-newelbo``) against each proprioception
    reference, and the oracle (``gbm-truth``) against ``ridge`` on proprioception: pairs of
    (the ratio of A to B, threshold ``1 - ANTICIPATION_GAIN``; the difference A - B)."""
    pairs = [
        ("`mrssm-newelbo` all against `mrssm-newelbo-proprio` (trained on proprioception)",
         ("mrssm-newelbo", "all"), ("mrssm-newelbo-proprio", "all")),
        ("`mrssm-newelbo` all against itself with proprioception only (removed at test time)",
         ("mrssm-newelbo", "all"), ("mrssm-newelbo", "proprioception")),
        ("the oracle `gbm-truth` against `ridge` on proprioception",
         ("gbm-truth", "all"), ("ridge", "proprioception")),
    ]  # fmt: skip
    out = []
    for label, a, b in pairs:
        if entry(res, *a, h, split) is None or entry(res, *b, h, split) is None:
            continue
        r = ratio(res, a, b, h, split, threshold=1 - ANTICIPATION_GAIN)
        out.append((Row(label, r, ratio=True), Row(label, difference(res, a, b, h, split))))
    return out


def anticipation_met(ratio_row: Row, diff_row: Row) -> bool | None:
    """The target of issue 24 item 5: at least ``ANTICIPATION_GAIN`` lower (point estimate),
    the difference's interval below 0; None when not measured."""
    if math.isnan(ratio_row.estimate.value) or diff_row.verdict == "-":
        return None
    return 1 - ratio_row.estimate.value >= ANTICIPATION_GAIN and diff_row.verdict == "better"


def worst_learned_fold(res: dict, learned: set[str]) -> tuple[float, str] | None:
    """The highest worst-fold ratio to ``control`` of a learned entry under any condition and
    horizon, and which entry it is (``model/condition horizon``); None without any."""
    worst = None
    for model, conds in res["models"].items():
        if model not in learned:
            continue
        for c, hs in conds.items():
            for h, r in hs.items():
                w = r.get("worst_fold_ratio")
                if w is not None and not math.isnan(w) and (worst is None or w > worst[0]):
                    worst = (w, f"{model}/{c} {h}, fold {r.get('worst_fold')}")
    return worst
