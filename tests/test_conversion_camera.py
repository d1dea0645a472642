"""Raw sensor_msgs/Image decoding (``conversion.camera``): every standard encoding."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from forestdata.conversion.camera import _decode_image, raw_image_to_rgb

H, W = 6, 8
RGB = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
GREY = RGB[..., 0]


def _msg(pixels: np.ndarray, encoding: str, bigendian: bool = False, pad: int = 0, width=None):
    """An Image message of ``pixels`` (H, W[, C]) uint8/uint16, rows padded by ``pad`` bytes
    (``width``: of the image, when a row of ``pixels`` holds other than one byte a pixel)."""
    order = ">" if bigendian else "<"
    rows = pixels.astype(pixels.dtype.newbyteorder(order)).reshape(len(pixels), -1)
    raw = rows.view(np.uint8).reshape(len(pixels), -1)
    raw = np.concatenate([raw, np.full((len(raw), pad), 7, np.uint8)], axis=1)
    return SimpleNamespace(
        height=len(pixels) if encoding not in ("nv12", "nv21") else len(pixels) * 2 // 3,
        width=width or pixels.shape[1],
        encoding=encoding,
        is_bigendian=int(bigendian),
        step=raw.shape[1],
        data=raw.reshape(-1),
    )


def _alpha(a: np.ndarray) -> np.ndarray:
    return np.concatenate([a, np.full(a.shape[:2] + (1,), 200, a.dtype)], axis=2)


def _to16(a: np.ndarray) -> np.ndarray:
    return a.astype(np.uint16) * 257  # v -> v * 65535 / 255 exactly


COLOUR_CASES = {
    "rgb8": RGB,
    "bgr8": RGB[..., ::-1],
    "rgba8": _alpha(RGB),
    "bgra8": _alpha(RGB[..., ::-1]),
    "8UC3": RGB[..., ::-1],  # generic: OpenCV's order, BGR
    "8UC4": _alpha(RGB[..., ::-1]),
    "rgb16": _to16(RGB),
    "bgr16": _to16(RGB[..., ::-1]),
    "rgba16": _to16(_alpha(RGB)),
    "bgra16": _to16(_alpha(RGB[..., ::-1])),
    "16UC3": _to16(RGB[..., ::-1]),
}
GREY_CASES = {"mono8": GREY, "8UC1": GREY, "mono16": _to16(GREY), "16UC1": _to16(GREY)}


@pytest.mark.parametrize("encoding", sorted(COLOUR_CASES))
@pytest.mark.parametrize("bigendian", [False, True])
def test_colour_encodings_round_trip(encoding, bigendian):
    msg = _msg(COLOUR_CASES[encoding], encoding, bigendian)
    out = _decode_image(msg, cv2)
    assert out is not None and out.dtype == np.uint8 and out.shape == (H, W, 3)
    np.testing.assert_array_equal(out, RGB)


@pytest.mark.parametrize("encoding", sorted(GREY_CASES))
@pytest.mark.parametrize("bigendian", [False, True])
def test_grey_encodings_round_trip(encoding, bigendian):
    out = _decode_image(_msg(GREY_CASES[encoding], encoding, bigendian), cv2)
    np.testing.assert_array_equal(out, np.repeat(GREY[..., None], 3, axis=2))


def test_16_bit_is_scaled_to_8_bit_rounded_and_byte_order_matters():
    values = np.array([[0, 128, 255, 256, 65535, 32896]], np.uint16)
    out = raw_image_to_rgb(_msg(values, "mono16"))[0, :, 0]
    expect = np.round(values[0].astype(float) * 255 / 65535).astype(np.uint8)
    np.testing.assert_array_equal(out, expect)
    swapped = _msg(values, "mono16", bigendian=True)
    swapped.is_bigendian = 0  # the bytes read in the wrong order: another image
    assert not np.array_equal(raw_image_to_rgb(swapped)[0, :, 0], out)


def test_padded_rows_are_cropped():
    for encoding, pixels in [("rgb8", RGB), ("bgr16", _to16(RGB[..., ::-1]))]:
        out = raw_image_to_rgb(_msg(pixels, encoding, pad=5))
        np.testing.assert_array_equal(out, RGB)


BAYER = {  # the colour at each position of the 2x2 pattern, rows first
    "rggb": ((0, 1), (1, 2)),
    "bggr": ((2, 1), (1, 0)),
    "gbrg": ((1, 2), (0, 1)),
    "grbg": ((1, 0), (2, 1)),
}


@pytest.mark.parametrize("pattern", sorted(BAYER))
@pytest.mark.parametrize("bits", [8, 16])
def test_bayer_of_a_uniform_colour_decodes_to_that_colour(pattern, bits):
    colour = np.array([200, 120, 40])
    mosaic = np.zeros((H, W), np.uint16 if bits == 16 else np.uint8)
    for i in range(2):
        for j in range(2):
            mosaic[i::2, j::2] = colour[BAYER[pattern][i][j]] * (257 if bits == 16 else 1)
    out = raw_image_to_rgb(_msg(mosaic, f"bayer_{pattern}{bits}"))
    np.testing.assert_array_equal(out, np.broadcast_to(colour, (H, W, 3)))


@pytest.mark.parametrize("encoding", ["uyvy", "yuv422", "yuyv", "yuv422_yuy2", "nv12", "nv21"])
def test_yuv_of_a_uniform_colour_decodes_near_that_colour(encoding):
    colour = np.array([180, 90, 60], np.uint8)
    # OpenCV's own encoder (BT.601, video range) of the uniform image: Y, U and V planes
    i420 = cv2.cvtColor(np.broadcast_to(colour, (H, W, 3)).copy(), cv2.COLOR_RGB2YUV_I420)
    y, u, v = i420.reshape(-1)[[0, H * W, H * W + H * W // 4]]
    if encoding in ("nv12", "nv21"):
        chroma = np.tile([u, v] if encoding == "nv12" else [v, u], (H // 2, W // 2))
        raw = np.concatenate([np.full((H, W), y, np.uint8), chroma.astype(np.uint8)])
    else:
        pair = {"uyvy": [u, y, v, y], "yuv422": [u, y, v, y]}.get(encoding, [y, u, y, v])
        raw = np.tile(np.array(pair, np.uint8), (H, W // 2))
    out = raw_image_to_rgb(_msg(raw, encoding, width=W))
    assert out.shape == (H, W, 3)
    np.testing.assert_allclose(out.astype(int), np.broadcast_to(colour, (H, W, 3)), atol=3)


@pytest.mark.parametrize(
    "msg",
    [
        _msg(np.zeros((H, W), np.float32).view(np.uint8), "32FC1"),  # depth: not a camera image
        _msg(GREY, "mystery8"),
        SimpleNamespace(height=H, width=W, encoding="rgb8", is_bigendian=0, step=3 * W, data=GREY),
    ],
)
def test_undecodable_images_are_none(msg):
    assert _decode_image(msg, cv2) is None


def test_compressed_images_are_decoded_by_opencv():
    ok, jpg = cv2.imencode(".png", RGB[..., ::-1])
    assert ok
    out = _decode_image(SimpleNamespace(format="png", data=jpg.reshape(-1)), cv2)
    np.testing.assert_array_equal(out, RGB)
    assert _decode_image(SimpleNamespace(format="jpeg", data=np.zeros(10, np.uint8)), cv2) is None
