"""What one spread scale would give: coverage of the 3 s prediction regions when the samples'
spread is scaled by ``s``, ``s`` cross-fitted (for each fold, from the other folds only).

    python benchmarks/bench_calibration_scale.py EVAL_DIR [--models mrssm-newelbo,ridge]

EVAL_DIR: the output of ``forestdata eval --loo --samples K`` (its ``folds/*.json`` hold each
scored start's region level ``u``, ``models/calibration.py``). Scaling the spread by ``s``
divides Hotelling's ``T2`` by ``s^2``; per fold, ``s^2`` is the other folds' median ``T2``
over the 50 % region's, so that the 50 % region covers half of the other folds' starts. Prints
per model and condition the coverage at 50 / 90 % as drawn, the scales and the coverage with
them (pooled over folds and training seeds).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import f as fisher


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("eval_dir", type=Path)
    ap.add_argument("--models", default="mrssm-newelbo,ridge")
    ap.add_argument("--horizon", default="3s")
    args = ap.parse_args()
    print(f"# command: {' '.join(sys.argv)}")
    records = [json.loads(f.read_text()) for f in sorted((args.eval_dir / "folds").glob("*.json"))]
    k = records[0]["samples"]

    def t2(u: np.ndarray) -> np.ndarray:  # inverse of calibration.region_levels' u(T2)
        return (k - 1) * ((1 - u) ** (-2 / (k - 2)) - 1)

    def t2_at(level: float) -> float:
        return 2 * (k - 1) / (k - 2) * fisher.ppf(level, 2, k - 2)

    print(f"\nK = {k}, {len(records)} folds, horizon {args.horizon}")
    print("| model | condition | coverage 50 / 90 % as drawn | scale s per fold | with s |")
    print("|---|---|---|---|---|")
    for model in args.models.split(","):
        for cond in records[0]["models"][model]:
            per_fold = [
                np.concatenate(
                    [
                        np.asarray(r["models"][name][cond][args.horizon]["region_level"])
                        for name in r["models"]
                        if name.split(".")[0] == model  # its training seeds
                    ]
                )
                for r in records
            ]
            inside50, inside90, scales = [], [], []
            for i, u in enumerate(per_fold):
                others = np.concatenate([t2(v) for j, v in enumerate(per_fold) if j != i])
                s2 = np.median(others) / t2_at(0.5)
                inside50.append(t2(u) / s2 <= t2_at(0.5))
                inside90.append(t2(u) / s2 <= t2_at(0.9))
                scales.append(np.sqrt(s2))
            u_all = np.concatenate(per_fold)
            print(
                f"| {model} | {cond} | {np.mean(u_all <= 0.5):.3f} / {np.mean(u_all <= 0.9):.3f} "
                f"| {min(scales):.2f}-{max(scales):.2f} "
                f"| {np.concatenate(inside50).mean():.3f} / {np.concatenate(inside90).mean():.3f} |"
            )


if __name__ == "__main__":
    main()
