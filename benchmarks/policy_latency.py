"""Image-in to action-out latency of the policy node, through real DDS between two processes.

This process publishes ``sensor_msgs/Image`` (rgb8) on ``camera_0/image_raw`` and times, for
each image, how long until the ``vibr_msgs/ActionCommand`` carrying its stamp comes back from
the policy node (the installed ``policy`` executable, a separate process). Images go one at a
time (the next after the answer to the previous one), so the figure is latency, not queueing.
The policy is a freshly initialised VIBR-SAC agent of the paper's network size, exported as a
deployed policy would be (untrained weights cost the same to run), unless ``--policy`` names one.
The node runs in its active lifecycle state (autostart), which the JSON line reports.

With ``--camera-hz R`` the images stream at R Hz instead (stamped at their exposure times, as a
camera does) to a policy exported with an 80 ms control period, which acts on the newest frame
once per period: the figures are those of the frames acted on, and ``acted`` counts them.

With ``--cameras N`` the node serves a rig of N cameras (``camera_0..N-1/image_raw``) and joins
their frames within its skew (``vibr_learner.serving.camera_sets``): each image is a set of N
frames stamped apart (0, +4, -7, +9 ms), and its latency runs from the set's newest frame to its
action.

Prints a table and, last, one JSON line with p50_ms_84, p99_ms_84, p50_ms_640, p99_ms_640.

    source ros_ws/env.bash && python benchmarks/policy_latency.py [--images 500] [--policy FILE] [--camera-hz 30]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from vibr_interface.dds import free_domain_id
from vibr_learner.serving.latency import LatencyStats

REPO = Path(__file__).resolve().parents[1]
EXECUTABLE = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "policy"
SIZES = {"84": (84, 84), "640": (480, 640)}  # key -> (height, width)
# 640x480 rgb8 exceeds Fast DDS's default 512 KiB shared-memory segment (docs/deployment.md).
LARGE_IMAGES_PROFILE = REPO / "src" / "vibr_learner" / "config" / "fastdds_large_images.xml"


def export_fresh_policy(path: Path, task: str = "cartpole_swingup", control_period_s: float | None = None) -> None:
    """An untrained VIBR-SAC policy of the paper's size (84x84, frame stack 3), exported (without a
    control period it is served on every frame)."""
    from vibr_learner.agent.config import AgentConfig
    from vibr_learner.agent.sac import VIBRSAC
    from vibr_learner.training.export import export_policy

    agent = VIBRSAC(obs_shape=(9, 84, 84), action_dim=1, num_views=2, config=AgentConfig(), device="cpu")
    export_policy(agent, path, {"task": task, "action_low": [-1.0], "action_high": [1.0], "image_size": 84,
                                "frame_stack": 3, "observer": "C0-train-cam0-seed0", "algo": "vibr", "step": 0,
                                **({"control_period_s": control_period_s} if control_period_s else {})})


# Stamp offsets (ms) of the cameras of a rig (--cameras N): none of them stamps like another.
RIG_OFFSETS_MS = (0.0, 4.0, -7.0, 9.0)


def measure(publishers, received: dict[int, float], executor, height: int, width: int,
            count: int, warmup: int, timeout_s: float = 2.0) -> tuple[np.ndarray, int]:
    """Latencies (s) of ``count`` images of ``height x width`` after ``warmup`` untimed ones,
    and how many images got no action within ``timeout_s`` (lost on the way). With several
    ``publishers`` (a rig) each image is a set: one frame per camera, stamped with the camera's
    offset, the newest published last; its latency runs from that frame to the set's action,
    and the next set follows 30 ms later (further than the node's 20 ms skew, so sets stay apart)."""
    from sensor_msgs.msg import Image

    from vibr_interface.ros import to_stamp

    rng = np.random.default_rng(height * width)
    messages = [Image(height=height, width=width, encoding="rgb8", step=width * 3,
                      data=rng.integers(0, 256, (height, width, 3), dtype=np.uint8).tobytes()) for _ in range(4)]
    latencies, lost = [], 0
    rig = len(publishers) > 1
    order = sorted(range(len(publishers)), key=lambda k: RIG_OFFSETS_MS[k])  # the newest stamp last
    for i in range(warmup + count):
        msg = messages[i % 4]
        base_ns = time.time_ns()
        for k in order:
            msg.header.stamp = to_stamp(base_ns + round(RIG_OFFSETS_MS[k] * 1e6) if rig else base_ns)
            sent = time.perf_counter()
            publishers[k].publish(msg)
        now_ns = base_ns + round(RIG_OFFSETS_MS[order[-1]] * 1e6) if rig else base_ns
        while now_ns not in received and time.perf_counter() - sent < timeout_s:
            executor.spin_once(timeout_sec=0.005)
        if now_ns not in received:
            lost += 1
        elif i >= warmup:
            latencies.append(received[now_ns] - sent)
        received.clear()
        time.sleep(0.03 if rig else 0.002)  # a camera's pause between frames; keeps the frame stack pushing
    return np.asarray(latencies), lost


def measure_stream(publisher, received: dict[int, float], executor, height: int, width: int, count: int,
                   rate_hz: float) -> tuple[np.ndarray, int]:
    """Latencies (s) of the images of a ``rate_hz`` stream of ``count`` images that the node acted
    on, and how many it did not (paced: the frames between two control periods)."""
    from sensor_msgs.msg import Image

    from vibr_interface.ros import to_stamp

    rng = np.random.default_rng(height * width)
    messages = [Image(height=height, width=width, encoding="rgb8", step=width * 3,
                      data=rng.integers(0, 256, (height, width, 3), dtype=np.uint8).tobytes()) for _ in range(4)]
    sent: dict[int, float] = {}
    start, start_ns = time.perf_counter(), time.time_ns()
    for i in range(count):
        while time.perf_counter() < start + i / rate_hz:
            executor.spin_once(timeout_sec=max(0.0, start + i / rate_hz - time.perf_counter()))
        msg = messages[i % 4]
        stamp = start_ns + round(i * 1e9 / rate_hz)  # exposure times, regular as a camera's
        msg.header.stamp = to_stamp(stamp)
        sent[stamp] = time.perf_counter()
        publisher.publish(msg)
    until = time.perf_counter() + 1.0
    while time.perf_counter() < until:
        executor.spin_once(timeout_sec=0.01)
    latencies = [received[s] - t for s, t in sent.items() if s in received]
    received.clear()
    return np.asarray(latencies), count - len(latencies)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def node_latency(diagnostics: list, executor, after: float) -> dict[str, str]:
    """The policy node's own latency figures from its first /diagnostics published after ``after``."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        fresh = [values for arrival, values in diagnostics if arrival > after]
        if fresh:
            return fresh[0]
    return {}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=500, help="timed images per size")
    parser.add_argument("--warmup", type=int, default=30, help="untimed images per size first")
    parser.add_argument("--policy", type=Path, default=None, help="exported policy (default: a fresh one)")
    parser.add_argument("--num-threads", type=int, default=1, help="torch threads of the policy node")
    parser.add_argument("--cameras", type=int, default=1, choices=range(1, len(RIG_OFFSETS_MS) + 1),
                        help="cameras of a rig, joined by the node within its skew (stamps offset by "
                             f"{', '.join(f'{o:+g}' for o in RIG_OFFSETS_MS)} ms)")
    parser.add_argument("--realtime-priority", type=int, default=50,
                        help="the node's realtime_priority (SCHED_FIFO where permitted; 0: normal priority)")
    parser.add_argument("--camera-hz", type=float, default=0.0,
                        help="stream at this rate to a policy trained at 80 ms "
                             "(0: one image at a time, every one acted on)")
    args = parser.parse_args()
    if args.cameras > 1 and args.camera_hz:
        parser.error("--cameras goes with one set at a time, not --camera-hz")
    if not EXECUTABLE.exists():
        print(f"{EXECUTABLE} is not built; run ros_ws/setup", file=sys.stderr)
        return 1

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID") or str(free_domain_id()))
    env.pop("ROS_STATIC_PEERS", None)
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(LARGE_IMAGES_PROFILE))
    os.environ.update(env)
    # A SIGTERM (e.g. from `timeout`) unwinds through the finally below, which ends the node.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image
    from vibr_msgs.msg import ActionCommand

    from vibr_interface import ACTION_TOPIC, camera_topic, stamp_ns
    from vibr_interface.ros import IMAGE_PROFILE, STATE_PROFILE

    with tempfile.TemporaryDirectory() as tmp:
        policy = args.policy or Path(tmp) / "policy.pt"
        if args.policy is None:
            export_fresh_policy(policy, control_period_s=0.08 if args.camera_hz else None)
        log = open(Path(tmp) / "policy_node.log", "w+")  # a file: a full pipe would stall the node
        proc = subprocess.Popen(
            [str(EXECUTABLE), "--ros-args", "-p", f"policy:={policy}", "-p", "step_info_topic:=''",
             "-p", f"num_threads:={args.num_threads}", "-p", "image_timeout_s:=5.0",
             "-p", f"realtime_priority:={args.realtime_priority}",
             "-p", f"image_topics:=[{', '.join(camera_topic(k) for k in range(args.cameras))}]",
             "-p", "diagnostics_period_s:=0.5", "-p", f"latency_window:={args.images}"],
            env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=log)
        rclpy.init()
        node = rclpy.create_node("policy_latency_benchmark")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        received: dict[int, float] = {}

        def on_action(msg: ActionCommand) -> None:
            received[stamp_ns(msg.header.stamp)] = time.perf_counter()

        node.create_subscription(ActionCommand, ACTION_TOPIC, on_action, STATE_PROFILE)
        diagnostics: list[tuple[float, dict[str, str]]] = []
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda msg: diagnostics.append(
            (time.monotonic(), {kv.key: kv.value for status in msg.status for kv in status.values})), 10)
        publishers = [node.create_publisher(Image, camera_topic(k), IMAGE_PROFILE) for k in range(args.cameras)]
        publisher = publishers[0]
        results: dict[str, tuple[np.ndarray, int, dict[str, str], float]] = {}
        try:
            deadline = time.monotonic() + 60
            while (any(p.get_subscription_count() == 0 for p in publishers)
                   or node.count_publishers(ACTION_TOPIC) == 0):
                if proc.poll() is not None:
                    log.seek(0)
                    raise RuntimeError(f"the policy node exited: {log.read()}")
                if time.monotonic() > deadline:
                    raise RuntimeError("the policy node's topics did not match within 60 s")
                executor.spin_once(timeout_sec=0.05)
            time.sleep(0.5)  # both directions matched
            for key, (height, width) in SIZES.items():
                cpu_before = cpu_seconds(proc.pid)
                if args.camera_hz:
                    measure_stream(publisher, received, executor, height, width, args.warmup, args.camera_hz)
                    latencies, lost = measure_stream(publisher, received, executor, height, width, args.images,
                                                     args.camera_hz)
                else:
                    latencies, lost = measure(publishers, received, executor, height, width, args.images,
                                              args.warmup)
                cpu_ms = (cpu_seconds(proc.pid) - cpu_before) * 1e3 / (args.images + args.warmup)
                results[key] = (latencies, lost, node_latency(diagnostics, executor, time.monotonic()), cpu_ms)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
            log.close()
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown()  # a signal may have shut the context down already

    stream = f"streamed at {args.camera_hz:g} Hz to a policy paced at 80 ms, " if args.camera_hz else ""
    rig = f"a rig of {args.cameras} cameras (latency from a set's newest frame), " if args.cameras > 1 else ""
    print(f"policy node latency, image published -> action received, {stream}{rig}{args.images} images per size, "
          f"torch threads {args.num_threads}, {os.cpu_count()} CPUs, "
          f"Fast DDS profile {env['FASTRTPS_DEFAULT_PROFILES_FILE']}")
    print(f"{'input':>10} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'mean ms':>8} "
          f"{'unacted' if args.camera_hz else 'lost':>7} "
          f"{'node p50':>9} {'node p99':>9} {'node CPU ms/image':>18}")
    summary: dict[str, float] = {}
    for key, (height, width) in SIZES.items():
        latencies, lost, inside, cpu_ms = results[key]
        stats = LatencyStats(window=max(1, len(latencies)))
        for seconds in latencies:
            stats.add(seconds)
        s = stats.summary()
        print(f"{f'{width}x{height}':>10} {s.p50_ms:8.3f} {s.p99_ms:8.3f} {s.max_ms:8.3f} "
              f"{latencies.mean() * 1e3:8.3f} {lost:7d} {inside.get('latency_p50_ms', '?'):>9} "
              f"{inside.get('latency_p99_ms', '?'):>9} {cpu_ms:18.3f}")
        summary[f"p50_ms_{key}"] = round(s.p50_ms, 3)
        summary[f"p99_ms_{key}"] = round(s.p99_ms, 3)
        for q in ("p50", "p99"):  # inside the node: image received to action published
            with contextlib.suppress(KeyError, ValueError):
                summary[f"node_{q}_ms_{key}"] = float(inside[f"latency_{q}_ms"])
        summary[f"unacted_{key}" if args.camera_hz else f"lost_{key}"] = lost
    if args.camera_hz:
        summary["camera_hz"] = args.camera_hz
    # The node is a lifecycle node, active by autostart: its diagnostics say the state measured in.
    summary["lifecycle_state"] = results["84"][2].get("lifecycle_state", "?")
    print("(node p50/p99: inside the policy node, from the image callback to the publication of the action;\n"
          " node CPU: the policy node's CPU time per image, less sensitive than wall time to other processes)")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
