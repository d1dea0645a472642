"""One MPPI planning step with a zoo model, timed on one core (the drive's per-step latency
without the simulator and the front end).

    python benchmarks/bench_plan.py --data DATASET --models control,RIDGE_DIR,MRSSM_DIR \\
        [--candidates 512] [--calls 50]

The models observe the first 50 frames of the dataset's first episode, then ``Planner.plan``
(``--candidates`` sequences, 3 s) runs ``--calls`` times through ``forestdata.drive.
ModelRollout`` on a straight path ahead of the robot; prints median, p95 and max in ms.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--models", default="control")
    ap.add_argument("--candidates", type=int, default=512)
    ap.add_argument("--calls", type=int, default=50)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from forestdata.models.config import CONDITIONS
    from forestdata.models.data import episode_window
    from forestdata.models.evaluate import predictor_of

    from forestdata.drive import ModelRollout
    from forestdata.loader import load_episodes
    from forestdata.planning import Planner, PlannerSettings, ReferencePath

    print(f"# command: {' '.join(sys.argv)}")
    print(f"# machine: {platform.machine()}, {os.cpu_count()} logical CPUs, torch threads 1")
    print(f"# load average before: {os.getloadavg()[0]:.2f}")
    ds = load_episodes(args.data)
    window = episode_window(ds, ds.episodes[0]["episode_index"])
    first = {k: v[:50] for k, v in window.items() if isinstance(v, torch.Tensor) and v.dim()}
    settings = PlannerSettings(candidates=args.candidates)
    path = ReferencePath(np.array([[0.0, 0.0], [20.0, 0.0]]))
    for spec in args.models.split(","):
        online = predictor_of(spec, "cpu").online(CONDITIONS["all"])
        online.observe(first)
        rollout = ModelRollout(online, settings.horizon, settings.dt)
        rollout.pending.extend([(0.0, np.array([0.5, 0.0]))] * 2)  # as in a drive: two in flight
        planner = Planner(path, np.zeros((0, 3)), settings, seed=0)
        planner.plan(np.zeros(2), rollout)  # warm-up
        times = []
        for _ in range(args.calls):
            t0 = time.perf_counter()
            planner.plan(np.zeros(2), rollout)
            times.append((time.perf_counter() - t0) * 1000)
        t = np.asarray(times)
        print(
            f"{Path(spec).name:<16} {args.candidates} candidates: median {np.median(t):.1f} ms, "
            f"p95 {np.percentile(t, 95):.1f}, max {t.max():.1f}"
        )
    print(f"# load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
