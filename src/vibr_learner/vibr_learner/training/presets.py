"""The presets of ``train``: a budget (steps, batch, evaluations, ...) and, for the CPU, a scale.

Plain data without torch, so that the grid runner and the docs read them cheaply.
"""

from __future__ import annotations

from typing import Any

from vibr_interface import DCS_ACTION_REPEATS

PRESET_FIELDS = ("steps", "initial_steps", "updates_per_step", "batch_size", "replay_capacity",
                 "eval_every", "eval_episodes", "checkpoint_every", "time_limit_s")

# The CPU scale: what a 2-core CPU trains in well under an hour, K = 2 (docs/results.md, "A CPU
# scale", has the pilot that chose it and each departure from the paper with its measured reason).
# Beyond the budget it sets the image size, the conv filters, the learning rate, the target's EMA
# rate and the n-step return; a parameter given explicitly (flag, YAML, ROS) always wins.
CPU_SCALE: dict[str, Any] = {"image_size": 64, "agent.num_filters": 16, "agent.lr": 1e-3, "agent.tau": 0.01,
                             "n_step": 3}
# cpu: 100k frames of the task (DrQ's budget, and the task pilot's), at that scale; its budget per
# DCS task is cpu_task_budget's (below), the table's for any other task.
# smoke: the same scale, a budget of minutes that runs the whole pipeline and learns nothing.
# paper: appendix F (25k random steps, then 500k updates at one update per step, batch 128,
# 100k replay, evaluation every 50k steps); the scale is the defaults, the paper's.
# The presets of the CPU scale: on a CPU with native bf16 (AVX512-BF16, AMX) they also take
# agent.precision bf16 unless it is given (TrainConfig.resolve; the fp32/bf16 runs in docs/results.md).
CPU_PRESETS = ("cpu", "smoke")
PRESETS: dict[str, dict[str, Any]] = {
    "cpu": {"steps": 12_500, "initial_steps": 1000, "updates_per_step": 1.0, "batch_size": 64,
            "replay_capacity": 100_000, "eval_every": 2500, "eval_episodes": 5, "checkpoint_every": 1250,
            "time_limit_s": 0.0, **CPU_SCALE},
    "smoke": {"steps": 1000, "initial_steps": 500, "updates_per_step": 0.25, "batch_size": 32,
              "replay_capacity": 10_000, "eval_every": 0, "eval_episodes": 1, "checkpoint_every": 500,
              "time_limit_s": 300.0, **CPU_SCALE},
    "paper": {"steps": 525_000, "initial_steps": 25_000, "updates_per_step": 1.0, "batch_size": 128,
              "replay_capacity": 100_000, "eval_every": 50_000, "eval_episodes": 10,
              "checkpoint_every": 10_000, "time_limit_s": 0.0},
}

# train's default task: the task pilot's task on which vibr learned most within 45 minutes of a
# quiet 2-core run (docs/results.md, "Which task learns on a CPU").
DEFAULT_TASK = "finger_spin"
CPU_FRAMES = 100_000
# The default task trains for at most 40 minutes (then ends as if its steps were done: the final
# evaluation, checkpoint and export), so that train ends within 45 minutes on any 2-core CPU; a
# quiet Zen 5 with native bf16 got 47k of its 100k frames by then (docs/results.md, "The default train").
CPU_TASK_TIME_LIMIT_S = {DEFAULT_TASK: 40 * 60.0}


def cpu_task_budget(task: str) -> dict[str, Any]:
    """The cpu preset's budget for a DCS task, in agent steps of its action repeat (cartpole's 100k
    frames are 12 500 steps): evaluations every 20k frames, checkpoints every 10k. Another task
    (a suite or plug-in task) keeps PRESETS["cpu"]."""
    if task not in DCS_ACTION_REPEATS:
        return {}
    repeat = DCS_ACTION_REPEATS[task]
    return {"steps": CPU_FRAMES // repeat, "eval_every": 20_000 // repeat,
            "checkpoint_every": 10_000 // repeat, "time_limit_s": CPU_TASK_TIME_LIMIT_S.get(task, 0.0)}


def preset_values(preset: str, task: str) -> dict[str, Any]:
    """What ``preset`` sets for a run of ``task``."""
    return {**PRESETS[preset], **(cpu_task_budget(task) if preset == "cpu" else {})}
