"""vibr_learner.observations.images: every accepted encoding and row padding decode to the same RGB pixels,
compressed images (JPEG, PNG, as image_transport sends them) decode in the colour order their
format names, bad messages fail clearly, and fit_to crops to the aspect ratio before resizing."""

from __future__ import annotations

import array

import cv2
import numpy as np
import pytest

from vibr_learner.observations.images import (SUPPORTED_ENCODINGS, decode_compressed, decode_image, encode_compressed,
                                              fit_to)


def _rgb(height: int = 30, width: int = 40, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def encode(rgb: np.ndarray, encoding: str, padding: int = 0, alpha_seed: int = 1) -> tuple[int, bytes]:
    """The (step, data) a camera driver would publish for ``rgb`` in ``encoding``."""
    h, w, _ = rgb.shape
    if encoding == "rgb8":
        pixels = rgb
    elif encoding == "bgr8":
        pixels = rgb[..., ::-1]
    elif encoding in ("rgba8", "bgra8"):
        alpha = np.random.default_rng(alpha_seed).integers(0, 256, (h, w, 1), dtype=np.uint8)
        colour = rgb if encoding == "rgba8" else rgb[..., ::-1]
        pixels = np.concatenate([colour, alpha], axis=2)
    elif encoding == "mono8":
        pixels = rgb[..., :1]
    else:
        raise AssertionError(encoding)
    rows = np.ascontiguousarray(pixels).reshape(h, -1)
    padded = np.full((h, rows.shape[1] + padding), 0xAB, dtype=np.uint8)
    padded[:, : rows.shape[1]] = rows
    return padded.shape[1], padded.tobytes()


def photo(height: int = 480, width: int = 640) -> np.ndarray:
    """A natural picture at a camera's resolution (scikit-image's astronaut, resized): what
    JPEG's error is judged on, unlike noise, which no codec compresses well."""
    from skimage import data

    return np.ascontiguousarray(cv2.resize(data.astronaut(), (width, height), interpolation=cv2.INTER_AREA))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def grey(rgb: np.ndarray) -> np.ndarray:
    """The rgb8 image equivalent to a mono8 one made from channel 0."""
    return np.repeat(rgb[..., :1], 3, axis=2)


@pytest.mark.parametrize("padding", [0, 5, 64])
@pytest.mark.parametrize("encoding", SUPPORTED_ENCODINGS)
def test_every_encoding_and_padding_decodes_to_the_rgb8_pixels(encoding: str, padding: int) -> None:
    rgb = _rgb()
    expected = grey(rgb) if encoding == "mono8" else rgb
    step, data = encode(rgb, encoding, padding)
    decoded = decode_image(encoding, 30, 40, step, data)
    assert decoded.shape == (30, 40, 3) and decoded.dtype == np.uint8
    np.testing.assert_array_equal(decoded, expected)


def test_accepts_array_array_and_numpy_buffers_as_rclpy_gives_them() -> None:
    rgb = _rgb()
    step, data = encode(rgb, "bgr8", padding=3)
    np.testing.assert_array_equal(decode_image("bgr8", 30, 40, step, array.array("B", data)), rgb)
    np.testing.assert_array_equal(decode_image("bgr8", 30, 40, step, np.frombuffer(data, np.uint8)), rgb)


@pytest.mark.parametrize("encoding", ["16UC1", "yuv422", "bayer_rggb8", "RGB8", ""])
def test_unsupported_encoding_is_named_in_the_error(encoding: str) -> None:
    with pytest.raises(ValueError, match="unsupported image encoding") as err:
        decode_image(encoding, 2, 2, 6, bytes(12))
    assert repr(encoding) in str(err.value) and "rgb8" in str(err.value)


def test_inconsistent_sizes_are_rejected_with_the_numbers() -> None:
    with pytest.raises(ValueError, match="step 100 is shorter than width\\*3 = 120"):
        decode_image("rgb8", 10, 40, 100, bytes(1000))
    with pytest.raises(ValueError, match="needs 1200 bytes, got 1199"):
        decode_image("rgb8", 10, 40, 120, bytes(1199))
    with pytest.raises(ValueError, match="needs 1200 bytes, got 1201"):
        decode_image("rgb8", 10, 40, 120, bytes(1201))
    with pytest.raises(ValueError, match="no pixels"):
        decode_image("mono8", 0, 40, 40, b"")


def test_fit_to_keeps_an_image_of_the_target_size() -> None:
    rgb = _rgb(84, 84)
    np.testing.assert_array_equal(fit_to(rgb, 84), rgb)
    np.testing.assert_array_equal(fit_to(rgb, (84, 84)), rgb)


def test_fit_to_center_crops_to_the_aspect_ratio_before_resizing() -> None:
    rgb = _rgb(480, 640)
    out = fit_to(rgb, 84)
    assert out.shape == (84, 84, 3) and out.flags["C_CONTIGUOUS"]
    # The 80 columns on each side are cropped away: changing them changes nothing.
    changed = rgb.copy()
    changed[:, :80] = 0
    changed[:, 560:] = 255
    np.testing.assert_array_equal(fit_to(changed, 84), out)
    np.testing.assert_array_equal(fit_to(rgb[:, 80:560], 84), out)
    # A tall image loses rows at the top and bottom instead.
    tall = _rgb(200, 100)
    np.testing.assert_array_equal(fit_to(tall, (50, 100)), tall[75:125])


def test_fit_to_resizes_by_area_averaging() -> None:
    # A 2x2 checker of 0/255 blocks averages to uniform grey when shrunk by 2 in each direction.
    checker = np.zeros((168, 168, 3), np.uint8)
    checker[0::2, 0::2] = 255
    checker[1::2, 1::2] = 255
    out = fit_to(checker, 84)
    assert np.abs(out.astype(int) - 128).max() <= 1


def test_fit_to_handles_padded_decoded_views_and_upscaling() -> None:
    rgb = _rgb(48, 64)
    step, data = encode(rgb, "rgb8", padding=7)
    view = decode_image("rgb8", 48, 64, step, data)
    np.testing.assert_array_equal(fit_to(view, 32), fit_to(rgb, 32))
    assert fit_to(rgb, (96, 128)).shape == (96, 128, 3)


def test_fit_to_rejects_what_is_not_an_rgb_image() -> None:
    with pytest.raises(ValueError, match="H x W x 3 uint8"):
        fit_to(np.zeros((10, 10), np.uint8), 84)
    with pytest.raises(ValueError, match="H x W x 3 uint8"):
        fit_to(np.zeros((10, 10, 3), np.float32), 84)
    with pytest.raises(ValueError, match="positive"):
        fit_to(_rgb(), 0)


def test_jpeg_at_quality_90_decodes_within_its_error_in_the_right_colour_order() -> None:
    rgb = photo()
    format, data = encode_compressed(rgb, "jpeg", jpeg_quality=90)
    assert format == "rgb8; jpeg compressed bgr8" and len(data) < rgb.nbytes / 5
    decoded = decode_compressed(format, data)
    assert decoded.shape == (480, 640, 3) and decoded.dtype == np.uint8
    assert psnr(decoded, rgb) >= 30.0
    # Red and blue swapped would be far off: the order named by the format is what was applied.
    assert psnr(decoded[..., ::-1], rgb) < 25.0
    assert psnr(decode_compressed("rgb8; jpeg compressed rgb8", data)[..., ::-1], rgb) >= 30.0


@pytest.mark.parametrize("format, pixels", [
    ("rgb8; png compressed bgr8", lambda rgb: rgb[..., ::-1]),   # image_transport (colour)
    ("bgr8; png compressed bgr8", lambda rgb: rgb[..., ::-1]),
    ("rgb8; png compressed rgb8", lambda rgb: rgb),              # a codec given RGB order
    ("png", lambda rgb: rgb[..., ::-1]),                         # older plugins: the codec only
    ("bgra8; png compressed bgra8", lambda rgb: np.dstack([rgb[..., ::-1], np.full(rgb.shape[:2], 7, np.uint8)])),
    ("rgba8; png compressed rgba8", lambda rgb: np.dstack([rgb, np.full(rgb.shape[:2], 7, np.uint8)])),
], ids=["rgb8-bgr", "bgr8-bgr", "rgb8-rgb", "legacy", "bgra8", "rgba8"])
def test_png_decodes_to_the_exact_pixels_in_the_order_its_format_names(format, pixels) -> None:
    rgb = _rgb(48, 64)
    ok, data = cv2.imencode(".png", np.ascontiguousarray(pixels(rgb)))
    np.testing.assert_array_equal(decode_compressed(format, data.tobytes()), rgb)


def test_grey_compressed_images_become_three_equal_channels() -> None:
    rgb = _rgb(48, 64)
    ok, data = cv2.imencode(".png", rgb[..., 0])
    np.testing.assert_array_equal(decode_compressed("mono8; png compressed ", data.tobytes()), grey(rgb))
    format, data = encode_compressed(rgb, "png")
    np.testing.assert_array_equal(decode_compressed(format, data), rgb)  # PNG is lossless


def test_bad_compressed_images_fail_clearly() -> None:
    with pytest.raises(ValueError, match="unsupported compressed image format 'qoi'"):
        decode_compressed("qoi", b"qoif")
    with pytest.raises(ValueError, match="unsupported compressed image format"):
        decode_compressed("16UC1; compressedDepth png", b"")
    with pytest.raises(ValueError, match="100 bytes of 'rgb8; jpeg compressed bgr8' data do not decode"):
        decode_compressed("rgb8; jpeg compressed bgr8", bytes(100))
    ok, depth = cv2.imencode(".png", np.zeros((4, 4), np.uint16))
    with pytest.raises(ValueError, match="uint16; only 8-bit"):
        decode_compressed("16UC1; png compressed ", depth.tobytes())
    with pytest.raises(ValueError, match="jpeg_quality"):
        encode_compressed(_rgb(), "jpeg", jpeg_quality=0)
