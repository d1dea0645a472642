"""How differently the simulated robot moves on each terrain class: the true motion against
the command, per class, from a converted dataset with the simulator's truth.

    python benchmarks/bench_terrain_response.py DATASET [--site terrain-transitions]

Per terrain class under the robot (``truth.terrain``): the median ratio of the true forward
speed (``truth.velocity.linear`` x, m/s, base frame) to the commanded one, over frames with
|command| > 0.3 m/s, and of the true yaw rate to the commanded one over frames with |command|
> 0.3 rad/s (quartiles beside). A terrain transition can only be anticipated by what the robot
sees ahead if the classes either side of it move the robot differently; these figures say how
differently. Prints the machine and the command.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys

import numpy as np
from forestdata.simulator.terrain import TERRAIN_NAMES

from forestdata.geometry import yaw_rate
from forestdata.loader import load_episodes
from forestdata.results import machine
from forestdata.schema import DT


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", help="a converted dataset root with truth.* features")
    ap.add_argument("--site", default=None, help="only this site's episodes")
    a = ap.parse_args()
    print(f"command: {' '.join(sys.argv)}")
    now = datetime.datetime.now().isoformat(timespec="seconds")
    print(f"machine: {machine()}, Python {platform.python_version()}; {now}")
    ds = load_episodes(a.dataset)
    rows = {k: [] for k in ("cmd", "v", "w", "terrain")}
    for e in ds.episodes:
        if a.site and e["site"] != a.site:
            continue
        arr = ds.arrays(int(e["episode_index"]))
        rows["cmd"].append(arr["action"])
        rows["v"].append(arr["truth.velocity.linear"][:, 0])
        rows["w"].append(yaw_rate(arr["truth.velocity.angular"], DT))
        rows["terrain"].append(np.asarray(arr["truth.terrain"]).reshape(-1).astype(int))
    cmd, v, w, terrain = (np.concatenate(rows[k]) for k in ("cmd", "v", "w", "terrain"))
    print(f"{len(v)} frames")
    print(
        f"{'class':<12} {'frames':>7} {'speed/cmd':>10} {'(q1, q3)':>14} "
        f"{'yaw/cmd':>8} {'(q1, q3)':>14}"
    )
    for c in np.unique(terrain):
        on = terrain == c
        fv = on & (np.abs(cmd[:, 0]) > 0.3)
        fw = on & (np.abs(cmd[:, 1]) > 0.3)
        rv = v[fv] / cmd[fv, 0]
        rw = w[fw] / cmd[fw, 1]
        qv, qw = np.percentile(rv, [25, 50, 75]), np.percentile(rw, [25, 50, 75])
        print(
            f"{TERRAIN_NAMES[c]:<12} {int(on.sum()):>7} {qv[1]:>10.3f} ({qv[0]:.3f}, {qv[2]:.3f}) "
            f"{qw[1]:>8.3f} ({qw[0]:.3f}, {qw[2]:.3f})"
        )


if __name__ == "__main__":
    main()
