"""Per-episode report figure: trajectory, commands vs measured velocity, availability timeline,
sample camera and heightmap frames; the title flags motion that is mostly standstill or
back-and-forth (``forestdata.motion``). Drawn from an episode cache folder (``cache``), one panel
function each."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from forestdata.conversion.cache import feature_path, read_meta

from forestdata.geometry import yaw_rate
from forestdata.motion import motion_warnings
from forestdata.schema import DT, MODALITIES


def episode_figure(folder: Path, out: Path) -> Path:
    """Write the report figure (PNG) of one episode cache folder to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    meta = read_meta(folder)

    def load(k):
        p = feature_path(folder, k)
        return np.load(p, mmap_mode="r") if p.exists() else None

    avail = load("observation.available")
    t = np.arange(len(avail)) * DT
    fig = plt.figure(figsize=(14, 9))
    gs = fig.add_gridspec(3, 4)
    _trajectory_panel(fig.add_subplot(gs[0:2, 0:2]), load, meta)
    _velocity_panels(fig.add_subplot(gs[0, 2:]), fig.add_subplot(gs[1, 2:]), load, t, avail)
    _availability_panel(fig.add_subplot(gs[2, 0:2]), t, avail)
    cam = load("observation.images.front")
    if cam is None:
        cam = np.load(folder / "camera.npy", mmap_mode="r")
    _camera_panel(fig.add_subplot(gs[2, 2]), cam, avail)
    _heightmap_panel(fig, fig.add_subplot(gs[2, 3]), load, avail)
    title = []
    q = meta["quality"].get("truth")
    if q:
        title.append(
            f"forward v RMSE {q['forward_velocity_rmse']:.3f} m/s, yaw-rate RMSE "
            f"{q['yaw_rate_rmse']:.3f} rad/s, drift {q['endpoint_drift_pct'] or 0:.2f} %"
        )
    flags = motion_warnings(meta["quality"].get("motion", {}))
    title += [f"motion: {w}" for w in flags]
    if title:
        fig.suptitle("\n".join(title), color="darkred" if flags else "black")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _trajectory_panel(ax, load, meta: dict) -> None:
    pos = load("pose.position")
    ax.plot(pos[:, 0], pos[:, 1], label="lidar odometry")
    tp = load("truth.pose.position")
    if tp is not None:
        ax.plot(tp[:, 0], tp[:, 1], "--", label="ground truth")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, map)")
    ax.set_ylabel("y (m, map)")
    ax.set_title(f"{meta['trajectory']} ({meta['site']}): trajectory")
    ax.legend()


def _velocity_panels(ax_v, ax_w, load, t: np.ndarray, avail: np.ndarray) -> None:
    """Commands against the measured forward velocity and yaw rate (where available)."""
    action = load("action")
    vel, ang = load("observation.velocity.linear"), load("observation.velocity.angular")
    yaw = yaw_rate(ang, DT)
    ok = avail[:, 0]
    ax_v.plot(t, action[:, 0], label="command v (m/s)")
    ax_v.plot(t[ok], vel[ok, 0], ".", ms=2, label="measured forward v")
    ax_v.legend(fontsize=7)
    ax_v.set_title("commands vs measured velocity")
    ax_w.plot(t, action[:, 1], label="command w (rad/s)")
    ax_w.plot(t[ok], yaw[ok], ".", ms=2, label="measured yaw rate")
    ax_w.legend(fontsize=7)
    ax_w.set_xlabel("t (s)")


def _availability_panel(ax, t: np.ndarray, avail: np.ndarray) -> None:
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


def _middle_available(flags: np.ndarray) -> int:
    """The middle one of the frames where ``flags`` holds (0 if none)."""
    idx = np.flatnonzero(flags)
    return int(idx[len(idx) // 2]) if len(idx) else 0


def _camera_panel(ax, cam, avail: np.ndarray) -> None:
    k = _middle_available(avail[:, MODALITIES.index("camera")])
    ax.imshow(np.asarray(cam[k]).transpose(1, 2, 0))
    ax.set_title(f"camera, frame {k}")
    ax.axis("off")


def _heightmap_panel(fig, ax, load, avail: np.ndarray) -> None:
    hm, mask = load("observation.lidar.heightmap"), load("observation.lidar.heightmap_mask")
    j = _middle_available(avail[:, MODALITIES.index("lidar")])
    z = np.where(mask[j], hm[j, 0], np.nan)
    im = ax.imshow(z, cmap="terrain", extent=[1, -1, -1, 1])
    fig.colorbar(im, ax=ax, label="mean z (m)")
    ax.set_title(f"heightmap, frame {j} (up = front)")
