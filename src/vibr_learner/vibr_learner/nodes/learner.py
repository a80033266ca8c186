"""The learner node (``ros2 run vibr_learner train``): VIBR-SAC trained from simulator nodes over ROS.

Thin by design: :class:`RosEnvironment` makes one simulator node (its ``camera_<k>/image_raw``,
``joint_states``, ``step_info``, ``action`` and ``reset`` under a namespace) look like a
``vibr_sim.world.World``, and ``vibr_learner.training.Trainer`` does the rest, exactly as it does
in-process. With no ``attach`` namespaces the node starts its own ``sim`` node as a child process,
on a DDS domain of its own.
"""

from __future__ import annotations

import dataclasses
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import Image, JointState
from vibr_msgs.msg import ActionCommand, StepInfo
from vibr_msgs.srv import ResetEpisode

from vibr_learner.config import FIELD_NAMES, PRESET_FIELDS, TrainConfig, build_parser, field_kind, from_mapping
from vibr_learner.config import load_yaml
from vibr_learner.images import decode_image, fit_to
from vibr_learner.sync import StepSynchronizer, SyncedStep

# Fields a resumed run may change; the others define the run and come from its config.yaml.
RESUMABLE = frozenset({"dataset", "salvage", "threads", "steps", "eval_every", "eval_episodes", "eval_domains", "checkpoint_every", "device",
                       "attach", "step_timeout_s", "max_failures", "progress", "resume", "quality",
                       "critic_grad_clip"})
SIM_START_TIMEOUT_S = 120.0  # the simulator imports dm_control and sets up EGL before it serves
READY_STEPS = 16  # completed steps the environment keeps; in lockstep only one is ever in flight
# A step not complete this long after the learner starts waiting for it lost a best-effort
# image (the simulator answers in milliseconds): the action goes out again, and the simulator
# publishes the step again.
RESEND_AFTER_S = 0.5


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def to_stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def topic(namespace: str, name: str) -> str:
    """``name`` under ``namespace`` ("" or "/" for none)."""
    namespace = namespace.strip("/")
    return f"/{namespace}/{name}" if namespace else f"/{name}"


class RosEnvironment:
    """One lockstep simulator node as an environment with the World shape.

    ``reset`` calls the ``reset`` service and waits for the episode's first step; ``step_async``
    publishes an ActionCommand that answers the last step (its stamp, episode and step index)
    and ``step_wait`` waits, on a condition set by the subscription callbacks, for the next synced step.
    A step still incomplete after RESEND_AFTER_S has its action published again (the simulator
    then re-publishes the step); one that does not arrive within ``timeout_s`` raises
    ``StepTimeout``, with the drops counted by the synchronizer (which part was missing), so the
    trainer can warn, reset and go on.
    """

    def __init__(self, node: Node, namespace: str, num_views: int, image_size: int, task: str,
                 timeout_s: float, timeout_error: type[Exception]) -> None:
        self.namespace = namespace
        self.num_views = num_views
        self.image_size = image_size
        self.task = task
        self.timeout_s = timeout_s
        self._timeout_error = timeout_error
        self.action_low, self.action_high, self._control_timestep_s = task_constants(task)
        self.action_dim = len(self.action_low)
        self.action_repeat = 1
        self.observer_names: list[str] = []
        self.sync = StepSynchronizer(num_views, timeout_s=timeout_s, max_pending=32)
        self._cond = threading.Condition()
        self._ready: deque[SyncedStep] = deque(maxlen=READY_STEPS)
        self._current: SyncedStep | None = None
        self._action: ActionCommand | None = None  # the last one sent; None after a reset
        self.resent_actions = 0
        self._interrupted = False
        self._node = node
        state_qos = QoSProfile(depth=10)  # reliable, as the simulator publishes joint_states and step_info
        self._subs = [node.create_subscription(Image, topic(namespace, f"camera_{k}/image_raw"),
                                               lambda msg, k=k: self._on_image(k, msg), qos_profile_sensor_data)
                      for k in range(num_views)]
        self._subs.append(node.create_subscription(JointState, topic(namespace, "joint_states"),
                                                   self._on_joint_state, state_qos))
        self._subs.append(node.create_subscription(StepInfo, topic(namespace, "step_info"),
                                                   self._on_step_info, state_qos))
        self._action_pub = node.create_publisher(ActionCommand, topic(namespace, "action"), 10)
        self._reset_client = node.create_client(ResetEpisode, topic(namespace, "reset"))

    # --- subscription callbacks (executor thread) ----------------------------------------
    def _deliver(self, step: SyncedStep | None) -> None:
        if step is not None:
            with self._cond:
                self._ready.append(step)
                self._cond.notify_all()

    def _on_image(self, view: int, msg: Image) -> None:
        rgb = decode_image(msg.encoding, msg.height, msg.width, msg.step, msg.data)
        if rgb.shape[0] != self.image_size or rgb.shape[1] != self.image_size:
            rgb = fit_to(rgb, self.image_size)
        with self._cond:
            step = self.sync.add_image(view, stamp_ns(msg.header.stamp), rgb)
        self._deliver(step)

    def _on_joint_state(self, msg: JointState) -> None:
        with self._cond:
            step = self.sync.add_joint_state(stamp_ns(msg.header.stamp), msg.name, msg.position, msg.velocity)
        self._deliver(step)

    def _on_step_info(self, msg: StepInfo) -> None:
        self.action_repeat = int(msg.action_repeat) or self.action_repeat
        with self._cond:
            step = self.sync.add_step_info(stamp_ns(msg.header.stamp), msg)
        self._deliver(step)

    # --- the World shape -----------------------------------------------------------------
    @property
    def control_period_s(self) -> float:
        """Simulated seconds per agent step (the action repeat comes with the step info)."""
        return self.action_repeat * self._control_timestep_s

    def wait_ready(self, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> None:
        """Waits until the reset service is up and every topic is matched both ways."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not alive():
                raise RuntimeError(f"the simulator for {topic(self.namespace, '')} exited while starting")
            if (self._reset_client.service_is_ready() and self._action_pub.get_subscription_count() > 0
                    and all(s.get_publisher_count() > 0 for s in self._subs)):
                time.sleep(0.2)  # the publishers' side of the match lands a moment later
                return
            time.sleep(0.05)
        missing = [s.topic_name for s in self._subs if s.get_publisher_count() == 0]
        if not self._reset_client.service_is_ready():
            missing.append(topic(self.namespace, "reset") + " (service)")
        if self._action_pub.get_subscription_count() == 0:
            missing.append(topic(self.namespace, "action") + " (no subscriber)")
        raise RuntimeError(f"no simulator found under {topic(self.namespace, '')} within {timeout_s:.0f} s; "
                           f"missing: {', '.join(missing)} (check the namespace and ROS_DOMAIN_ID)")

    def reset(self, seed: int | None = None, domains: Sequence[str] | None = None,
              split: str | None = None) -> SyncedStep:
        request = ResetEpisode.Request(seed=-1 if seed is None else int(seed), domains=list(domains or []),
                                       split=split or "")
        with self._cond:
            self._ready.clear()
        self._action = None
        future = self._reset_client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(self.timeout_s):
            self._reset_client.remove_pending_request(future)
            raise self._timeout_error(f"{topic(self.namespace, 'reset')}: no response within {self.timeout_s} s")
        response = future.result()
        if not response.success:
            raise ValueError(f"{topic(self.namespace, 'reset')} refused {request}: {response.message}")
        if len(response.observer_names) != self.num_views:
            raise ValueError(f"the simulator under {topic(self.namespace, '')} renders "
                             f"{len(response.observer_names)} views ({', '.join(response.observer_names)}), "
                             f"the learner is configured for {self.num_views}")
        self.observer_names = list(response.observer_names)
        self._current = self._wait_step(int(response.episode_index), 0)
        return self._current

    def step(self, action: np.ndarray) -> SyncedStep:
        self.step_async(action)
        return self.step_wait()

    def step_async(self, action: np.ndarray) -> None:
        """Publishes the action; the simulator steps while the caller goes on."""
        if self._current is None:
            raise RuntimeError("step() before reset()")
        last = self._current
        self._action = ActionCommand(
            header=_header(last.stamp_ns), episode_index=last.episode_index, step_index=last.step_index,
            data=[float(a) for a in np.asarray(action, dtype=np.float64).ravel()])
        self._action_pub.publish(self._action)

    def step_wait(self) -> SyncedStep:
        """The step that answers the action of ``step_async``."""
        last = self._current
        self._current = self._wait_step(last.episode_index, last.step_index + 1)
        return self._current

    def interrupt(self) -> None:
        """Makes a waiting ``step``/``reset`` give up now (a stop request must not wait for a timeout)."""
        with self._cond:
            self._interrupted = True
            self._cond.notify_all()

    def _wait_step(self, episode: int, step_index: int) -> SyncedStep:
        """The synced step (episode, step_index); steps of other episodes/indices are stale and skipped."""
        deadline = time.monotonic() + self.timeout_s
        resend_at = time.monotonic() + RESEND_AFTER_S
        with self._cond:
            while True:
                if self._interrupted:
                    raise self._timeout_error(f"{topic(self.namespace, '')}: interrupted")
                while self._ready:
                    step = self._ready.popleft()
                    if step.episode_index == episode and step.step_index == step_index:
                        return step
                now = time.monotonic()
                if now >= deadline:
                    break
                if self._action is None:  # the first step of an episode: nothing to send again
                    self._cond.wait(deadline - now)
                    continue
                if now >= resend_at:
                    self._action_pub.publish(self._action)
                    self.resent_actions += 1
                    resend_at = now + RESEND_AFTER_S
                self._cond.wait(min(deadline, resend_at) - now)
            dropped = self.sync.expire(time.monotonic_ns() + self.sync.timeout_ns + 1)
        stats = self.sync.stats
        missing = sorted({part for d in dropped for part in d.missing})
        raise self._timeout_error(
            f"{topic(self.namespace, '')}: step {step_index} of episode {episode} incomplete after "
            f"{self.timeout_s:.1f} s" + (f" (missing {', '.join(missing)})" if missing else " (nothing arrived)")
            + f"; dropped sets so far: {stats.dropped}, by missing part: {dict(stats.missing)}")

    def drop_stats(self) -> dict[str, Any]:
        """What the synchronizer completed and dropped (by missing part), for the summary."""
        with self._cond:
            return {"namespace": topic(self.namespace, ""), **self.sync.stats.as_dict(),
                    "resent_actions": self.resent_actions}

    def close(self) -> None:
        for sub in self._subs:
            self._node.destroy_subscription(sub)
        self._node.destroy_publisher(self._action_pub)
        self._node.destroy_client(self._reset_client)


def _header(ns: int):
    from std_msgs.msg import Header
    return Header(stamp=to_stamp(ns))


def task_constants(task: str) -> tuple[np.ndarray, np.ndarray, float]:
    """The task's action bounds and control timestep (s), read from its dm_control environment
    (no rendering)."""
    from dm_control import suite

    from vibr_sim.tasks import get_task

    spec = get_task(task)
    env = suite.load(spec.domain, spec.task)
    action_spec = env.action_spec()
    control_timestep = float(env.control_timestep())
    env.close()
    return (np.asarray(action_spec.minimum, dtype=np.float64).copy(),
            np.asarray(action_spec.maximum, dtype=np.float64).copy(), control_timestep)


# --- parameters ---------------------------------------------------------------------------
def declare(node: Node, name: str, value: Any, description: str) -> Any:
    """Declares one ROS parameter (its value from flags/YAML as the default) and returns its value."""
    kind = field_kind(name)
    descriptor = ParameterDescriptor(description=description, dynamic_typing=kind is float)
    if kind is list and not value:
        node.declare_parameter(name, Parameter.Type.STRING_ARRAY, descriptor)
    else:
        node.declare_parameter(name, list(value) if kind is list else value, descriptor)
    got = node.get_parameter_or(name, Parameter(name, value=None)).value
    return [] if got is None and kind is list else got


def configure(node: Node, explicit: dict[str, Any], cuda_available: bool, load_run_config) -> TrainConfig:
    """Flags/YAML (``explicit``) and ROS parameters onto the defaults, or onto a resumed run's config."""
    resume = explicit.get("resume", "")
    base = load_run_config(resume) if resume else TrainConfig()
    config = from_mapping(explicit, base)
    helps = {f.name: f.metadata["help"] for f in dataclasses.fields(TrainConfig)}
    preset = declare(node, "preset", config.preset, helps["preset"])
    config = dataclasses.replace(config, preset=preset).resolve(cuda_available)
    values = {name: declare(node, name, getattr(config, name), helps[name]) for name in FIELD_NAMES
              if name != "preset"}
    config = from_mapping(values, config)
    config.validate()
    if resume:
        changed = [n for n in FIELD_NAMES if n not in RESUMABLE and getattr(config, n) != getattr(base, n)]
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


# --- the own simulator --------------------------------------------------------------------
def domain_in_use(domain: int, participants: int = 16) -> bool:
    """Whether a DDS participant of this host holds one of the first metatraffic unicast ports of
    ``domain`` (RTPS default port formula: 7400 + 250 * domain + 10 + 2 * participant)."""
    for participant in range(participants):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(("127.0.0.1", 7400 + 250 * domain + 10 + 2 * participant))
            except OSError:
                return True
    return False


def free_domain_id(rng: random.Random | None = None) -> int:
    """A random ROS_DOMAIN_ID in 101..200 that no participant of this host uses now."""
    rng = rng or random.Random()
    candidates = list(range(101, 201))
    rng.shuffle(candidates)
    for domain in candidates:
        if not domain_in_use(domain):
            return domain
    raise RuntimeError("no free ROS_DOMAIN_ID in 101..200")


def own_namespace() -> str:
    """A namespace of its own for the own simulator, so that even a shared domain cannot mix runs."""
    return f"train_{os.getpid()}_{random.randrange(16**6):06x}"


def sim_executable() -> Path:
    """What ``ros2 run vibr_sim sim`` runs, found through the ament index."""
    from ament_index_python.packages import get_package_prefix

    path = Path(get_package_prefix("vibr_sim")) / "lib" / "vibr_sim" / "sim"
    if not path.exists():
        raise RuntimeError(f"{path} is missing: build the workspace (ros_ws/setup or colcon build)")
    return path


def _die_with_parent() -> None:
    """In the child: SIGTERM when the learner dies, even by kill -9 (Linux prctl PR_SET_PDEATHSIG)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except OSError:
        pass


def start_simulator(config: TrainConfig, namespace: str, log_path: Path) -> subprocess.Popen:
    """The own ``sim`` node under ``namespace``: config's task and observers, lockstep, on this
    process's DDS domain."""
    observers = "[" + ", ".join(config.observers) + "]"
    args = [str(sim_executable()), "--ros-args", "-r", f"__ns:=/{namespace}",
            "-p", f"task:={config.task}", "-p", f"observers:={observers}",
            "-p", f"split:={config.split}", "-p", f"mode:={config.sim_mode}", "-p", f"image_size:={config.image_size}",
            "-p", f"quality:={config.quality}", "-p", f"seed:={config.seed}"]
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log = open(log_path, "ab")
    try:
        return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                preexec_fn=_die_with_parent, env=dict(os.environ))
    finally:
        log.close()


def stop_simulator(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def isolate_dds(own_simulator: bool) -> str:
    """With an own simulator: LOCALHOST discovery and a free domain, unless the user set their own."""
    if own_simulator:
        if not any(os.environ.get(v) for v in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS",
                                                 "ROS_LOCALHOST_ONLY")):
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        if not os.environ.get("ROS_DOMAIN_ID"):
            os.environ["ROS_DOMAIN_ID"] = str(free_domain_id())
    return os.environ.get("ROS_DOMAIN_ID", "0")


# --- main ---------------------------------------------------------------------------------
def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    try:
        explicit, full_argv = split_argv(argv)
    except ValueError as err:
        print(f"train: {err}", file=sys.stderr)
        return 2
    own_simulator = not explicit.get("attach")
    domain = isolate_dds(own_simulator)

    import torch  # after --help and bad flags, which should not wait for torch

    from vibr_learner.run_dir import RunDir
    from vibr_learner.training import StepTimeout, Trainer, TrainingError, budget_text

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

    run = RunDir(config.resume or config.run_dir or RunDir.default_path(config))
    run.save_config(dataclasses.replace(config, resume=""))
    executor = SingleThreadedExecutor()  # callbacks only feed the synchronizer; the loop waits on a Condition
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, name="ros-executor", daemon=True)
    spinner.start()
    sim: subprocess.Popen | None = None
    envs: list[RosEnvironment] = []
    trainer: Trainer | None = None
    code = 0
    try:
        if own_simulator:
            namespaces = [own_namespace()]
            sim = start_simulator(config, namespaces[0], run.path / "sim.log")
            log.info(f"started own simulator (pid {sim.pid}, namespace /{namespaces[0]}, ROS_DOMAIN_ID={domain}, "
                     f"log {run.path / 'sim.log'})")
        else:
            namespaces = ["" if ns == "/" else ns for ns in config.attach]
        for ns in namespaces:
            env = RosEnvironment(node, ns, len(config.observers), config.image_size, config.task,
                                 config.step_timeout_s, StepTimeout)
            env.wait_ready(SIM_START_TIMEOUT_S, alive=(lambda: sim.poll() is None) if sim else (lambda: True))
            envs.append(env)
        env0 = envs[0]
        env0.reset(domains=list(config.observers), split=config.split)  # learns the action repeat
        trainer = Trainer(config, envs, run, log=lambda m: _log(log, m))
        if config.resume:
            trainer.restore()
        elif config.dataset:
            trainer.load_dataset(config.dataset)
        log.info(f"training {config.algo} on {config.task} from {len(envs)} simulator(s) "
                 f"[{', '.join(topic(ns, '') for ns in namespaces)}], K={len(config.observers)}: "
                 f"{budget_text(config, env0.action_repeat)}; run dir {run.path}")
        def stop(*_: Any) -> None:
            trainer.request_stop()
            for env in envs:
                env.interrupt()

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, stop)
        summary = trainer.train()
        evals = ", ".join(f"{d} {v:.1f}" for d, v in summary["eval"].items()) or "none"
        ending = "stopped" if summary["stopped"] else "time limit" if summary["time_limited"] else "done"
        print(f"train: {ending}: {summary['steps']} steps "
              f"({summary['frames']} frames), {summary['updates']} updates in {summary['wall_s']:.0f} s "
              f"({summary['steps_per_s']:.1f} steps/s, {summary['updates_per_s']:.2f} updates/s), "
              f"eval return {evals}, {summary['failed_episodes']} failed episodes; results in {run.path}",
              flush=True)
    except (TrainingError, RuntimeError, ValueError) as err:
        print(f"train: error: {err}", file=sys.stderr, flush=True)
        code = 1
    except ExternalShutdownException:
        code = 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        run.close()
        if sim is not None:
            stop_simulator(sim)
        executor.shutdown(timeout_sec=2)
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
