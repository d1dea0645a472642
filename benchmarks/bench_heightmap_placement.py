"""Which trajectory places the heightmaps: the refined scan poses or the fused label trajectory?

    python benchmarks/bench_heightmap_placement.py [--minutes 1] [--seed 3] [--column-step 2]

Simulates one trajectory (``forestdata simulate``), converts it to a cache
(``process_trajectory``, work files kept) and compares, at the grid times, the refined scan
poses (interpolated on SE(3): what places each scan in the rolling map and each heightmap query)
with the fused label trajectory (``pose.*``: what the velocity labels come from), and both with
the simulator's truth over a 1 s window (relative motion, the frame-independent part).
A heightmap cell is ``size_m / cells`` (3.1 cm by default).
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def _yaw(R: np.ndarray) -> np.ndarray:
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--column-step", type=int, default=2)
    a = ap.parse_args()
    from forestdata.conversion.bag import find_trajectories
    from forestdata.conversion.pipeline import Options, process_trajectory
    from forestdata.conversion.profile import load_profile

    from forestdata.geometry import interpolate_poses, transform_from_quat
    from forestdata.schema import DT

    print(f"command: {' '.join(sys.argv)}")
    print(f"machine: {platform.node()} {platform.machine()} {platform.processor() or ''}".strip())
    with tempfile.TemporaryDirectory() as d:
        bags, work = Path(d) / "bags", Path(d) / "work"
        cmd = [sys.executable, "-m", "forestdata", "simulate", str(bags), "--trajectories", "1"]
        cmd += ["--minutes", str(a.minutes), "--seed", str(a.seed)]
        cmd += ["--lidar-column-step", str(a.column_step)]
        subprocess.run(cmd, check=True, capture_output=True)
        (traj,) = find_trajectories(bags)
        profile = load_profile("simulator")
        folder = process_trajectory(traj, profile, work, "sim", traj.name, Options(progress=False))
        meta = json.loads((folder / "episode.json").read_text())
        stamps, scan_poses = np.load(folder / "scan_stamps.npy"), np.load(folder / "scan_poses.npy")
        n = meta["num_frames"]
        grid = meta["grid_start"] + DT * np.arange(n)
        inside = (grid >= stamps[0]) & (grid <= stamps[-1])
        refined = interpolate_poses(stamps, scan_poses, grid[inside])
        fused = transform_from_quat(
            np.load(folder / "pose.orientation.npy")[inside],
            np.load(folder / "pose.position.npy")[inside],
        )
        truth = transform_from_quat(
            np.load(folder / "truth.pose.orientation.npy")[inside],
            np.load(folder / "truth.pose.position.npy")[inside],
        )
    cell = profile.heightmap.size_m / profile.heightmap.cells
    dxy = np.linalg.norm(refined[:, :2, 3] - fused[:, :2, 3], axis=1)
    dz = np.abs(refined[:, 2, 3] - fused[:, 2, 3])
    dyaw = np.degrees(np.abs(np.angle(np.exp(1j * (_yaw(refined) - _yaw(fused))))))
    print(f"frames compared: {inside.sum()}, heightmap cell {100 * cell:.2f} cm")
    for name, x, unit in (("xy", 100 * dxy, "cm"), ("z", 100 * dz, "cm"), ("yaw", dyaw, "deg")):
        q = np.percentile(x, [50, 95, 100])
        print(
            f"refined - fused {name:>3}: median {q[0]:.2f}, 95% {q[1]:.2f}, max {q[2]:.2f} {unit}"
        )
    k = round(1.0 / DT)  # 1 s of relative motion
    for name, P in (("refined", refined), ("fused", fused)):
        rel = P[k:, :3, 3] - P[:-k, :3, 3]
        rel_t = truth[k:, :3, 3] - truth[:-k, :3, 3]
        err = 100 * np.linalg.norm(rel - rel_t, axis=1)
        print(
            f"{name:>7} vs truth, 1 s displacement error: median {np.median(err):.2f} cm, "
            f"95% {np.percentile(err, 95):.2f} cm"
        )


if __name__ == "__main__":
    main()
