"""``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` payloads -> the RGB input a
policy was trained on (and RGB -> compressed payloads, for the recorder).

ROS-free on purpose: the policy node, the learner's synchronizer and the MCAP reader all
turn image messages into ``H x W x 3 uint8`` RGB arrays, and only this module knows the
encodings and the compressed formats. Real cameras publish whatever their driver does (BGR, with alpha, grey, rows
padded to an alignment), so everything here checks sizes and fails with a clear
``ValueError`` instead of producing a silently wrong picture.
"""

from __future__ import annotations

from typing import Union

import cv2
import numpy as np

# Encoding -> (bytes per pixel, OpenCV conversion to RGB or None when already RGB).
_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
}

SUPPORTED_ENCODINGS: tuple[str, ...] = tuple(_ENCODINGS)

ImageSize = Union[int, tuple[int, int]]


def decode_image(encoding: str, height: int, width: int, step: int, data) -> np.ndarray:
    """Returns the image as ``height x width x 3`` uint8 RGB.

    ``encoding``, ``height``, ``width``, ``step`` and ``data`` are the fields of a
    ``sensor_msgs/Image``: ``step`` is the length of one row in bytes and may exceed
    ``width * bytes_per_pixel`` (padded rows); ``data`` is anything that exposes a byte
    buffer (``bytes``, ``array.array``, a uint8 numpy array) and must hold exactly
    ``step * height`` bytes. ``mono8`` is replicated to three equal channels, alpha is
    dropped. For ``rgb8`` the result may share memory with ``data``; copy it before writing.

    Raises ``ValueError`` naming the problem for an unsupported encoding or sizes that do
    not fit together.
    """
    if encoding not in _ENCODINGS:
        raise ValueError(
            f"unsupported image encoding {encoding!r}; supported: {', '.join(SUPPORTED_ENCODINGS)}")
    channels, conversion = _ENCODINGS[encoding]
    height, width, step = int(height), int(width), int(step)
    if height <= 0 or width <= 0:
        raise ValueError(f"{encoding} image has no pixels: height={height}, width={width}")
    if step < width * channels:
        raise ValueError(
            f"{encoding} image row step {step} is shorter than width*{channels} = {width * channels} bytes")
    buffer = np.frombuffer(data, dtype=np.uint8)
    if buffer.size != step * height:
        raise ValueError(
            f"{encoding} image of {height}x{width} with step {step} needs {step * height} bytes, "
            f"got {buffer.size}")
    rows = buffer.reshape(height, step)[:, : width * channels]
    pixels = rows.reshape(height, width, channels)
    if conversion is None:
        return pixels
    return cv2.cvtColor(pixels, conversion)


# Codecs of image_transport's ``compressed`` transport, by the name its format string uses.
COMPRESSED_CODECS: dict[str, str] = {"jpeg": ".jpg", "jpg": ".jpg", "png": ".png"}
_COMPRESSED_TO_RGB = {(3, "bgr"): cv2.COLOR_BGR2RGB, (3, "rgb"): None,
                      (4, "bgr"): cv2.COLOR_BGRA2RGB, (4, "rgb"): cv2.COLOR_RGBA2RGB}


def _parse_format(format: str) -> tuple[str, str]:
    """``"rgb8; jpeg compressed bgr8"`` -> ("jpeg", "bgr"); the older ``"jpeg"`` -> ("jpeg", "bgr").

    The part after ``compressed`` names the channel order the codec was given (image_transport
    converts colour images to bgr8, OpenCV's order, before encoding); without it the data is in
    OpenCV's order, as the older plugins that wrote only the codec name did.
    """
    text = format.strip().lower()
    if ";" in text:
        _, text = (part.strip() for part in text.split(";", 1))
    words = text.split()
    if not words or words[0] not in COMPRESSED_CODECS:
        raise ValueError(f"unsupported compressed image format {format!r}; supported: JPEG and PNG as "
                         f"image_transport's compressed transport writes them (e.g. 'rgb8; jpeg compressed bgr8')")
    order = words[2] if len(words) >= 3 and words[1] == "compressed" else "bgr"
    return words[0], "rgb" if order.startswith("rgb") else "bgr"


def decode_compressed(format: str, data) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (``format``, ``data``) as ``H x W x 3`` uint8 RGB.

    JPEG and PNG are decoded with OpenCV; the colour order comes from the format string
    (``<encoding>; <codec> compressed <order>``). Grey images are replicated to three channels,
    alpha is dropped; 16-bit PNGs (depth images) and anything that does not decode raise
    ``ValueError`` naming the problem.
    """
    codec, order = _parse_format(format)
    buffer = np.frombuffer(data, dtype=np.uint8)
    image = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED) if buffer.size else None
    if image is None:
        raise ValueError(f"{buffer.size} bytes of {format!r} data do not decode as an image")
    if image.dtype != np.uint8:
        raise ValueError(f"{format!r} image is {image.dtype}; only 8-bit images are supported")
    if image.ndim == 2 or image.shape[2] == 1:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    conversion = _COMPRESSED_TO_RGB.get((image.shape[2], order), -1)
    if conversion == -1:
        raise ValueError(f"{format!r} image has {image.shape[2]} channels; supported: 1, 3 or 4")
    return image if conversion is None else cv2.cvtColor(image, conversion)


def encode_compressed(rgb: np.ndarray, codec: str = "jpeg", jpeg_quality: int = 90) -> tuple[str, bytes]:
    """An ``H x W x 3`` uint8 RGB image as image_transport's compressed transport sends it:
    (``format``, ``data``), e.g. ``("rgb8; jpeg compressed bgr8", b"...")``."""
    if codec not in ("jpeg", "png"):
        raise ValueError(f"codec must be 'jpeg' or 'png', got {codec!r}")
    if not 1 <= int(jpeg_quality) <= 100:
        raise ValueError(f"jpeg_quality must be within 1..100, got {jpeg_quality!r}")
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an H x W x 3 uint8 image, got shape {rgb.shape} {rgb.dtype}")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if codec == "jpeg" else []
    ok, data = cv2.imencode(COMPRESSED_CODECS[codec], cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {rgb.shape} image as {codec}")
    return f"rgb8; {codec} compressed bgr8", data.tobytes()


def _target_hw(size: ImageSize) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)):
        height = width = int(size)
    else:
        height, width = (int(v) for v in size)
    if height <= 0 or width <= 0:
        raise ValueError(f"target image size must be positive, got {size!r}")
    return height, width


def fit_to(rgb: np.ndarray, size: ImageSize) -> np.ndarray:
    """Turns an RGB image of any resolution into the policy's ``size`` (an int for a square,
    or ``(height, width)``), returned as a C-contiguous ``H x W x 3`` uint8 array.

    The image is first center-cropped to the target aspect ratio (the largest centred
    window, so nothing is stretched: a 640x480 camera loses 80 columns at each side for an
    84x84 policy), then resized with ``cv2.INTER_AREA``, which averages the source pixels
    and so does not alias when shrinking, much as a lower-resolution camera would see the
    scene (an image smaller than the target is enlarged with ``cv2.INTER_LINEAR`` instead).
    An image that already has the target size is returned unchanged.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"fit_to expects an H x W x 3 uint8 image, got shape {rgb.shape} {rgb.dtype}")
    height, width = _target_hw(size)
    src_h, src_w = rgb.shape[:2]
    if (src_h, src_w) == (height, width):
        return np.ascontiguousarray(rgb)
    # Largest window of the target aspect ratio: compare src_w/src_h with width/height.
    if src_w * height > width * src_h:
        crop_h, crop_w = src_h, max(1, round(src_h * width / height))
    else:
        crop_h, crop_w = max(1, round(src_w * height / width)), src_w
    top, left = (src_h - crop_h) // 2, (src_w - crop_w) // 2
    window = rgb[top: top + crop_h, left: left + crop_w]
    if (crop_h, crop_w) == (height, width):
        return np.ascontiguousarray(window)
    interpolation = cv2.INTER_AREA if crop_h >= height and crop_w >= width else cv2.INTER_LINEAR
    return cv2.resize(window, (width, height), interpolation=interpolation)
