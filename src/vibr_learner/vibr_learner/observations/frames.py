"""Frame stacking for acting: the last `num_frames` images of each view, channels first.

At the start of an episode the stack repeats the first frame, as dm_env's frame stacking
does -- and as `MultiViewReplay` rebuilds its stacks, so the agent sees the same thing
when acting and when learning.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class FrameStack:
    """reset(views) / push(views) with views [V, H, W, 3] uint8 -> stacks [V, 3*num_frames, H, W]."""

    def __init__(self, num_frames: int) -> None:
        if num_frames < 1:
            raise ValueError(f"num_frames must be >= 1, not {num_frames}")
        self.num_frames = num_frames
        self._frames: deque[np.ndarray] = deque(maxlen=num_frames)

    @staticmethod
    def _channels_first(views: np.ndarray) -> np.ndarray:
        views = np.asarray(views)
        if views.dtype != np.uint8 or views.ndim != 4 or views.shape[-1] != 3:
            raise ValueError(f"views must be [V, H, W, 3] uint8, got {views.shape} {views.dtype}")
        return views.transpose(0, 3, 1, 2)

    def reset(self, views: np.ndarray) -> np.ndarray:
        """Starts an episode: every slot of the stack holds the first frame."""
        frame = self._channels_first(views)
        self._frames.clear()
        self._frames.extend([frame] * self.num_frames)
        return self._stack()

    def push(self, views: np.ndarray) -> np.ndarray:
        """Adds the newest frame, dropping the oldest."""
        if not self._frames:
            raise RuntimeError("FrameStack.push before reset")
        frame = self._channels_first(views)
        if frame.shape != self._frames[-1].shape:
            raise ValueError(f"views changed shape from {self._frames[-1].shape} to {frame.shape} (channels first)")
        self._frames.append(frame)
        return self._stack()

    def _stack(self) -> np.ndarray:
        return np.concatenate(list(self._frames), axis=1)  # oldest first
