"""Reporting: the fold files merged into per-fold and pooled statistics (median, quartiles,
mean, RMSE; headline = average over folds of the median) with ``results.json``, markdown
tables and violin plots (``collect``); one model's table (``summary_markdown``); plots of
predicted velocities and of what a filtered state decodes to."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from forestdata.models.config import MODALITY_NAMES
from forestdata.models.metrics import MIN_CONTEXT, SPLITS, summarize
from forestdata.models.predictor import DynamicsModel
from forestdata.models.protocol import Predictor

from forestdata.errors import InputError
from forestdata.schema import DT


def collect(out_dir: str | Path) -> dict[str, Any]:
    """Merge the fold files of ``out_dir/folds``: per-fold and pooled statistics, the headline
    (average over folds of the median), ``results.json``, ``results.md`` and violin plots."""
    out = Path(out_dir)
    files = sorted((out / "folds").glob("*.json"), key=lambda p: int(p.stem.split("-", 1)[0]))
    if not files:
        raise FileNotFoundError(f"{out}/folds: no fold results to collect")
    folds = [json.loads(f.read_text()) for f in files]
    results: dict[str, Any] = {"site": folds[0]["site"], "folds": [], "models": {}}
    pooled: dict[tuple[str, str, str], list[float]] = {}
    per_fold: dict[tuple[str, str, str], list[dict]] = {}
    # the same, per terrain split, for fold files that have one (key + (split,))
    split_pooled: dict[tuple[str, str, str, str], list[float]] = {}
    split_folds: dict[tuple[str, str, str, str], list[dict]] = {}
    for f in folds:
        results["folds"].append({"fold": f["fold"], "trajectory": f["trajectory"]})
        fold = {"fold": f["fold"], "trajectory": f["trajectory"]}
        for model, conds in f["models"].items():
            for cname, hs in conds.items():
                for hname, r in hs.items():
                    key = (model, cname, hname)
                    pooled.setdefault(key, []).extend(r["pose_error"])
                    stats = {k: r[k] for k in ("n", "median", "q1", "q3", "mean", "rmse")}
                    stats["skipped_starts"] = r.get("skipped_starts", 0)  # older fold files: 0
                    per_fold.setdefault(key, []).append({**fold, **stats})
                    if "transition" not in r:
                        continue
                    transition = np.asarray(r["transition"], dtype=bool)
                    errors = np.asarray(r["pose_error"])
                    for name, sel in (("transition", transition), ("steady", ~transition)):
                        split_pooled.setdefault(key + (name,), []).extend(errors[sel].tolist())
                        split_folds.setdefault(key + (name,), []).append(
                            {**fold, **summarize(errors[sel])}
                        )
    for (model, cname, hname), errs in pooled.items():
        folds_stats = per_fold[(model, cname, hname)]
        skipped = sum(s["skipped_starts"] for s in folds_stats)
        entry = {
            "pooled": {**summarize(np.asarray(errs)), "skipped_starts": skipped},
            "per_fold": folds_stats,
            "headline_median": _headline(folds_stats),
        }
        splits = {
            name: {
                "pooled": summarize(np.asarray(split_pooled[(model, cname, hname, name)])),
                "per_fold": split_folds[(model, cname, hname, name)],
                "headline_median": _headline(split_folds[(model, cname, hname, name)]),
            }
            for name in SPLITS
            if (model, cname, hname, name) in split_pooled
        }
        if splits:
            entry["splits"] = splits
        results["models"].setdefault(model, {}).setdefault(cname, {})[hname] = entry
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "results.md").write_text(results_markdown(results))
    plot_violins(out, pooled)
    for name in SPLITS:
        part = {k[:3]: v for k, v in split_pooled.items() if k[3] == name}
        plot_violins(out, part, suffix=f"_{name}", title=f"windows: {name}")
    return results


def _headline(folds_stats: list[dict]) -> float:
    """The average over folds of the median (folds with no scored start left out)."""
    medians = [s["median"] for s in folds_stats if s["n"]]
    return float(np.mean(medians)) if medians else float("nan")


def results_markdown(results: dict[str, Any]) -> str:
    """Markdown tables: headline and pooled statistics per horizon, then per fold."""
    lines = [f"# Leave-one-trajectory-out results, site {results['site']}", ""]
    lines.append("Folds: " + ", ".join(f"{f['fold']}={f['trajectory']}" for f in results["folds"]))
    hnames = sorted({h for m in results["models"].values() for c in m.values() for h in c})
    for h in hnames:
        lines += [
            "",
            f"## Horizon {h}: final translation error (m)",
            "",
            "| model | condition | headline (mean of fold medians) | pooled median | q1 "
            "| q3 | mean | RMSE | n | skipped (pose break) |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for model, conds in results["models"].items():
            for cname, hs in conds.items():
                if h not in hs:
                    continue
                r, p = hs[h], hs[h]["pooled"]
                lines.append(
                    f"| {model} | {cname} | {r['headline_median']:.3f} | {p['median']:.3f} | "
                    f"{p['q1']:.3f} | {p['q3']:.3f} | {p['mean']:.3f} | {p['rmse']:.3f} | "
                    f"{p['n']} | {p['skipped_starts']} |"
                )
        split_rows = [
            (model, cname, hs[h]["splits"])
            for model, conds in results["models"].items()
            for cname, hs in conds.items()
            if h in hs and "splits" in hs[h]
        ]
        if split_rows:
            lines += [
                "",
                f"### Horizon {h} by terrain transition (the class under the robot changes "
                "inside the horizon, `truth.terrain`)",
                "",
                "| model | condition | transition: headline | pooled median | n "
                "| steady: headline | pooled median | n |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for model, cname, sp in split_rows:
                cells = []
                for name in SPLITS:
                    r = sp.get(name, {"headline_median": float("nan"), "pooled": summarize([])})
                    p = r["pooled"]
                    cells.append(f"{r['headline_median']:.3f} | {p['median']:.3f} | {p['n']}")
                lines.append(f"| {model} | {cname} | " + " | ".join(cells) + " |")
        lines += ["", f"### Per fold, horizon {h} (median m)", ""]
        fold_names = [f"{f['fold']}:{f['trajectory']}" for f in results["folds"]]
        lines += [
            "| model | condition | " + " | ".join(fold_names) + " |",
            "|---|---|" + "---|" * len(fold_names),
        ]
        for model, conds in results["models"].items():
            for cname, hs in conds.items():
                if h not in hs:
                    continue
                by_fold = {s["fold"]: s["median"] for s in hs[h]["per_fold"]}
                cells = [
                    f"{by_fold[f['fold']]:.3f}" if f["fold"] in by_fold else "-"
                    for f in results["folds"]
                ]
                lines.append(f"| {model} | {cname} | " + " | ".join(cells) + " |")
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
    """A markdown table of one model's statistics per condition and horizon."""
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
