"""The learner node (``ros2 run vibr_learner train``): VIBR-SAC trained from simulator nodes over ROS.

Thin by design: ``vibr_learner.training.ros_environment.RosEnvironment`` makes each simulator node look like
a ``vibr_sim.world.World`` and ``vibr_learner.training.loop.Trainer`` steps them all at once, exactly as
it steps Worlds in-process. With no ``attach`` namespaces the node starts ``sims`` simulator nodes
of its own (``vibr_learner.training.own_simulators``), on a DDS domain of its own. What a simulator is
(task, action bounds, action repeat, control period) comes from its reset response.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
from typing import Any, Callable, Collection, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from vibr_interface import canonical_task
from vibr_interface.dds import isolate_dds
from vibr_interface.ros import BackgroundSpin
from vibr_learner.training.config import (FIELD_NAMES, MOVED, TrainConfig, build_parser, from_mapping, load_yaml,
                                          moved_error)
from vibr_learner.training.presets import PRESET_FIELDS, preset_values
from vibr_learner.training.own_simulators import OwnSimulator, start_errors, start_simulators, stop_simulators
from vibr_learner.training.ros_environment import START_TIMEOUT_S, RosEnvironment
import vibr_params

# Fields a resumed run may change; the others define the run and come from its config.yaml.
RESUMABLE = frozenset({"dataset", "salvage", "threads", "steps", "time_limit_s", "eval_every", "eval_episodes",
                       "eval_domains", "final_eval_domains",
                       "checkpoint_every", "device", "attach", "sims", "step_timeout_s", "max_failures",
                       "sim_patience_s", "sim_restarts", "progress", "resume", "quality", "agent.critic_grad_clip"})


# --- parameters ---------------------------------------------------------------------------
def configure(node: Node, explicit: dict[str, Any], cuda_available: bool, load_run_config) -> TrainConfig:
    """Flags/YAML (``explicit``) and ROS parameters onto the defaults, or onto a resumed run's config."""
    # rclpy ignores a parameter nobody declares: an old flat name (-p lr:=..., an old params file) would be lost.
    moved = sorted(set(getattr(node, "_parameter_overrides", {})) & set(MOVED))
    if moved:
        raise moved_error(moved, "ROS parameters")
    resume = explicit.get("resume", "")
    base = load_run_config(resume) if resume else TrainConfig()
    config = from_mapping(explicit, base)
    # The preset's budget depends on the task (presets.cpu_task_budget): both first, then the rest
    # declared with the budget resolved as their defaults.
    first = ["preset", "task"]
    config = vibr_params.declare(node, config, only=first).resolve(cuda_available)
    config = vibr_params.declare(node, config, only=[name for name in FIELD_NAMES if name not in first],
                                 int_as_float=True)
    config = dataclasses.replace(config, task=canonical_task(config.task))  # a plug-in file found from anywhere
    config.validate()
    if resume:
        changed = [n for n in FIELD_NAMES
                   if n not in RESUMABLE and vibr_params.value(config, n) != vibr_params.value(base, n)]
        if changed:
            raise ValueError(f"cannot change {', '.join(changed)} when resuming {resume} "
                             f"(only {', '.join(sorted(RESUMABLE))} may change)")
    return config


def split_argv(argv: Sequence[str]) -> tuple[dict[str, Any], list[str]]:
    """(flags and --config values, the full argv for rclpy)."""
    full = ["train", *argv]
    plain = remove_ros_args(args=full)[1:]
    args = vars(build_parser().parse_args(plain))
    config_file = args.pop("config", None)
    explicit = load_yaml(config_file) if config_file else {}
    explicit.update(args)
    return explicit, full


# --- simulators ---------------------------------------------------------------------------
def connect(envs: Sequence[RosEnvironment], config: TrainConfig, alive: Callable[[], bool]) -> None:
    """Waits for every simulator and resets each once: its response tells what the simulator is."""
    for env in envs:
        env.wait_ready(START_TIMEOUT_S, alive)
    for env in envs:
        env.reset(domains=list(config.observers), split=config.split)


def with_simulators_task(config: TrainConfig, envs: Sequence[RosEnvironment], explicit: dict[str, Any],
                         ros_given: Collection[str] = ()) -> TrainConfig:
    """The config with the attached simulators' task (and the preset's budget for it); a task given
    or resumed that differs is an error. ``ros_given``: the parameters ROS was given."""
    tasks = sorted({canonical_task(env.task) for env in envs})
    if len(tasks) > 1:
        raise ValueError("the simulators run different tasks: " + ", ".join(f"{e.name} {e.task}" for e in envs))
    chosen = "task" in explicit or config.task != TrainConfig().task or config.resume
    if tasks[0] != config.task and chosen:
        raise ValueError(f"the simulators run {tasks[0]}, the run is configured for {config.task}")
    if tasks[0] == config.task:
        return config
    # The preset's budget of the simulators' task, where it differs and was not given.
    old, new = preset_values(config.preset, config.task), preset_values(config.preset, tasks[0])
    budget = {name: new[name] for name in PRESET_FIELDS if name in new and new[name] != old.get(name)
              and name not in explicit and name not in ros_given}
    return vibr_params.replace(dataclasses.replace(config, task=tasks[0]), budget)


# --- main ---------------------------------------------------------------------------------
def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    try:
        explicit, full_argv = split_argv(argv)
    except ValueError as err:
        print(f"train: {err}", file=sys.stderr)
        return 2
    own_simulators = not explicit.get("attach")
    domain = isolate_dds() if own_simulators else os.environ.get("ROS_DOMAIN_ID", "0")

    import torch  # after --help and bad flags, which should not wait for torch

    from vibr_learner.training.run_dir import RunDir
    from vibr_learner.training.loop import StepTimeout, Trainer, TrainingError, budget_text

    rclpy.init(args=full_argv, signal_handler_options=SignalHandlerOptions.NO)
    node = Node("learner")
    log = node.get_logger()
    try:
        config = configure(node, explicit, torch.cuda.is_available(), lambda d: RunDir(d).load_config())
    except (ValueError, FileNotFoundError) as err:
        print(f"train: {err}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 2

    executor = SingleThreadedExecutor()  # callbacks only feed the synchronizers; the loop waits on Conditions
    sims: list[OwnSimulator] = []
    envs: list[RosEnvironment] = []
    run: RunDir | None = None
    spin: BackgroundSpin | None = None
    code = 0
    try:
        if own_simulators:
            run = RunDir(config.resume or config.run_dir or RunDir.default_path(config))
            run.hold()
            sims = start_simulators(config, run.path, log=lambda m: _log(log, m))
            namespaces = [sim.namespace for sim in sims]
            for sim in sims:
                log.info(f"started own simulator (pid {sim.proc.pid}, namespace /{sim.namespace}, "
                         f"ROS_DOMAIN_ID={domain}, log in {run.path})")
            # One line to copy, for record, a policy node or Foxglove beside the run.
            log.info(f"to join: export ROS_DOMAIN_ID={domain} ROS_AUTOMATIC_DISCOVERY_RANGE="
                     f"{os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')}; namespace "
                     + " ".join(f"/{ns}" for ns in namespaces)
                     + f" (e.g. ros_ws/run vibr_learner record --ros-args -r __ns:=/{namespaces[0]} "
                       f"-p cameras:={len(config.observers)})")
        else:
            namespaces = ["" if ns == "/" else ns for ns in config.attach]
        # Every subscription, publisher and client exists before the executor spins: rclpy does not
        # like entities made from one thread while another waits on them.
        # An own simulator's exit is seen within ALIVE_POLL_S, and the next try to take it back starts it again.
        envs = [RosEnvironment(node, ns, len(config.observers), config.image_size, config.step_timeout_s,
                               StepTimeout, process=sims[k] if sims else None)
                for k, ns in enumerate(namespaces)]
        executor.add_node(node)
        spin = BackgroundSpin(executor, name="ros-executor")
        try:
            connect(envs, config, alive=lambda: all(sim.alive() for sim in sims))
        except RuntimeError as err:
            said = start_errors(sims)
            raise RuntimeError("; ".join([str(err), *said])) from err
        if not own_simulators:
            config = with_simulators_task(config, envs, explicit, getattr(node, "_parameter_overrides", {}))
            run = RunDir(config.resume or config.run_dir or RunDir.default_path(config))
            run.hold()
        run.save_config(dataclasses.replace(config, resume=""))
        trainer = Trainer(config, envs, run, log=lambda m: _log(log, m))
        if config.resume:
            trainer.restore()
        elif config.dataset:
            trainer.load_dataset(config.dataset)
        log.info(f"training {config.agent.algo} on {config.task} from {len(envs)} simulator(s) "
                 f"[{', '.join(env.name for env in envs)}], K={len(config.observers)}: "
                 f"{budget_text(config, envs[0].action_repeat)}; run dir {run.path}")

        def stop(*_: Any) -> None:
            trainer.request_stop()
            for env in envs:
                env.interrupt()

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, stop)
        summary = trainer.train()
        evals = ", ".join(f"{d} {v:.1f}" for d, v in summary["eval"].items()) or "none"
        if summary["random_return"] is not None:
            evals += f" (random policy {summary['random_return']:.1f})"
        ending = ("stopped" if summary["stopped"] else "no simulator left" if summary["no_simulator_left"]
                  else f"done at the time limit ({config.time_limit_s / 60:.0f} min)" if summary["time_limited"]
                  else "done")
        lost = [f"{e['name']} at step {e['lost_at_step']}" for e in summary["environments"]
                if e["lost_at_step"] is not None]
        regained = sum(loss["regained_at_step"] is not None for e in summary["environments"] for loss in e["losses"])
        restarts = sum(e["restarts"] for e in summary["environments"])
        print(f"train: {ending}: {summary['steps']} steps "
              f"({summary['frames']} frames), {summary['updates']} updates in {summary['wall_s'] / 60:.1f} min "
              f"({summary['steps_per_s']:.1f} steps/s, {summary['updates_per_s']:.2f} updates/s), "
              f"{'last' if summary['stopped'] or summary['no_simulator_left'] else 'final'} eval return {evals}, "
              f"{summary['failed_episodes']} failed episodes"
              + (f", simulators lost: {', '.join(lost)}" if lost else "")
              + (f", {regained} taken back after a loss" if regained else "")
              + (f", {restarts} own simulator restart(s)" if restarts else "") + f"; results in {run.path}"
              + (f"; continue it with: train --resume {run.path}" if summary["no_simulator_left"] else ""),
              flush=True)
        if summary["no_simulator_left"]:
            code = 1  # its steps are not done: a script must not take it for a finished run
    except (TrainingError, RuntimeError, ValueError) as err:
        print(f"train: error: {err}", file=sys.stderr, flush=True)
        code = 1
    except ExternalShutdownException:
        code = 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if run is not None:
            run.close()
        stop_simulators(sims)
        if spin is not None:  # the spin must have returned before the node and context go
            spin.stop()
        for env in envs:
            env.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


def _log(logger, message: str) -> None:
    if message.startswith("warning:"):
        logger.warning(message[len("warning:"):].strip())
    else:
        logger.info(message)


if __name__ == "__main__":
    sys.exit(main())
