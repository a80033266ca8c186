"""Recorded episodes into a ``MultiViewReplay``, as dm_env time steps."""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np

from vibr_learner.observations.images import fit_to
from vibr_learner.observations.sync import SyncedStep

from .assembly import Episode


def fill_replay(episodes: Iterable[Episode], replay: Any, action_low: np.ndarray | None = None,
                action_high: np.ndarray | None = None, frame_size: int | tuple[int, int] | None = None) -> int:
    """Adds the episodes' steps to a ``MultiViewReplay``; returns the transitions added.

    Each step goes in as dm_env gives it: its views, the action that led to it (the recorded
    answer to the previous step), its reward and discount. A step whose previous step or
    action is missing starts a new segment (added as ``first``), so no transition joins steps
    that were not consecutive. Actions are scaled from task units to [-1, 1] when the bounds
    are given; images are fitted to ``frame_size`` (default: the replay's frame shape).
    """
    if frame_size is None and getattr(replay, "frame_shape", None) is not None:
        frame_size = tuple(replay.frame_shape[:2])
    low = None if action_low is None else np.asarray(action_low, dtype=np.float64)
    high = None if action_high is None else np.asarray(action_high, dtype=np.float64)
    added = 0
    for episode in episodes:
        action_dim = getattr(replay, "action_dim", None) or (
            len(next(iter(episode.actions.values()))) if episode.actions else 1)
        previous: SyncedStep | None = None
        for step in episode.steps:
            views = np.stack([img if frame_size is None else fit_to(img, frame_size) for img in step.images])
            action = episode.actions.get(step.step_index - 1)
            joined = (previous is not None and not step.first and action is not None
                      and previous.step_index == step.step_index - 1)
            if joined:
                if low is not None and high is not None:
                    action = 2.0 * (action - low) / (high - low) - 1.0
                replay.add(views, action.astype(np.float32), float(step.reward), float(step.discount), False)
                added += 1
            else:
                replay.add(views, np.zeros(action_dim, np.float32), 0.0, 1.0, True)
            previous = step
            if step.last:
                previous = None
    return added
