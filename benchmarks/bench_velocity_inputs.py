"""The two velocities of a converted dataset against the simulator's truth: the causal input
``observation.velocity.*`` (forward lidar-IMU filter) and the label ``label.velocity.*``
(smoothed), per trajectory, on the frames with a velocity flag (frame 0 left out).

    python benchmarks/bench_velocity_inputs.py DATASET [DATASET ...]

DATASET: a converted simulator dataset (it holds ``truth.*``). Prints per trajectory the forward
velocity RMSE (m/s) and yaw-rate RMSE (rad/s) of each against the truth, and the forward RMSE
between the two.
"""

from __future__ import annotations

import os
import platform
import sys

import numpy as np


def main() -> None:
    from forestdata.geometry import yaw_rate
    from forestdata.loader import load_episodes
    from forestdata.schema import DT

    print(f"# python {' '.join(sys.argv)}")
    print(f"# {platform.machine()}, {os.cpu_count()} CPUs, {platform.python_version()}")
    print(
        "| dataset | trajectory | causal fwd (m/s) | label fwd (m/s) | causal yaw (rad/s) "
        "| label yaw (rad/s) | causal - label fwd (m/s) |"
    )
    print("|---|---|---|---|---|---|---|")
    for root in sys.argv[1:]:
        ds = load_episodes(root)
        for e in ds.episodes:
            a = ds.arrays(e["episode_index"])
            if "truth.velocity.linear" not in a:
                raise SystemExit(f"{root}: no truth.* features (not a simulator dataset)")
            ok = a["observation.available"][:, 0].copy()
            ok[0] = False
            v_true = a["truth.velocity.linear"][ok, 0]
            w_true = yaw_rate(a["truth.velocity.angular"][ok], DT)
            cells = []
            for k in ("observation", "label"):
                v = a[f"{k}.velocity.linear"][ok, 0]
                cells.append(np.sqrt(np.mean((v - v_true) ** 2)))
            for k in ("observation", "label"):
                w = yaw_rate(a[f"{k}.velocity.angular"][ok], DT)
                cells.append(np.sqrt(np.mean((w - w_true) ** 2)))
            d = a["observation.velocity.linear"][ok, 0] - a["label.velocity.linear"][ok, 0]
            cells.append(np.sqrt(np.mean(d**2)))
            row = " | ".join(f"{c:.4f}" for c in cells)
            print(f"| {root} | {e['trajectory']} | {row} |")


if __name__ == "__main__":
    main()
