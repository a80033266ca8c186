"""The background video where the Distracting Control Suite puts it: on the skybox.

DCS (``background.py``, ``_reset_background``) sets the skybox texture's height to 800, its
width ("the height of the skybox is set to 4800 by default, which does not work with new
textures"), resizes every frame to 800 x 800 and writes it there, uploading it every frame.
MuJoCo uploads a cube texture whose height equals its width as one square face repeated on all
six faces of the cube, so every face shows the whole frame, squashed square. MuJoCo draws the
skybox around the camera with cube-map coordinates (s, t, r) = (x, z, -y) of the world
direction of each pixel's ray. The background therefore moves in the image when the camera
turns, and stays put when only the video is held.

``sample`` reproduces that lookup along each background pixel's view ray (no texture upload,
which costs milliseconds per view on a CPU renderer) in the frame kept square at the size
whose texels match the view's pixels (``face_size``: what the GPU's mipmaps of the 800 x 800
face give at that density); ``texture`` builds DCS's texture from a frame, so the two can be
compared by rendering the real skybox.
"""

from __future__ import annotations

import cv2
import numpy as np

# The side of DCS's skybox face: the texture's width in dm_control's models, and the height
# DCS sets, so that MuJoCo repeats the one square face on all six faces.
DCS_FACE = 800


def face_size(image_height: int, fovy_deg: float) -> int:
    """Texels across a cube face that match the view's pixels at its centre (a face spans 90
    degrees: twice the focal length in pixels); the side of the square frame the sampler needs."""
    focal = image_height / (2.0 * np.tan(np.radians(fovy_deg) / 2.0))
    return max(1, int(round(2.0 * focal)))


def _cube_faces(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OpenGL cube-map face index and in-face coordinates (s, t) in [0, 1] of world directions
    ``[..., 3]`` float32 under MuJoCo's skybox mapping (s, t, r) = (x, z, -y)."""
    r0, r1, r2 = directions[..., 0], directions[..., 2], -directions[..., 1]
    a0, a1, a2 = np.abs(r0), np.abs(r1), np.abs(r2)
    # The major axis, the first of the largest |r_i| on ties (as argmax).
    on0 = (a0 >= a1) & (a0 >= a2)
    on1 = ~on0 & (a1 >= a2)
    major = np.where(on0, r0, np.where(on1, r1, r2))
    face = np.where(on0, 0, np.where(on1, 2, 4)).astype(np.int8)
    face += major < 0
    # (sc, tc) per face from the OpenGL specification's cube-map table: sc is r2 on the X
    # faces and r0 on the others, tc is r2 on the Y faces and r1 on the others; signs by face.
    sc = np.where(on0, r2, r0) * _SC_SIGN[face]
    tc = np.where(on1, r2, r1) * _TC_SIGN[face]
    magnitude = np.abs(major)
    return face, 0.5 * (sc / magnitude + 1.0), 0.5 * (tc / magnitude + 1.0)


# Signs of sc and tc by face: +X, -X, +Y, -Y, +Z, -Z.
_SC_SIGN = np.array([-1.0, 1.0, 1.0, 1.0, 1.0, -1.0], np.float32)
_TC_SIGN = np.array([-1.0, -1.0, 1.0, -1.0, -1.0, -1.0], np.float32)


def frame_coordinates(directions: np.ndarray, frame_height: int, frame_width: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Where in a frame (pixel-centre coordinates, for cv2.remap) each direction of
    ``directions [H, W, 3]`` looks on DCS's skybox: the in-face coordinates of whichever face
    it meets, on the whole frame (every face shows it), clamped at the edges as the cube map
    clamps."""
    _, s, t = _cube_faces(directions)
    x = np.clip(s * np.float32(frame_width) - np.float32(0.5), 0.0, frame_width - 1.0)
    y = np.clip(t * np.float32(frame_height) - np.float32(0.5), 0.0, frame_height - 1.0)
    return x.astype(np.float32, copy=False), y.astype(np.float32, copy=False)


def sample(frame: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The skybox showing ``frame``, seen along ``directions [H, W, 3]``: ``H x W x 3 uint8``."""
    map_x, map_y = frame_coordinates(directions, frame.shape[0], frame.shape[1])
    return cv2.remap(frame, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def texture(frame: np.ndarray, size: int = DCS_FACE) -> np.ndarray:
    """DCS's skybox texture for ``frame``, flat: resized to ``size x size`` bilinearly in
    floating point (``tf.image.resize``, no antialiasing) and cast to uint8 by truncation
    (``tf.cast``), as ``size_and_flatten`` does."""
    square = cv2.resize(frame.astype(np.float32), (size, size), interpolation=cv2.INTER_LINEAR)
    return square.astype(np.uint8).reshape(-1)
