"""The camera pass: images on the 0.1 s grid (``observation.images.front``).

One streaming pass over the camera topic: each image (CompressedImage or raw Image) goes to
the frame whose window ``(t - dt, t]`` holds its stamp (``resample.grid_index``), resized to
``size x size`` (area interpolation) and written into a memory-mapped ``.npy`` of
``(N, 3, size, size)`` uint8 RGB; a later image of the same window replaces an earlier one
(the latest frame). Frames without an image stay black and unavailable; undecodable images
are counted as corrupt. Raw images of every standard ROS encoding are decoded
(``raw_image_to_rgb``: rosbags-image, through OpenCV's colour conversions), compressed ones
by OpenCV's ``imdecode``.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
from forestdata.conversion.bag import BagSet, stamp_of
from forestdata.conversion.clocks import StreamClock
from forestdata.conversion.resample import drop_isolated_stamps, grid_index

from forestdata.errors import InputError


def camera_pass(
    bag: BagSet,
    topic: str | None,
    out: Path,
    grid: np.ndarray,
    size: int,
    t_end: float | None,
    max_jump: float | None = None,
    clock: StreamClock | None = None,
) -> tuple[np.ndarray, dict]:
    """The latest image in ``(t - dt, t]`` of each grid time ``t`` of ``grid`` (N,) s, from
    messages up to log time ``t_end``, written to ``out``; returns ``(available (N,) bool,
    counts)``. No topic: all black. An image whose stamp jumps more than ``max_jump`` s (when
    given) while the next ones stay on the clock is corrupt (``resample.drop_isolated_stamps``:
    dropped, counted). With ``clock``, the stamps are put on the reference clock before they
    are placed (``clocks.StreamClock.align``; a drifting clock is a ``ClockError``)."""
    grid0, n = float(grid[0]), len(grid)
    images = np.lib.format.open_memmap(out, mode="w+", dtype=np.uint8, shape=(n, 3, size, size))
    ok = np.zeros(n, dtype=bool)
    counts = {"images": 0, "corrupt": 0}
    if topic is not None:
        undecodable = Counter()  # messages of this pass that fail to deserialise
        messages = bag.messages({"camera": topic}, undecodable)
        stamped = ((log_time, stamp_of(msg, log_time), msg) for _, log_time, msg in messages)
        bad_stamps = []
        if max_jump is not None:
            stamped = drop_isolated_stamps(stamped, _stamp, max_jump, bad_stamps.append)
        if clock is not None:
            stamped = clock.align(stamped, _log_time, _stamp, _shifted)
        for log_time, stamp, msg in stamped:
            if t_end is not None and log_time > t_end:
                break
            k = grid_index(stamp, grid0)
            if k < 0 or k >= n:
                continue
            image = image_frame(msg, size)
            if image is None:
                counts["corrupt"] += 1
                continue
            images[k] = image
            ok[k] = True
            counts["images"] += 1
        counts["corrupt"] += undecodable["camera"] + len(bad_stamps)
        if clock is not None:
            clock.check()
    images.flush()
    del images
    return ok, counts


def image_frame(msg, size: int) -> np.ndarray | None:
    """A camera message (CompressedImage or Image) as a grid frame's image: ``(3, size,
    size)`` uint8 RGB, resized by area interpolation; ``None`` if undecodable."""
    import cv2

    img = _decode_image(msg, cv2)
    if img is None:
        return None
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA).transpose(2, 0, 1)


def _log_time(item: tuple) -> float:
    return item[0]


def _stamp(item: tuple) -> float:
    return item[1]


def _shifted(item: tuple, shift: float) -> tuple:
    """``(log time, stamp, message)`` with the stamp moved by ``shift`` s."""
    log_time, stamp, msg = item
    return log_time, stamp + shift, msg


def _decode_image(msg, cv2) -> np.ndarray | None:
    """RGB uint8 (H, W, 3) from a CompressedImage or Image message, ``None`` if undecodable."""
    try:
        if hasattr(msg, "format"):  # CompressedImage
            bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
            return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return raw_image_to_rgb(msg)
    except Exception:  # an unknown encoding, a size that does not fit the data, ...
        return None


#: OpenCV's generic types (no colour order; cv_bridge's ``passthrough`` encoding of an OpenCV
#: image) read as OpenCV holds images: one channel grey, three BGR, four BGRA.
_GENERIC = {
    f"{depth}UC{n}": f"{name}{depth}"
    for depth in (8, 16)
    for n, name in ((1, "mono"), (3, "bgr"), (4, "bgra"))
} | {"8U": "mono8", "16U": "mono16"}
#: YUV 4:2:0 encodings: 1.5 rows of bytes per row of pixels.
_YUV420 = ("nv12", "nv21")


def raw_image_to_rgb(msg) -> np.ndarray:
    """RGB uint8 (H, W, 3) of a raw ``sensor_msgs/Image`` of any standard encoding.

    The rows (``step`` bytes each, padding dropped) in the message's byte order
    (``is_bigendian``) are converted by rosbags-image, that is OpenCV's ``cvtColor``: colour
    orders, alpha dropped, grey repeated, Bayer patterns demosaiced, YUV 4:2:2 and 4:2:0;
    16-bit images are scaled to 8 bit (``round(v * 255 / 65535)``). Generic types
    (``8UC3``, ``16UC1``, ...) are read as OpenCV's (``_GENERIC``). Raises on an encoding it
    does not know (float images such as ``32FC1`` depth) or data that does not fit the size.
    """
    from types import SimpleNamespace

    from rosbags.image import image_to_cvimage
    from rosbags.image.image import to_cvtype

    enc = _GENERIC.get(msg.encoding.strip().upper()) or msg.encoding.strip().lower()
    depth, _, typestr, channels = to_cvtype(enc)
    if typestr not in ("uint8", "uint16"):
        raise InputError(f"image encoding {msg.encoding!r}: not an 8- or 16-bit image")
    rows = msg.height * 3 // 2 if enc in _YUV420 else msg.height
    row_bytes = msg.width * channels * depth // 8
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if msg.step > row_bytes:  # padded rows
        data = data[: rows * msg.step].reshape(rows, msg.step)[:, :row_bytes]
    packed = SimpleNamespace(
        height=rows,
        width=msg.width,
        encoding=enc,
        is_bigendian=bool(msg.is_bigendian),
        data=np.ascontiguousarray(data).reshape(-1),
    )
    rgb = image_to_cvimage(packed, "rgb16" if depth == 16 else "rgb8")
    if rgb.dtype == np.uint16:
        rgb = (rgb.astype(np.uint32) * 255 + 32767) // 65535
    return np.ascontiguousarray(rgb, dtype=np.uint8)
