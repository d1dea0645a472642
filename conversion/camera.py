"""The camera pass: images on the 0.1 s grid (``observation.images.front``).

One streaming pass over the camera topic: each image (CompressedImage or raw Image) goes to
the frame whose window ``(t - dt, t]`` holds its stamp (``resample.grid_index``), resized to
``size x size`` (area interpolation) and written into a memory-mapped ``.npy`` of
``(N, 3, size, size)`` uint8 RGB; a later image of the same window replaces an earlier one
(the latest frame). Frames without an image stay black and unavailable; undecodable images
are counted as corrupt.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
from forestdata.conversion.bag import BagSet, stamp_of
from forestdata.conversion.resample import grid_index


def camera_pass(
    bag: BagSet, topic: str | None, out: Path, grid: np.ndarray, size: int, t_end: float | None
) -> tuple[np.ndarray, dict]:
    """The latest image in ``(t - dt, t]`` of each grid time ``t`` of ``grid`` (N,) s, from
    messages up to log time ``t_end``, written to ``out``; returns ``(available (N,) bool,
    counts)``. No topic: all black."""
    grid0, n = float(grid[0]), len(grid)
    images = np.lib.format.open_memmap(out, mode="w+", dtype=np.uint8, shape=(n, 3, size, size))
    ok = np.zeros(n, dtype=bool)
    counts = {"images": 0, "corrupt": 0}
    if topic is not None:
        import cv2

        undecodable = Counter()  # messages of this pass that fail to deserialise
        for _, log_time, msg in bag.messages({"camera": topic}, undecodable):
            if t_end is not None and log_time > t_end:
                break
            k = grid_index(stamp_of(msg, log_time), grid0)
            if k < 0 or k >= n:
                continue
            img = _decode_image(msg, cv2)
            if img is None:
                counts["corrupt"] += 1
                continue
            resized = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
            images[k] = resized.transpose(2, 0, 1)
            ok[k] = True
            counts["images"] += 1
        counts["corrupt"] += undecodable["camera"]
    images.flush()
    del images
    return ok, counts


def _decode_image(msg, cv2) -> np.ndarray | None:
    """RGB uint8 (H, W, 3) from a CompressedImage or Image message, ``None`` if undecodable."""
    try:
        if hasattr(msg, "format"):  # CompressedImage
            bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
            return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        a = np.asarray(msg.data, dtype=np.uint8)
        enc = msg.encoding.lower()
        ch = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}.get(enc)
        if ch is None:
            return None
        a = a.reshape(msg.height, msg.step)[:, : msg.width * ch].reshape(msg.height, msg.width, ch)
        if enc == "mono8":
            return np.repeat(a, 3, axis=2)
        if enc.startswith("bgr"):
            return a[..., 2::-1].copy()
        return a[..., :3].copy()
    except Exception:
        return None
