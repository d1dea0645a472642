"""Per-episode report figure: trajectory, commands vs measured velocity, availability timeline,
sample camera and heightmap frames. Drawn from an episode cache folder (``pipeline``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from forestdata.schema import DT, MODALITIES


def episode_figure(folder: Path, out: Path) -> Path:
    """Write the report figure (PNG) of one episode cache folder to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    meta = json.loads((folder / "episode.json").read_text())

    def load(k):
        p = folder / f"{k}.npy"
        return np.load(p, mmap_mode="r") if p.exists() else None

    pos, avail, action = load("pose.position"), load("observation.available"), load("action")
    vel, ang = load("observation.velocity.linear"), load("observation.velocity.angular")
    t = np.arange(len(pos)) * DT
    yaw_rate = 2 * np.arctan2(ang[:, 3], ang[:, 0]) / DT
    ok = avail[:, 0]
    fig = plt.figure(figsize=(14, 9))
    gs = fig.add_gridspec(3, 4)
    ax = fig.add_subplot(gs[0:2, 0:2])
    ax.plot(pos[:, 0], pos[:, 1], label="lidar odometry")
    tp = load("truth.pose.position")
    if tp is not None:
        ax.plot(tp[:, 0], tp[:, 1], "--", label="ground truth")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, map)")
    ax.set_ylabel("y (m, map)")
    ax.set_title(f"{meta['trajectory']} ({meta['site']}): trajectory")
    ax.legend()
    ax = fig.add_subplot(gs[0, 2:])
    ax.plot(t, action[:, 0], label="command v (m/s)")
    ax.plot(t[ok], vel[ok, 0], ".", ms=2, label="measured forward v")
    ax.legend(fontsize=7)
    ax.set_title("commands vs measured velocity")
    ax = fig.add_subplot(gs[1, 2:])
    ax.plot(t, action[:, 1], label="command w (rad/s)")
    ax.plot(t[ok], yaw_rate[ok], ".", ms=2, label="measured yaw rate")
    ax.legend(fontsize=7)
    ax.set_xlabel("t (s)")
    ax = fig.add_subplot(gs[2, 0:2])
    ax.imshow(
        ~avail.T,
        aspect="auto",
        cmap="Reds",
        interpolation="nearest",
        extent=[0, t[-1] + DT, len(MODALITIES) - 0.5, -0.5],
    )
    ax.set_yticks(range(len(MODALITIES)), MODALITIES, fontsize=7)
    ax.set_title("availability (red = unavailable)")
    ax.set_xlabel("t (s)")
    cam, hm, mask = (
        load("observation.images.front"),
        load("observation.lidar.heightmap"),
        load("observation.lidar.heightmap_mask"),
    )
    if cam is None:
        cam = np.load(folder / "camera.npy", mmap_mode="r")
    k = (
        int(np.flatnonzero(avail[:, 4])[len(np.flatnonzero(avail[:, 4])) // 2])
        if avail[:, 4].any()
        else 0
    )
    ax = fig.add_subplot(gs[2, 2])
    ax.imshow(np.asarray(cam[k]).transpose(1, 2, 0))
    ax.set_title(f"camera, frame {k}")
    ax.axis("off")
    j = (
        int(np.flatnonzero(avail[:, 3])[len(np.flatnonzero(avail[:, 3])) // 2])
        if avail[:, 3].any()
        else 0
    )
    ax = fig.add_subplot(gs[2, 3])
    z = np.where(mask[j], hm[j, 0], np.nan)
    im = ax.imshow(z, cmap="terrain", extent=[1, -1, -1, 1])
    fig.colorbar(im, ax=ax, label="mean z (m)")
    ax.set_title(f"heightmap, frame {j} (up = front)")
    q = meta["quality"].get("truth")
    if q:
        fig.suptitle(
            f"forward v RMSE {q['forward_velocity_rmse']:.3f} m/s, yaw-rate RMSE "
            f"{q['yaw_rate_rmse']:.3f} rad/s, drift {q['endpoint_drift_pct'] or 0:.2f} %"
        )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out
