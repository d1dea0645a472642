"""``forestdata view``: one video (MP4) or animated GIF of an episode.

Each video frame shows dataset frame ``t``: the camera image, the three heightmap channels
(``HEIGHTMAP_CHANNELS``: mean z, spread, intensity; cells without lidar points grey, the robot
at the centre, its front up), and the commanded against the measured velocity over the whole
episode, forward speed and yaw rate, with a cursor at ``t``. Missing measurements (their
``observation.available`` flag false) are left out of the curves and named in the title.

The figure is drawn once; each frame redraws only the images, the cursors and the title
(blitting): about 15 frames a second on one core, so a 2-minute episode (1200 frames) takes
about a minute and a half.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from forestdata.errors import InputError, UnknownNameError
from forestdata.geometry import yaw_rate
from forestdata.schema import DT, FPS, HEIGHTMAP_CHANNELS, MODALITIES, MODEL_MODALITIES

#: Output pixels, width x height (multiples of 16, as H.264 wants), for MP4 and for GIF.
SIZE = {".mp4": (1024, 576), ".gif": (800, 450)}
HEIGHTMAP_TITLES = {
    "mean_z": "mean z (m)",
    "std_z": "spread of z (m)",
    "mean_intensity": "intensity",
}
HEIGHTMAP_CMAPS = {"mean_z": "terrain", "std_z": "magma", "mean_intensity": "gray"}


def _limits(values: np.ndarray, valid: np.ndarray, channel: str) -> tuple[float, float]:
    """Colour limits of one heightmap channel over the whole episode (robust percentiles)."""
    v = values[valid]
    if v.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(v, [2, 98])
    if channel != "mean_z":
        lo = min(lo, 0.0)
    return (float(lo), float(hi)) if hi > lo else (float(lo) - 0.5, float(lo) + 0.5)


def episode_series(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The curves of the video: time (s), commanded and measured forward speed and yaw rate
    (NaN where the measurement is missing)."""
    flags = arrays["observation.available"].astype(bool)
    lin = arrays[MODEL_MODALITIES["linear_velocity"][0]][:, 0].astype(float)
    yaw = yaw_rate(arrays[MODEL_MODALITIES["angular_velocity"][0]], DT)
    action = arrays["action"].astype(float)
    return {
        "t": np.arange(len(action)) * DT,
        "cmd_v": action[:, 0],
        "cmd_w": action[:, 1],
        "v": np.where(flags[:, MODALITIES.index("velocity_linear")], lin, np.nan),
        "w": np.where(flags[:, MODALITIES.index("velocity_angular")], yaw, np.nan),
    }


class _Figure:
    """The figure, drawn once; ``frame(t)`` redraws what changes and returns RGB pixels."""

    def __init__(self, arrays: dict[str, np.ndarray], title: str, size: tuple[int, int]):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.arrays, self.title = arrays, title
        self.flags = arrays["observation.available"].astype(bool)
        hm = arrays[MODEL_MODALITIES["lidar"][0]].astype(np.float32)
        mask = arrays.get("observation.lidar.heightmap_mask")
        mask = np.isfinite(hm[:, 0]) if mask is None else mask.astype(bool)
        self.heightmap = np.ma.masked_array(hm, mask=~np.broadcast_to(mask[:, None], hm.shape))
        self.images = arrays[MODEL_MODALITIES["camera"][0]]
        inches = (10.24, 5.76)  # one layout; the dots per inch give the pixel size
        self.fig = fig = plt.figure(figsize=inches, dpi=size[0] / inches[0])
        grid = fig.add_gridspec(2, 4, height_ratios=(1.3, 1), left=0.06, right=0.97, top=0.9,
                                bottom=0.09, wspace=0.35, hspace=0.3)  # fmt: skip
        ax = fig.add_subplot(grid[0, 0])
        ax.set_title("camera", fontsize=9)
        ax.set_axis_off()
        self.camera = ax.imshow(self._camera(0), animated=True)
        self.maps = []
        for k, name in enumerate(HEIGHTMAP_CHANNELS):
            ax = fig.add_subplot(grid[0, k + 1])
            ax.set_title(HEIGHTMAP_TITLES.get(name, name), fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
            cmap = matplotlib.colormaps[HEIGHTMAP_CMAPS.get(name, "viridis")]
            cmap = cmap.with_extremes(bad="0.8")
            lo, hi = _limits(hm[:, k], mask, name)
            im = ax.imshow(self.heightmap[0, k], cmap=cmap, vmin=lo, vmax=hi, animated=True)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03).ax.tick_params(labelsize=7)
            self.maps.append(im)
        s = episode_series(arrays)
        self.t = s["t"]
        self.cursors = []
        for col, (key, label, unit) in enumerate(
            (("v", "forward speed", "m/s"), ("w", "yaw rate", "rad/s"))
        ):
            ax = fig.add_subplot(grid[1, 2 * col : 2 * col + 2])
            ax.step(s["t"], s[f"cmd_{key}"], where="post", color="0.55", lw=1, label="commanded")
            ax.plot(s["t"], s[key], color="C0", lw=1.2, label="measured")
            ax.set_xlabel("time (s)", fontsize=8)
            ax.set_ylabel(f"{label} ({unit})", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.legend(fontsize=7, loc="upper right")
            ax.set_xlim(s["t"][0], max(s["t"][-1], DT))
            self.cursors.append(ax.axvline(0.0, color="C3", lw=1, animated=True))
        self.label = fig.text(0.5, 0.965, "", ha="center", va="center", fontsize=10,
                              animated=True)  # fmt: skip
        fig.canvas.draw()
        self.background = fig.canvas.copy_from_bbox(fig.bbox)

    def _camera(self, t: int) -> np.ndarray:
        return np.ascontiguousarray(self.images[t].transpose(1, 2, 0))

    def frame(self, t: int) -> np.ndarray:
        canvas = self.fig.canvas
        canvas.restore_region(self.background)
        self.camera.set_data(self._camera(t))
        for k, im in enumerate(self.maps):
            im.set_data(self.heightmap[t, k])
        for line in self.cursors:
            line.set_xdata([self.t[t], self.t[t]])
        missing = [m for m, ok in zip(MODALITIES, self.flags[t], strict=True) if not ok]
        self.label.set_text(
            f"{self.title}   t = {self.t[t]:6.1f} s   frame {t}"
            + (f"   missing: {', '.join(missing)}" if missing else "")
        )
        for artist in (self.camera, *self.maps, *self.cursors, self.label):
            self.fig.draw_artist(artist)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        import matplotlib.pyplot as plt

        plt.close(self.fig)


def render_episode(
    root: str | os.PathLike,
    episode: int,
    out: str | os.PathLike,
    every: int = 1,
    progress: bool = True,
) -> Path:
    """Write the video of episode (trajectory) ``episode`` of the dataset at ``root`` to
    ``out`` (``.mp4``: H.264 with imageio's FFmpeg; ``.gif``: Pillow, its frames held in memory,
    about 0.35 MB each: use ``every`` for long episodes). ``every``: render every k-th frame,
    played in real time. Returns ``out``."""
    from tqdm import tqdm

    from forestdata.loader import load_episodes

    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in SIZE:
        raise InputError(f"{out}: the video must be .mp4 or .gif")
    if every < 1:
        raise InputError(f"--every must be >= 1, got {every}")
    ds = load_episodes(root)
    if not 0 <= episode < len(ds.episodes):
        raise UnknownNameError(
            f"{root}: no episode {episode} (it has episodes 0..{len(ds.episodes) - 1})"
        )
    meta = ds.episodes[episode]
    arrays = ds.arrays(episode)
    figure = _Figure(arrays, f"{meta['trajectory']} ({meta['site']})", SIZE[suffix])
    frames = range(0, len(arrays["action"]), every)
    out.parent.mkdir(parents=True, exist_ok=True)
    bar = tqdm(frames, desc=f"view {meta['trajectory']}", unit="frame", disable=not progress)
    try:
        if suffix == ".mp4":
            import imageio.v2 as imageio

            with imageio.get_writer(
                out, fps=FPS / every, codec="libx264", quality=7, ffmpeg_log_level="error"
            ) as writer:
                for t in bar:
                    writer.append_data(figure.frame(t))
        else:
            from PIL import Image

            fast = Image.Quantize.FASTOCTREE
            images = [Image.fromarray(figure.frame(t)).quantize(256, fast) for t in bar]
            images[0].save(out, save_all=True, append_images=images[1:],
                           duration=int(round(1000 * DT * every)), loop=0)  # fmt: skip
    finally:
        figure.close()
    return out
