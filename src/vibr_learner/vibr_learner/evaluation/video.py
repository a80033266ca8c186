"""An episode as an animated GIF with its return on it: how a trained policy is first seen.

Each frame is the camera image the policy acted on, enlarged (nearest neighbour, so the pixels
the policy saw stay visible) under a caption bar with the domain, the step and the return so
far, as DrQ-v2's eval videos and the SB3 zoo's ``enjoy`` show them. Pillow writes it (a GIF
needs no codec), atomically; ``still`` writes one frame of it as a PNG.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

CAPTION_PX = 18


def captioned(frame: np.ndarray, text: str, scale: int) -> Image.Image:
    """``frame`` (H x W x 3 uint8) enlarged ``scale`` times under a caption bar reading ``text``."""
    image = Image.fromarray(np.asarray(frame, dtype=np.uint8)).resize(
        (frame.shape[1] * scale, frame.shape[0] * scale), Image.NEAREST)
    canvas = Image.new("RGB", (image.width, image.height + CAPTION_PX), (20, 20, 20))
    canvas.paste(image, (0, CAPTION_PX))
    ImageDraw.Draw(canvas).text((4, 3), text, fill=(240, 240, 240))
    return canvas


def write_episode_gif(path: Path, frames: Sequence[np.ndarray], rewards: Sequence[float], label: str,
                      fps: float, scale: int = 4) -> Path:
    """The episode ``frames`` (the first before any reward, then one per step with its
    ``rewards``) as an animated GIF at ``fps``, captioned ``label``, step and return so far."""
    if len(frames) != len(rewards) + 1:
        raise ValueError(f"an episode of {len(rewards)} steps has {len(rewards) + 1} frames, got {len(frames)}")
    totals = np.concatenate([[0.0], np.cumsum(rewards)])
    images = [captioned(f, f"{label}  step {i}  return {totals[i]:.1f}", scale) for i, f in enumerate(frames)]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    os.replace(tmp, path)
    return path


class EpisodeFilm:
    """Collects an episode's camera-0 frames and rewards as ``run_episode``'s ``on_step`` hook."""

    def __init__(self) -> None:
        self.frames: list[np.ndarray] = []
        self.rewards: list[float] = []

    def __call__(self, step, action) -> None:
        self.frames.append(step.images[0])
        if action is not None:  # the first frame comes before any action
            self.rewards.append(float(step.reward))

    def write(self, path: Path, label: str, fps: float) -> Path:
        return write_episode_gif(path, self.frames, self.rewards, label, fps)


def still(gif: Path, out: Path, index: int = -1) -> Path:
    """Frame ``index`` of ``gif`` as a PNG (the last by default: the episode's return)."""
    with Image.open(gif) as image:
        count = getattr(image, "n_frames", 1)
        image.seek(index % count)
        image.convert("RGB").save(out, format="PNG")
    return out
