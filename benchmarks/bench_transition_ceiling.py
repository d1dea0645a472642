"""Can the terrain ahead be worth anything at a terrain transition? A ceiling from the
simulator's dynamics alone (no sensors, no conversion), per site variant.

    python benchmarks/bench_transition_ceiling.py [--site terrain-transitions]
        [--stripes rock,snow,moss] [--trajectories 8] [--seconds 90]

Drives ``--trajectories`` trajectories of the site (``simulate_drive``: the driver and the
robot's dynamics, seed 0), on a 0.1 s grid. For every start frame ``t`` it predicts the 1 s
displacement's residual after integrating the commands (body frame at ``t``, m) with gradient
boosting from what a perfect proprioceptive model has: the commands over the horizon, the
true forward speed and yaw rate and the commands over the past second, and the terrain class
under the robot at ``t``; then the same plus the class under the robot at each step ahead (an
oracle of the terrain ahead). Trained on the first 3/4 of the trajectories, scored on the
rest. A window is a transition when the class changes inside its horizon (the evaluator's
split). The figure of merit: how much lower the oracle's median error is at transitions, the
most any sensor of the terrain ahead can give there; the paper's simulation study reports 40 %.
``--stripes`` replaces the site's ``stripe_order``. Prints the machine and the command.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import platform
import sys

import numpy as np
from forestdata.simulator.simulate import simulate_drive
from forestdata.simulator.terrain import TERRAIN_NAMES
from forestdata.simulator.world import build_world, load_site
from sklearn.ensemble import HistGradientBoostingRegressor

from forestdata.results import machine

DT = 0.1  # s, the dataset grid
HORIZON = 10  # steps: 1 s
PAST = 10  # steps of history


def on_grid(traj) -> dict[str, np.ndarray]:
    """The trajectory on the 0.1 s grid: world x, y (m), yaw (rad), class index, commands
    (m/s, rad/s), body forward speed (m/s) and yaw rate (rad/s)."""
    t = np.arange(0.0, traj.duration, DT)
    g = {k: np.interp(t, traj.t, getattr(traj, k)) for k in ("x", "y", "yaw")}
    g["terrain"] = traj.terrain[np.searchsorted(traj.t, t).clip(0, len(traj.t) - 1)].astype(int)
    g["cmd_v"] = np.interp(t, traj.cmd_t, traj.cmd_v)
    g["cmd_w"] = np.interp(t, traj.cmd_t, traj.cmd_w)
    vx, vy = np.gradient(g["x"], DT), np.gradient(g["y"], DT)
    g["v"] = np.cos(g["yaw"]) * vx + np.sin(g["yaw"]) * vy
    g["w"] = np.gradient(g["yaw"], DT)
    return g


def windows(g: dict[str, np.ndarray], classes: int):
    """Features without and with the terrain ahead, targets (N, 2) and the transition mask."""
    plain, oracle, target, transition = [], [], [], []
    onehot = np.eye(classes)
    for s in range(PAST, len(g["x"]) - HORIZON - 1):
        ahead = slice(s + 1, s + 1 + HORIZON)
        past = slice(s - PAST + 1, s + 1)
        cv, cw = g["cmd_v"][ahead], g["cmd_w"][ahead]
        yaw = g["yaw"][s] + np.cumsum(cw) * DT
        x = g["x"][s] + np.sum(cv * np.cos(yaw)) * DT
        y = g["y"][s] + np.sum(cv * np.sin(yaw)) * DT
        dx, dy = g["x"][s + HORIZON] - x, g["y"][s + HORIZON] - y
        c, sn = np.cos(g["yaw"][s]), np.sin(g["yaw"][s])
        target.append([c * dx + sn * dy, -sn * dx + c * dy])
        f = np.concatenate(
            [cv, cw, g["v"][past], g["w"][past], g["cmd_v"][past], g["cmd_w"][past],
             onehot[g["terrain"][s]]]
        )  # fmt: skip
        plain.append(f)
        oracle.append(np.concatenate([f, onehot[g["terrain"][ahead]].reshape(-1)]))
        transition.append(len(np.unique(g["terrain"][s : s + HORIZON + 1])) > 1)
    return np.array(plain), np.array(oracle), np.array(target), np.array(transition)


def errors(train, test) -> np.ndarray:
    """Displacement error (m) on ``test`` of a model fitted on ``train`` (features, targets)."""
    pred = [
        HistGradientBoostingRegressor(max_iter=300, learning_rate=0.05, random_state=0)
        .fit(train[0], train[1][:, d])
        .predict(test[0])
        for d in range(2)
    ]
    return np.hypot(*(np.stack(pred, 1) - test[1]).T)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--site", default="terrain-transitions")
    ap.add_argument("--stripes", default=None, help="comma-separated stripe_order")
    ap.add_argument("--trajectories", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=90.0)
    a = ap.parse_args()
    print(f"command: {' '.join(sys.argv)}")
    now = datetime.datetime.now().isoformat(timespec="seconds")
    print(f"machine: {machine()}, Python {platform.python_version()}; {now}")
    site = load_site(a.site)
    if a.stripes:
        site = dataclasses.replace(site, stripe_order=tuple(a.stripes.split(",")))
    print(f"site {site.name}, stripes {list(site.stripe_order)}")
    world = build_world(site)
    grids = [on_grid(simulate_drive(world, a.seconds, 0, i)) for i in range(a.trajectories)]
    sets = [windows(g, len(TERRAIN_NAMES)) for g in grids]
    k = max(1, a.trajectories * 3 // 4)
    train = [np.concatenate([s[j] for s in sets[:k]]) for j in range(4)]
    test = [np.concatenate([s[j] for s in sets[k:]]) for j in range(4)]
    tr = test[3]
    control = np.hypot(*test[2].T)
    medians = {}
    for name, j in (("commands", None), ("no terrain ahead", 0), ("terrain ahead", 1)):
        e = control if j is None else errors((train[j], train[2]), (test[j], test[2]))
        medians[name] = np.median(e[tr])
        print(
            f"{name:>17}: median 1 s error at transitions {np.median(e[tr]):.3f} m "
            f"(n {int(tr.sum())}), steady {np.median(e[~tr]):.3f} m (n {int((~tr).sum())})"
        )
    gain = 1 - medians["terrain ahead"] / medians["no terrain ahead"]
    print(f"the terrain ahead cuts the error at transitions by {100 * gain:.0f} %")


if __name__ == "__main__":
    main()
