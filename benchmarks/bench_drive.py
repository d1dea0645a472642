"""Closed loop: is the learned model worth it? The same MPPI planner and paths with each model.

    python benchmarks/bench_drive.py --site terrain-transitions --models control,RIDGE,MRSSM \\
        --seeds 1,2,3 --seconds 40 --out /tmp/bench-drive

MODELS: ``control`` (the commanded velocity: a kinematic model) or trained model folders.
Each (seed, model) is one ``forestdata.drive.drive`` on the site's default path of the seed
(the same start and path for every model). Prints per model the median over seeds of the
cross-track median and 95th percentile (ground truth to the path), goals reached, collisions,
stalls and the planning latency, and, per seed, each model's cross-track median over
``control``'s (paired: the same path).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--site", default="terrain-transitions")
    ap.add_argument("--models", default="control")
    ap.add_argument("--names", help="Labels of the models in the table (comma-separated).")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--candidates", type=int, default=512)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (planning on one core)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from forestdata.drive import drive
    from forestdata.planning import PlannerSettings

    models = args.models.split(",")
    names = args.names.split(",") if args.names else [Path(m).name for m in models]
    seeds = [int(s) for s in args.seeds.split(",")]
    print(f"# command: {' '.join(sys.argv)}")
    print(
        f"# machine: {platform.machine()}, {os.cpu_count()} logical CPUs, "
        f"torch threads {args.threads}"
    )
    rows = []
    for seed in seeds:
        for model, name in zip(models, names, strict=True):
            out = args.out / f"{args.site}-seed{seed}-{name}"
            done = out / "metrics.json"
            if done.is_file():  # resumable: a finished drive is read back
                r = json.loads(done.read_text())
            else:
                settings = PlannerSettings(candidates=args.candidates)
                result = drive(
                    model,
                    args.site,
                    out,
                    seconds=args.seconds,
                    seed=seed,
                    settings=settings,
                    overwrite=True,
                )
                r = json.loads(done.read_text())
                del result
            r["name"] = name
            rows.append(r)
            print(
                f"seed {seed} {name:<12} goal {r['reached_goal']!s:<5} t {r['time_to_goal_s']} "
                f"xtrack median {r['cross_track_median_m']:.3f} p95 {r['cross_track_p95_m']:.3f} m "
                f"collisions {r['collisions']} stalls {r['stalls']} "
                f"plan {r['latency_median_ms']:.0f} ms (p95 {r['latency_p95_ms']:.0f})",
                flush=True,
            )
    print(f"\n{args.site}, {len(seeds)} seeds (paths), {args.seconds:g} s at most")
    print(
        "| model | goals | cross-track median (m) | cross-track p95 (m) | collisions | stalls "
        "| plan median / p95 (ms) | cross-track median / control's, per seed |"
    )
    print("|---|---|---|---|---|---|---|---|")
    base = {r["seed"]: r for r in rows if r["name"] == names[0]}
    for name in names:
        sel = [r for r in rows if r["name"] == name]
        ratio = [r["cross_track_median_m"] / base[r["seed"]]["cross_track_median_m"] for r in sel]
        print(
            f"| {name} | {sum(r['reached_goal'] for r in sel)}/{len(sel)} "
            f"| {np.median([r['cross_track_median_m'] for r in sel]):.3f} "
            f"| {np.median([r['cross_track_p95_m'] for r in sel]):.3f} "
            f"| {sum(r['collisions'] for r in sel)} | {sum(r['stalls'] for r in sel)} "
            f"| {np.median([r['latency_median_ms'] for r in sel]):.0f} / "
            f"{np.median([r['latency_p95_ms'] for r in sel]):.0f} "
            f"| {', '.join(f'{x:.2f}' for x in ratio)} |"
        )


if __name__ == "__main__":
    main()
