"""Control error of the simulated robot: how far the true motion departs from the command.

For start times ``t0`` every ``step`` s, the operator's command (zero-order hold, as sent on
``/cmd_vel``) is integrated as a unicycle for ``H`` s from the true planar pose at ``t0``; the
control error is the planar distance between that prediction and the true position at
``t0 + H``. The relative error divides it by the true path length over the window. The paper's
Husky data: 23.6 cm median at 3 s.

``explained_variance`` tells how much of the error a model could predict from what the
exteroceptive sensors see (terrain class under and ahead of the robot, slope, rocks and
branches, trunks) on top of the command alone: R^2 of two least-squares fits.
"""

from __future__ import annotations

import numpy as np
from forestdata.simulator import terrain as T
from forestdata.simulator.robot import Trajectory
from forestdata.simulator.world import World


def control_error(traj: Trajectory, world: World, horizon: float, step: float = 0.5) -> dict:
    """Per-window control error for horizon ``horizon`` (s).

    Returns arrays (one entry per window): ``t0``, ``error`` (m), ``distance`` (m, true path
    length), ``terrain`` (class index at t0), ``features`` (n, F) perception features and
    ``command`` (n, C) command features.
    """
    t = traj.t
    dt = t[1] - t[0]
    n_h = int(round(horizon / dt))
    starts = np.arange(0, len(t) - n_h, int(round(step / dt)))
    k_cmd = np.clip(np.searchsorted(traj.cmd_t, t, side="right") - 1, 0, len(traj.cmd_t) - 1)
    v_cmd, w_cmd = traj.cmd_v[k_cmd], traj.cmd_w[k_cmd]
    seg = np.hypot(np.diff(traj.x), np.diff(traj.y))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    errs, dists, terr, feats, cmds = [], [], [], [], []
    bump = world.bump.ravel()
    for s in starts:
        e = s + n_h
        yaw = traj.yaw[s] + np.concatenate([[0.0], np.cumsum(w_cmd[s : e - 1] * dt)])
        px = traj.x[s] + np.sum(v_cmd[s:e] * np.cos(yaw) * dt)
        py = traj.y[s] + np.sum(v_cmd[s:e] * np.sin(yaw) * dt)
        errs.append(np.hypot(px - traj.x[e], py - traj.y[e]))
        dists.append(cum[e] - cum[s])
        terr.append(int(traj.terrain[s]))
        idx = np.arange(s, e, 10)
        onehot_now = np.eye(len(T.TERRAIN_NAMES))[traj.terrain[s]]
        onehot_ahead = np.eye(len(T.TERRAIN_NAMES))[traj.terrain[idx]].mean(axis=0)
        rough = bump[world.cell_index(traj.x[idx], traj.y[idx])].mean()
        feats.append(
            np.concatenate(
                [
                    onehot_now,
                    onehot_ahead,
                    [
                        np.mean(traj.pitch[idx]),
                        np.mean(np.abs(traj.roll[idx])),
                        rough,
                        float(traj.contact[s:e].any()),
                    ],
                ]
            )
        )
        vm, wm = np.mean(v_cmd[s:e]), np.mean(w_cmd[s:e])
        cmds.append([vm, abs(wm), vm * vm, wm * wm, abs(vm * wm), np.std(v_cmd[s:e]), 1.0])
    return {
        "t0": t[starts],
        "error": np.asarray(errs),
        "distance": np.asarray(dists),
        "terrain": np.asarray(terr, dtype=int),
        "features": np.asarray(feats),
        "command": np.asarray(cmds),
    }


def _r2(x: np.ndarray, y: np.ndarray) -> float:
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    res = y - x @ coef
    return float(1.0 - res.var() / max(y.var(), 1e-12))


def summarize(windows: list[dict], horizon: float, min_speed: float = 0.15) -> dict:
    """Median error (m), median relative error, counts, and the explained variance of the
    error from the command alone vs the command plus perception features, over the windows
    (concatenated) whose true path length is at least ``min_speed * horizon`` m (the relative
    error of a robot standing still is meaningless)."""
    min_distance = min_speed * horizon
    err = np.concatenate([w["error"] for w in windows])
    dist = np.concatenate([w["distance"] for w in windows])
    feats = np.concatenate([w["features"] for w in windows])
    cmds = np.concatenate([w["command"] for w in windows])
    terr = np.concatenate([w["terrain"] for w in windows])
    moving = dist >= min_distance
    out = {
        "windows": int(len(err)),
        "median_error_m": float(np.median(err)) if len(err) else float("nan"),
        "median_relative": float(np.median(err[moving] / dist[moving]))
        if moving.any()
        else float("nan"),
        "mean_distance_m": float(dist.mean()) if len(dist) else float("nan"),
    }
    if moving.sum() > 20:
        y = err[moving]
        out["r2_command"] = _r2(cmds[moving], y)
        out["r2_command_perception"] = _r2(np.concatenate([cmds[moving], feats[moving]], 1), y)
    per_class = {}
    for i, name in enumerate(T.TERRAIN_NAMES):
        m = moving & (terr == i)
        if m.sum() >= 5:
            per_class[name] = {
                "windows": int(m.sum()),
                "median_error_m": float(np.median(err[m])),
                "median_relative": float(np.median(err[m] / dist[m])),
            }
    out["per_class"] = per_class
    return out
