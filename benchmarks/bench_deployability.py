"""The deployability gap: the leave-one-out 3 s error when the filter reads what a robot has
online (the online front end's causal velocities) instead of the dataset's velocity inputs
(``observation.velocity.*``: the smoothed labels in a dataset written before the causal
velocities, cache format 1; the converter's own causal velocities since, when the two
columns measure how far the offline forward filter is from the online front end's).

    python benchmarks/bench_deployability.py STUDY [STUDY ...] [--models mrssm-newelbo,ridge]

STUDY: a ``forestdata reproduce`` study folder (``STUDY/dataset``, ``STUDY/bags``,
``STUDY/eval/folds/K-TRAJ/MODEL``: the models of fold K, trained without trajectory TRAJ).
For each fold, the held-out trajectory's bags are replayed through
``conversion.online.causal_velocities`` (one row per dataset frame); the fold's models are
scored on the held-out episode twice, with the dataset's inputs and with the causal velocities and
their flags in place of ``linear_velocity``, ``angular_velocity`` (scoring: the dataset's
poses either way). Prints per model and condition the mean 3 s error over the folds with
dataset's inputs, with causal inputs, and the paired difference with its range over folds; then the
paper's velocity-reading comparisons (``PAIRS``) as paired differences of the fold medians with
their intervals, with the dataset's inputs and with causal inputs.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np


def causal_window(window: dict, causal: dict) -> dict:
    """``window`` with the causal velocities and their availability flags as inputs."""
    import torch
    from forestdata.models.config import MODALITY_NAMES

    n = len(window["action"])
    for k, v in causal.items():
        if len(v) != n:
            raise SystemExit(f"causal {k} has {len(v)} frames, the episode {n}")
    out = dict(window)
    out["linear_velocity"] = torch.as_tensor(causal["observation.velocity.linear"])
    out["angular_velocity"] = torch.as_tensor(causal["observation.velocity.angular"])
    avail = window["available"].clone()
    flags = torch.as_tensor(causal["observation.available"])
    for m in ("linear_velocity", "angular_velocity"):
        j = MODALITY_NAMES.index(m)
        avail[:, j] = flags[:, j]
    out["available"] = avail
    return out


def study_rows(study: Path, models: list[str], stride: int) -> list[dict]:
    from forestdata.conversion.online import causal_velocities
    from forestdata.models.config import CONDITIONS
    from forestdata.models.data import episode_window
    from forestdata.models.evaluate import applicable, get_predictor
    from forestdata.models.metrics import pose_errors

    from forestdata.loader import load_episodes

    ds = load_episodes(study / "dataset")
    by_name = {e["trajectory"]: e for e in ds.episodes}
    rows = []
    for fold_json in sorted((study / "eval" / "folds").glob("*.json")):
        fold = json.loads(fold_json.read_text())
        ep = by_name[fold["trajectory"]]
        bags = [study / "bags" / p for p in ep["settings"]["source_paths"]]
        t0 = time.perf_counter()
        causal = causal_velocities(bags)
        replay_s = time.perf_counter() - t0
        window = episode_window(ds, ep["episode_index"])
        online = causal_window(window, causal)
        lin = window["linear_velocity"].numpy()
        ok = window["available"][:, 0].numpy() & causal["observation.available"][:, 0]
        rmse = float(np.sqrt(np.mean((causal["observation.velocity.linear"][ok] - lin[ok]) ** 2)))
        print(
            f"# {study.name} fold {fold['fold']} ({fold['trajectory']}): replay {replay_s:.0f} s, "
            f"causal vs label linear velocity RMSE {rmse:.3f} m/s",
            flush=True,
        )
        for name in models:
            folder = study / "eval" / "folds" / fold_json.stem / name
            if not folder.is_dir():
                continue
            predictor = get_predictor(name, folder, "cpu")
            for cond in ("all", "proprioception"):
                if not applicable(predictor, CONDITIONS[cond]):
                    continue  # e.g. the concatenation RSSM needs every modality
                err = {}
                for inputs, w in (("dataset", window), ("causal", online)):
                    e = pose_errors(predictor, w, CONDITIONS[cond], 30, stride)["pose_error"]
                    err[inputs] = float(np.mean(e))
                    err[f"{inputs}_median"] = float(np.median(e))
                rows.append(
                    {
                        "study": study.name,
                        "fold": fold["fold"],
                        "model": name,
                        "condition": cond,
                        **err,
                    }
                )
                print(f"  {name:<24} {cond:<15} {err}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("studies", nargs="+", type=Path)
    ap.add_argument("--models", default="mrssm-newelbo,mrssm-newelbo-proprio,ridge")
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--json", type=Path, help="Write the rows here.")
    args = ap.parse_args()
    print(f"# command: {' '.join(sys.argv)}")
    print(f"# machine: {platform.processor() or platform.machine()}, {platform.system()}")
    rows = []
    for study in args.studies:
        rows += study_rows(study, args.models.split(","), args.stride)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    print(
        "\n| study | model | condition | folds | dataset (m) | causal (m) | causal - dataset (m) |"
    )
    print("|---|---|---|---|---|---|---|")
    keys = sorted({(r["study"], r["model"], r["condition"]) for r in rows})
    for study, model, cond in keys:
        sel = [r for r in rows if (r["study"], r["model"], r["condition"]) == (study, model, cond)]
        lab = np.array([r["dataset"] for r in sel])
        cau = np.array([r["causal"] for r in sel])
        d = cau - lab
        print(
            f"| {study} | {model} | {cond} | {len(sel)} | {lab.mean():.4f} | {cau.mean():.4f} | "
            f"{d.mean():+.4f} [{d.min():+.4f}, {d.max():+.4f}] |"
        )
    print_pairs(rows)


#: The paper's comparisons that read the velocities (issue 24 item 3): A against B.
PAIRS = (
    (("mrssm-newelbo", "proprioception"), ("ridge", "proprioception")),
    (("mrssm-newelbo", "all"), ("ridge", "all")),
    (("mrssm-newelbo", "all"), ("rssm-concat", "all")),
    (("mrssm-newelbo", "proprioception"), ("mrssm-mvae", "proprioception")),
)


def print_pairs(rows: list[dict]) -> None:
    """``A - B`` of the fold medians (the headline's statistic) paired over folds, with its
    95 % interval and verdict (``models/stats.py``), with the dataset's and with causal inputs."""
    from forestdata.models.stats import paired_difference

    print("\n| study | A | B | folds | A - B, dataset inputs (mm) | A - B, causal inputs (mm) |")
    print("|---|---|---|---|---|---|")
    for study in sorted({r["study"] for r in rows}):
        by = {(r["model"], r["condition"], r["fold"]): r for r in rows if r["study"] == study}
        for a, b in PAIRS:
            folds = sorted({f for (*k, f) in by if tuple(k) == a} & {f for (*k, f) in by
                                                                    if tuple(k) == b})  # fmt: skip
            if not folds:
                continue
            cells = []
            for inputs in ("dataset", "causal"):
                key = f"{inputs}_median"
                est = paired_difference({f: [by[(*a, f)][key]] for f in folds},
                                        {f: [by[(*b, f)][key]] for f in folds})  # fmt: skip
                cells.append(f"{1e3 * est.value:+.1f} [{1e3 * est.low:+.1f}, "
                             f"{1e3 * est.high:+.1f}] {est.verdict}")  # fmt: skip
            print(f"| {study} | {'/'.join(a)} | {'/'.join(b)} | {len(folds)} | "
                  f"{cells[0]} | {cells[1]} |")  # fmt: skip


if __name__ == "__main__":
    main()
