"""Figures of the simulator: a site map with trajectories, camera frames, control-error bars."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from forestdata.simulator import terrain as T
from forestdata.simulator.robot import Trajectory
from forestdata.simulator.world import World


def site_figure(
    world: World, trajs: list[Trajectory], frames: list[np.ndarray], path: Path
) -> Path:
    """Top view of the site (terrain classes, rocks and branches, trunks, trajectories) beside a
    column of camera frames; written as PNG to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Patch

    rgb = T.COLOR[world.terrain].copy()
    rgb[world.obstacle == T.ROCK] = T.OBSTACLE_COLOR[T.ROCK] * 0.7
    rgb[world.obstacle == T.BRANCH] = T.OBSTACLE_COLOR[T.BRANCH] * 0.7
    shade = np.gradient(world.height, axis=1) / world.res
    rgb = np.clip(rgb * (1.0 - 0.8 * shade[..., None]), 0, 1)
    n_frames = max(1, len(frames))
    fig = plt.figure(figsize=(11, 7))
    ax = fig.add_axes([0.04, 0.08, 0.6, 0.86])
    ax.imshow(rgb, origin="lower", extent=(0, world.size, 0, world.size))
    for x, y, r in world.trunks:
        ax.add_patch(Circle((x, y), max(r, 0.25), color="black"))
    for i, tr in enumerate(trajs):
        ax.plot(tr.x, tr.y, lw=1.2, color=f"C{i % 10}")
        ax.plot(tr.x[0], tr.y[0], "o", color=f"C{i % 10}", ms=4)
    present = sorted(set(np.unique(world.terrain).tolist()))
    handles = [Patch(color=T.COLOR[i], label=T.TERRAIN_NAMES[i]) for i in present]
    handles.append(Patch(color="black", label="trunks"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.85)
    site = world.site
    ax.set_title(f"{site.name}: {site.description}", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    for k, img in enumerate(frames):
        h = 0.86 / n_frames
        fa = fig.add_axes([0.67, 0.08 + (n_frames - 1 - k) * h, 0.3, h * 0.95])
        fa.imshow(img)
        fa.set_axis_off()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)


def calibration_figure(stats: dict[str, dict[float, dict]], path: Path) -> Path:
    """Median control error (cm) at each horizon, per site (left) and per terrain class over
    all sites (right). ``stats[site][horizon]`` is :func:`calibration.summarize`'s output."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sites = list(stats)
    horizons = sorted(next(iter(stats.values())))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / len(horizons)
    for j, h in enumerate(horizons):
        vals = [100 * stats[s][h]["median_error_m"] for s in sites]
        axes[0].bar(np.arange(len(sites)) + j * width, vals, width, label=f"{h:g} s")
    axes[0].axhline(23.6, color="k", ls="--", lw=1, label="Husky data, 3 s (paper)")
    axes[0].set_xticks(np.arange(len(sites)) + width * (len(horizons) - 1) / 2, sites, fontsize=8)
    axes[0].set_ylabel("median control error (cm)")
    axes[0].set_title("per site")
    axes[0].legend(fontsize=8)
    classes = [
        c for c in T.TERRAIN_NAMES if any(c in stats[s][horizons[-1]]["per_class"] for s in sites)
    ]
    for j, h in enumerate(horizons):
        vals = []
        for c in classes:
            entries = [stats[s][h]["per_class"][c] for s in sites if c in stats[s][h]["per_class"]]
            w = np.array([e["windows"] for e in entries], dtype=float)
            vals.append(100 * np.sum(w * [e["median_relative"] for e in entries]) / w.sum())
        axes[1].bar(np.arange(len(classes)) + j * width, vals, width, label=f"{h:g} s")
    axes[1].set_xticks(
        np.arange(len(classes)) + width * (len(horizons) - 1) / 2, classes, fontsize=8
    )
    axes[1].set_ylabel("median control error (% of distance)")
    axes[1].set_title("per terrain class under the robot (all sites)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)
