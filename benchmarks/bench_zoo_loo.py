"""The zoo's learning benchmark: leave-one-trajectory-out on simulated and converted maple-grove.

    python benchmarks/bench_zoo_loo.py WORK [--trajectories 8] [--minutes 3] [--jobs 2]
        [--models control constant-velocity ridge mrssm-mvae mrssm-newelbo] [--preset study]

Runs, skipping what WORK already holds: ``forestdata simulate WORK/bags`` (maple-grove, seed 0,
``--lidar-column-step 2``), ``forestdata convert WORK/bags WORK/dataset`` (profile simulator),
then ``forestdata eval --loo --jobs N`` into ``WORK/eval``, and prints the headline (mean over
folds of the median final translation error) per model, condition and horizon, each as a ratio
of ``control``, with the wall time of every stage, the command lines and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

DEFAULT_MODELS = ["control", "constant-velocity", "ridge", "mrssm-mvae", "mrssm-newelbo"]


def run(cmd: list[str]) -> float:
    print("$", " ".join(cmd), flush=True)
    t = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("work", type=Path)
    p.add_argument("--trajectories", type=int, default=8)
    p.add_argument("--minutes", type=float, default=3.0)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--models", nargs="+", default=DEFAULT_MODELS)
    p.add_argument("--preset", default="study")
    p.add_argument("--stride", type=int, default=5, help="evaluated start frames: every k-th")
    p.add_argument("--set", nargs="*", default=[], help="training overrides key=value")
    a = p.parse_args()
    exe = shutil.which("forestdata") or str(Path(sys.executable).with_name("forestdata"))
    bags, data, ev = a.work / "bags", a.work / "dataset", a.work / "eval"
    times = {}
    if not (bags / "sites.yaml").is_file():
        times["simulate"] = run(
            [exe, "simulate", str(bags), "--site", "maple-grove", "--trajectories",
             str(a.trajectories), "--minutes", str(a.minutes), "--seed", "0",
             "--lidar-column-step", "2", "--jobs", str(a.jobs)]
        )  # fmt: skip
    if not (data / "meta" / "info.json").is_file():
        times["convert"] = run(
            [exe, "convert", str(bags), str(data), "--profile", "simulator", "--jobs", str(a.jobs)]
        )
    cmd = [exe, "eval", "--data", str(data), "--out", str(ev), "--loo", "--preset", a.preset]
    cmd += [x for m in a.models for x in ("--model", m)]
    cmd += ["--jobs", str(a.jobs), "--stride", str(a.stride), "--quiet"]
    cmd += [x for s in a.set for x in ("--set", s)]
    times["train+evaluate"] = run(cmd)

    res = json.loads((ev / "results.json").read_text())
    models = res["models"]
    print(f"\nmachine: {platform.node()} {platform.machine()} {os.cpu_count()} cores, "
          f"Python {platform.python_version()}")  # fmt: skip
    print("wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in times.items()))
    print(f"folds: {len(res['folds'])} ({', '.join(f['trajectory'] for f in res['folds'])})")
    for h in ("3s", "1s"):
        ctrl = models["control"]["all"][h]["headline_median"]
        print(f"\nhorizon {h}: headline median (m), ratio to control ({ctrl:.3f} m)")
        print("| model | condition | headline | x control | fold medians |")
        print("|---|---|---|---|---|")
        for m, conds in models.items():
            for c, hs in conds.items():
                r = hs[h]
                folds = " ".join(f"{f['median']:.3f}" for f in r["per_fold"])
                print(
                    f"| {m} | {c} | {r['headline_median']:.3f} | "
                    f"{r['headline_median'] / ctrl:.2f} | {folds} |"
                )


if __name__ == "__main__":
    main()
