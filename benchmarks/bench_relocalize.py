"""How often one global registration draw after a lidar gap is wrong, and what is kept.

    python benchmarks/bench_relocalize.py [--work /tmp/bench_relocalize] [--draws 400]

The bag of ``tests/test_lidar_gaps.py``: 13 s of maple-grove seed 5, every 8th lidar firing
column, the lidar silent from 6.5 to 9.5 s while the robot turns. It is converted with the
``simulator`` profile (default refinement) and the motion predicted across the gap turned by
90 degrees and moved 1 m forward, so the registration from the prediction is refused and the
first scan after the gap goes to the global registration (``LidarOdometry._relocalize``: Open3D
RANSAC on FPFH features, then ICP). That call's scan, prediction and local map are kept, and
``--draws`` more draws are made against the same map. A draw is *wrong* when its position is
over 0.3 m from the median draw's (the right pose: the conversion's labels follow the truth).

Printed: the wrong draws' count, fitness, RMSE (m) and distance (m); the right draws' fitness
and RMSE range; whether the wrong ones pass the acceptance checks (``odometry.reacquire_*``);
and, from the measured rate, the chance that the pose kept is wrong when the first accepted of
``relocalize_attempts`` draws is kept and when the best-fitting one is (what the code does).
"""

from __future__ import annotations

import argparse
import copy
import datetime
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from forestdata.conversion import pipeline
from forestdata.conversion.odometry import LidarOdometry

from forestdata.geometry import make_transform, rot_z

GAP = "6.5:9.5"  # s into the trajectory: the lidar silent
WRONG_M = 0.3  # m from the median draw: a wrong draw


def simulate(work: Path) -> Path:
    """The gap bag (reused when there)."""
    bag = work / "bags" / "maple-grove_00.bag"
    if bag.exists():
        return bag
    cmd = [sys.executable, "-m", "forestdata", "simulate", str(work / "bags"), "--quiet",
           "--seed", "5", "--trajectories", "1", "--minutes", str(13 / 60),
           "--lidar-column-step", "8", "--dropout", f"lidar:{GAP}"]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True)
    return bag


def capture(bag: Path, work: Path) -> tuple[LidarOdometry, np.ndarray, np.ndarray]:
    """Convert ``bag`` with a wrong prediction across the gap; the odometry, scan and predicted
    pose of the first global registration, the odometry's local map as it was then."""
    import shutil

    from forestdata.conversion.bag import find_trajectories
    from forestdata.conversion.pipeline import Options, process_trajectory
    from forestdata.conversion.profile import load_profile

    predict, error = (
        pipeline.predict_motion,
        make_transform(rot_z(np.pi / 2), np.array([1.0, 0, 0])),
    )

    def wrong(sources, t0, t1, R_map_base0, v0_base):
        motion, how = predict(sources, t0, t1, R_map_base0, v0_base)
        return (motion @ error if t1 - t0 > 1.0 else motion), how

    calls = []
    relocalize = LidarOdometry._relocalize

    def keep(self, frame, predicted):
        if not calls:
            calls.append((self, frame, predicted, copy.deepcopy(self._target)))
        return relocalize(self, frame, predicted)

    pipeline.predict_motion, LidarOdometry._relocalize = wrong, keep
    try:
        shutil.rmtree(work / "cache", ignore_errors=True)
        (traj,) = find_trajectories(bag)
        process_trajectory(traj, load_profile("simulator"), work / "cache", "maple-grove", "t",
                           Options(progress=False))  # fmt: skip
    finally:
        pipeline.predict_motion, LidarOdometry._relocalize = predict, relocalize
    if not calls:
        raise SystemExit("the conversion made no global registration: nothing to measure")
    odo, frame, predicted, target = calls[0]
    odo._target = target
    return odo, frame, predicted


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_relocalize"))
    ap.add_argument("--draws", type=int, default=400)
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()  # fmt: skip
    print(f"# {' '.join(sys.argv)}\n# commit {commit}, {platform.machine()}, {os.cpu_count()} "
          f"cores, {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")  # fmt: skip
    odo, frame, predicted = capture(simulate(args.work), args.work)
    t = time.perf_counter()
    draws = [odo._relocalize(frame, predicted) for _ in range(args.draws)]
    seconds = (time.perf_counter() - t) / args.draws
    xyz = np.array([pose[:3, 3] for pose, _ in draws])
    fits = np.array([(f.fitness, f.rmse) for _, f in draws])
    off = np.linalg.norm(xyz - np.median(xyz, axis=0), axis=1)
    wrong = off > WRONG_M
    accepted = np.array([odo._accepted(f) for _, f in draws])
    print(
        f"draws {args.draws}, {1e3 * seconds:.0f} ms each; wrong (> {WRONG_M} m off) "
        f"{wrong.sum()}, of which pass the checks {(wrong & accepted).sum()}"
    )
    for (fit, rmse), d in zip(fits[wrong], off[wrong], strict=True):
        print(f"  wrong: fitness {fit:.3f}, rmse {rmse:.3f} m, {d:.2f} m off")
    if (~wrong).any():
        print(f"right: fitness {fits[~wrong, 0].min():.3f}-{fits[~wrong, 0].max():.3f}, rmse "
              f"{fits[~wrong, 1].min():.3f}-{fits[~wrong, 1].max():.3f} m")  # fmt: skip
    k = odo.settings.relocalize_attempts
    p = (wrong & accepted).mean()
    lower = wrong.any() and (~wrong).any() and fits[wrong, 0].max() < fits[~wrong, 0].min()
    if wrong.any():
        print(f"every wrong draw fits lower than every right one: {'yes' if lower else 'no'}")
    best = f"{p**k:.1e} (wrong only when all {k} draws are)" if lower else "not bounded here"
    print(
        f"the kept pose wrong, {k} attempts: the first accepted draw kept about {p:.4f}; "
        f"the best-fitting kept {best}"
    )


if __name__ == "__main__":
    main()
