"""Reporting: the fold files merged (``aggregate``: per-fold and pooled statistics, the
headline = average over folds of the median with its 95 % interval, the worst fold's ratio to
``control``, comparisons; the calibration of sampled entries, ``models/calibration.py``)
into ``results.json``, markdown tables, violin and reliability plots (``collect``); one
model's table (``summary_markdown``); plots of predicted velocities and of what a filtered
state decodes to."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from forestdata.models.aggregate import fmt_interval, gather, merge
from forestdata.models.calibration import add_calibration, calibration_markdown, plot_reliability
from forestdata.models.config import MODALITY_NAMES
from forestdata.models.metrics import MIN_CONTEXT, SPLITS
from forestdata.models.predictor import DynamicsModel
from forestdata.models.protocol import Predictor

from forestdata.errors import InputError
from forestdata.schema import DT


def collect(out_dir: str | Path, compare: list[str] | None = None) -> dict[str, Any]:
    """Merge the fold files of ``out_dir/folds`` (``aggregate.merge``: per-fold statistics
    over the training seeds, headlines with 95 % intervals, the worst fold's ratio to
    ``control``, the ``compare`` pairs ``A:B``) into ``results.json`` and ``results.md``, and
    draw the violin plots."""
    out = Path(out_dir)
    files = sorted((out / "folds").glob("*.json"), key=lambda p: int(p.stem.split("-", 1)[0]))
    if not files:
        raise FileNotFoundError(f"{out}/folds: no fold results to collect")
    folds = [json.loads(f.read_text()) for f in files]
    results = merge(folds, compare)
    add_calibration(results, folds)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "results.md").write_text(results_markdown(results))
    plot_reliability(out, results)
    samples = gather(folds)
    for split in (None, *SPLITS):
        pooled = {
            k[:3]: np.concatenate([e for seeds in by_fold.values() for e, _ in seeds]).tolist()
            for k, by_fold in samples.items()
            if k[3] == split
        }
        if split is None:
            plot_violins(out, pooled)
        elif pooled:
            plot_violins(out, pooled, suffix=f"_{split}", title=f"windows: {split}")
    return results


def _ratio(e: dict[str, Any]) -> str:
    w = e.get("worst_fold_ratio")
    return "-" if w is None else f"{w:.2f}x (fold {e['worst_fold']})"


def _horizon_table(results: dict[str, Any], h: str) -> list[str]:
    lines = [
        "",
        f"## Horizon {h}: final translation error (m)",
        "",
        "Headline: the mean over folds of the fold median (a fold's seeds averaged), with its "
        "95 % interval (bootstrap over folds); worst fold: the highest fold median over "
        "`control`'s on the same fold.",
        "",
        "| model | condition | headline [95 % interval] | worst fold / control | seeds "
        "| pooled median | q1 | q3 | mean | RMSE | n | skipped (pose break) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for model, conds in results["models"].items():
        for cname, hs in conds.items():
            if h not in hs:
                continue
            r, p = hs[h], hs[h]["pooled"]
            lines.append(
                f"| {model} | {cname} | {fmt_interval(r)} | {_ratio(r)} | {r['seeds']} "
                f"| {p['median']:.3f} | {p['q1']:.3f} | {p['q3']:.3f} | {p['mean']:.3f} "
                f"| {p['rmse']:.3f} | {p['n']} | {p['skipped_starts']} |"
            )
    return lines


def _split_table(results: dict[str, Any], h: str) -> list[str]:
    rows = [
        (model, cname, hs[h]["splits"])
        for model, conds in results["models"].items()
        for cname, hs in conds.items()
        if h in hs and "splits" in hs[h]
    ]
    if not rows:
        return []
    lines = [
        "",
        f"### Horizon {h} by terrain window (`truth.terrain`): ahead, the class changes inside "
        "the horizon; behind, it changed in the horizon before the start; steady, neither",
        "",
        "| model | condition | "
        + " | ".join(f"{s}: headline [95 % interval] | n" for s in SPLITS)
        + " |",
        "|---|---|" + "---|---|" * len(SPLITS),
    ]
    for model, cname, sp in rows:
        cells = [f"{fmt_interval(sp[s])} | {sp[s]['pooled']['n']}" if s in sp else "- | 0"
                 for s in SPLITS]  # fmt: skip
        lines.append(f"| {model} | {cname} | " + " | ".join(cells) + " |")
    return lines


def _fold_table(results: dict[str, Any], h: str) -> list[str]:
    fold_names = [f"{f['fold']}:{f['trajectory']}" for f in results["folds"]]
    lines = [
        "",
        f"### Per fold, horizon {h} (median m, the mean of the seeds')",
        "",
        "| model | condition | " + " | ".join(fold_names) + " |",
        "|---|---|" + "---|" * len(fold_names),
    ]
    for model, conds in results["models"].items():
        for cname, hs in conds.items():
            if h not in hs:
                continue
            by_fold = {s["fold"]: s["median"] for s in hs[h]["per_fold"]}
            cells = [f"{by_fold[f['fold']]:.3f}" if f["fold"] in by_fold else "-"
                     for f in results["folds"]]  # fmt: skip
            lines.append(f"| {model} | {cname} | " + " | ".join(cells) + " |")
    return lines


def _comparison_table(results: dict[str, Any]) -> list[str]:
    rows = results.get("comparisons") or []
    if not rows:
        return []
    lines = [
        "",
        "## Comparisons (`--compare A:B`)",
        "",
        "A - B: the mean over folds of the difference of the fold medians (each the mean of "
        "its seeds'), with its 95 % interval (paired bootstrap over folds); better: the "
        "interval below 0 (A lower), worse: above 0, tie: it holds 0.",
        "",
        "| A | B | horizon | A - B (m) [95 % interval] | folds | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lo, hi = r["interval"]
        lines.append(f"| {r['a']} | {r['b']} | {r['horizon']} | {r['value']:+.4f} "
                     f"[{lo:+.4f}, {hi:+.4f}] | {r['folds']} | {r['verdict']} |")  # fmt: skip
    return lines


def results_markdown(results: dict[str, Any]) -> str:
    """Markdown tables: per horizon the headlines with intervals and pooled statistics, the
    terrain windows, per fold; then the comparisons."""
    lines = [f"# Leave-one-trajectory-out results, site {results['site']}", ""]
    lines.append("Folds: " + ", ".join(f"{f['fold']}={f['trajectory']}" for f in results["folds"]))
    hnames = sorted({h for m in results["models"].values() for c in m.values() for h in c})
    for h in hnames:
        lines += _horizon_table(results, h) + _split_table(results, h) + _fold_table(results, h)
    lines += calibration_markdown(results) + _comparison_table(results)
    return "\n".join(lines) + "\n"


def plot_violins(
    out: Path,
    pooled: dict[tuple[str, str, str], list[float]],
    suffix: str = "",
    title: str | None = None,
) -> list[Path]:
    """One violin plot per horizon (``violin_<h><suffix>.png``): error distribution per model
    and condition, quartiles dotted, the median written on top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for h in sorted({k[2] for k in pooled}):
        keys = [k for k in pooled if k[2] == h and len(pooled[k]) > 1]
        if not keys:
            continue
        data = [np.asarray(pooled[k]) for k in keys]
        fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(keys)), 4))
        parts = ax.violinplot(data, showextrema=False)
        for body in parts["bodies"]:
            body.set_alpha(0.6)
        for i, d in enumerate(data, start=1):
            q1, med, q3 = np.percentile(d, [25, 50, 75])
            ax.hlines([q1, q3], i - 0.2, i + 0.2, linestyles="dotted", colors="k")
            ax.hlines(med, i - 0.25, i + 0.25, colors="k")
            ax.text(i, np.max(d), f"{med:.3f}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(range(1, len(keys) + 1))
        ax.set_xticklabels([f"{m}\n{c}" for m, c, _ in keys], fontsize=7, rotation=30)
        ax.set_ylabel(f"final translation error at {h} (m)")
        if title:
            ax.set_title(title, fontsize=9)
        fig.tight_layout()
        path = out / f"violin_{h}{suffix}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths


def summary_markdown(model: str, summary: dict[str, dict[str, dict]]) -> str:
    """A markdown table of one model's statistics per condition and horizon (and its
    calibration, where it was sampled)."""
    lines = [
        f"Final translation error (m) of `{model}`:",
        "",
        "| condition | horizon | median | q1 | q3 | mean | RMSE | n |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cname, hs in summary.items():
        for hname, r in hs.items():
            lines.append(
                f"| {cname} | {hname} | {r['median']:.3f} | {r['q1']:.3f} | {r['q3']:.3f} "
                f"| {r['mean']:.3f} | {r['rmse']:.3f} | {r['n']} |"
            )
    lines += calibration_markdown({"models": {model: summary}})  # entries with --samples
    return "\n".join(lines) + "\n"


def plot_velocity_predictions(
    predictor: Predictor,
    window: dict,
    path: Path,
    condition: tuple[str, ...] = MODALITY_NAMES,
    horizon: int = 10,
    every: int = 20,
    frames: int = 300,
) -> Path:
    """Predicted vs measured forward velocity: the measured ``linear_velocity.x`` over the first
    ``frames`` frames, and the ``horizon``-step prediction from every ``every``-th start."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = min(len(window["action"]), frames + horizon + 1)
    starts = np.arange(MIN_CONTEXT, n - horizon, every)
    lin, _ = predictor.predict_episode(window, condition, starts, horizon)
    t = np.arange(n) * DT
    fig, ax = plt.subplots(figsize=(9, 3))
    measured = window["linear_velocity"][:n, 0].numpy()
    ok = window["available"][:n, MODALITY_NAMES.index("linear_velocity")].numpy()
    ax.plot(t[ok], measured[ok], "k.", ms=2, label="measured")
    ax.plot(t, window["action"][:n, 0].numpy(), color="0.7", lw=1, label="command")
    for i, s in enumerate(starts):
        ax.plot(t[s + 1 : s + 1 + horizon], lin[i, :, 0].numpy(), "C1", lw=1.2,
                label="predicted" if i == 0 else None)  # fmt: skip
    ax.set_xlabel("time (s)")
    ax.set_ylabel("forward velocity (m/s)")
    ax.set_title(f"{predictor.name}: {horizon * DT:g} s predictions")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


def plot_decoded_images(
    predictor: DynamicsModel,
    window: dict,
    path: Path,
    condition: tuple[str, ...] = ("camera",),
    frames: tuple[int, ...] = (20, 80, 140, 200),
) -> Path:
    """What a filtered state holds: the camera and the heightmap (mean height) decoded from
    the posterior of a model filtering only ``condition``, beside the observed ones (pooled to
    the model's image size) at ``frames`` of ``window``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model, norm = predictor.model, predictor.normalizer
    shown = [m for m in ("camera", "lidar") if m in model.modalities]
    if not shown:
        raise InputError(f"{predictor.name}: no image modality to decode")
    n = len(window["action"])
    frames = tuple(f for f in frames if f < n) or (n - 1,)
    inp = predictor.inputs(window, condition)  # targets kept; availability only ``condition``
    with torch.no_grad():
        f = model.filter(inp, sample=False)
        decoded = model.decode(f.beliefs, f.states, tuple(shown))
    fig, axes = plt.subplots(2 * len(shown), len(frames), figsize=(2 * len(frames), 4 * len(shown)),
                             squeeze=False)  # fmt: skip
    for i, m in enumerate(shown):
        for j, t in enumerate(frames):
            pair = [
                ("observed", norm.denormalize(m, inp.targets[m][0, t]).cpu().numpy()),
                ("decoded", norm.denormalize(m, decoded[m][0, t]).cpu().numpy()),
            ]
            low = min(float(img[0].min()) for _, img in pair)
            high = max(float(img[0].max()) for _, img in pair)
            for row, (label, img) in enumerate(pair):
                ax = axes[2 * i + row, j]
                if m == "camera":  # the model's camera space is RGB in [0, 1]
                    ax.imshow(img.transpose(1, 2, 0).clip(0, 1))
                else:  # heightmap channel 0: mean height (m), one colour scale per pair
                    ax.imshow(img[0], cmap="terrain", vmin=low, vmax=high)
                ax.set_xticks([])
                ax.set_yticks([])
                ax.set_title(f"{m} {label}, t={t * DT:.0f} s", fontsize=7)
    fig.suptitle(f"{predictor.name}: decoded from a state filtered on "
                 f"{', '.join(condition)} only", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)
