"""The six Distracting Control Suite tasks: which dm_control task, the paper's action repeat,
and the per-domain constants DCS uses (floor alpha, whether the camera stays above the floor)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskSpec:
    """One DCS task as the simulator runs it."""

    name: str                 # e.g. "cartpole_swingup"
    domain: str               # dm_control domain, e.g. "cartpole"
    task: str                 # dm_control task, e.g. "swingup"
    action_repeat: int        # physics control steps per agent step (paper, appendix F)
    floor_alpha: float        # DCS ground-plane alpha over the background video
    camera_upper_half: bool   # DCS keeps the moving camera above the floor (all but reacher)


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec("cartpole_swingup", "cartpole", "swingup", 8, 0.3, True),
        TaskSpec("walker_walk", "walker", "walk", 2, 1.0, True),
        TaskSpec("cheetah_run", "cheetah", "run", 4, 1.0, True),
        TaskSpec("finger_spin", "finger", "spin", 2, 0.3, True),
        TaskSpec("reacher_easy", "reacher", "easy", 4, 0.0, False),
        TaskSpec("ball_in_cup_catch", "ball_in_cup", "catch", 4, 0.3, True),
    )
}


def get_task(name: str) -> TaskSpec:
    """The task called ``name``; an unknown name raises ValueError listing the valid ones."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}") from None
