"""One episode on any environment with the World shape (in-process ``World`` or the ROS-backed
environment of the learner node), so evaluation, the evaluate command and benchmarks step
episodes the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from vibr_learner.observations.frames import FrameStack


class Environment(Protocol):
    """What the rollout needs of an environment (``vibr_sim.world.World`` has it)."""

    def reset(self, **kwargs: Any) -> Any: ...

    def step(self, action: np.ndarray) -> Any: ...


# act(stacks [V, 3*frame_stack, H, W] uint8) -> action in task units.
Policy = Callable[[np.ndarray], np.ndarray]
# on_step(world_step, action or None on the first step) -> True to end the episode early.
StepHook = Callable[[Any, "np.ndarray | None"], "bool | None"]


@dataclass(frozen=True)
class EpisodeResult:
    """Undiscounted return and number of agent steps (actions) of one episode."""

    return_: float
    length: int
    completed: bool = True  # False when on_step ended the episode before its last step


def select_views(images: Sequence[np.ndarray], views: Sequence[int] | None) -> np.ndarray:
    """``[V, H, W, 3] uint8`` of the chosen views (all views when ``views`` is None)."""
    chosen = images if views is None else [images[v] for v in views]
    return np.stack(chosen)


def run_episode(env: Environment, act: Policy, frame_stack: int, views: Sequence[int] | None = None,
                reset_kwargs: Mapping[str, Any] | None = None, on_step: StepHook | None = None) -> EpisodeResult:
    """Resets ``env`` and steps it with ``act`` until the episode's last step.

    ``act`` sees the frame stacks of ``views`` only (all views by default; ``[0]`` for a
    single-view policy). ``on_step`` sees every ``WorldStep`` (all views) with the action that
    led to it; it may end the episode early.
    """
    stack = FrameStack(frame_stack)
    step = env.reset(**dict(reset_kwargs or {}))
    stacks = stack.reset(select_views(step.images, views))
    if on_step is not None and on_step(step, None):
        return EpisodeResult(0.0, 0, completed=False)
    total, length = 0.0, 0
    while not step.last:
        action = np.asarray(act(stacks), dtype=np.float64)
        step = env.step(action)
        total += float(step.reward)
        length += 1
        if on_step is not None and on_step(step, action):
            return EpisodeResult(total, length, completed=bool(step.last))
        if not step.last:
            stacks = stack.push(select_views(step.images, views))
    return EpisodeResult(total, length)
