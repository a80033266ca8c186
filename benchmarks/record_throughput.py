"""Does the recorder keep up with a simulator at full speed? Real DDS, three numbers.

Starts a vibr_sim node in realtime mode with ``rate_hz: 0`` (as fast as it can step, K = 2
cameras, C0 + C2) and the recorder node beside it (separate processes, loopback DDS, a domain
of their own), lets them run, stops them, and reads the recorder's counts and files: steps the
simulator made (from the step indices), steps whose step_info reached the recorder, steps
written complete (all K images, joint state, step info), the recorder's CPU use (cores), and
the core's own throughput
(EpisodeRecorder fed in-process, no DDS). Prints a table and, last, one JSON line.

    source ros_ws/env.bash && python benchmarks/record_throughput.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from vibr_interface import ACTION_TOPIC, JOINT_STATES_TOPIC, STEP_INFO_TOPIC, StepInfo, camera_topic
from vibr_interface.dds import free_domain_id
from vibr_learner.episodes import EpisodeRecorder, read_episodes
from vibr_learner.episodes.cdr import encode_action, encode_image, encode_joint_state, encode_step_info

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "ros_ws" / "install"


def core_steps_per_s(steps: int = 2000) -> float:
    """EpisodeRecorder alone: K = 2 incompressible 84x84 images, joint state, step info, action."""
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (84, 84, 3), dtype=np.uint8) for _ in range(2)]
    messages = []
    for t in range(steps):
        stamp = 10**18 + t * 1000
        messages += [(camera_topic(k), encode_image(stamp, images[k])) for k in range(2)]
        messages.append((JOINT_STATES_TOPIC, encode_joint_state(stamp, ["slider", "hinge_1"], [0.0, 1.0], [1.0, 2.0])))
        messages.append((STEP_INFO_TOPIC, encode_step_info(stamp, StepInfo(0, t, 0.5, 1.0, t == 0, False), "b", 8)))
        messages.append((ACTION_TOPIC, encode_action(stamp, 0, t, [0.3])))
    with tempfile.TemporaryDirectory() as out:
        recorder = EpisodeRecorder(out, num_views=2, prefix="core-")
        started = time.perf_counter()
        for i, (topic, data) in enumerate(messages):
            recorder.add(topic, data, log_time_ns=10**18 + i)
        recorder.close()
        return steps / (time.perf_counter() - started)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--queue-depth", type=int, default=None, help="recorder queue_depth (default: its yaml)")
    args = parser.parse_args()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(free_domain_id()),
               MUJOCO_GL="egl")
    env.pop("ROS_STATIC_PEERS", None)
    with tempfile.TemporaryDirectory() as out:
        recorder_args = ["--ros-args", "-p", f"output:={out}", "-p", "cameras:=2", "-p", "stats_period_s:=0.0"]
        if args.queue_depth:
            recorder_args += ["-p", f"queue_depth:={args.queue_depth}"]
        recorder = subprocess.Popen([str(INSTALL / "vibr_learner/lib/vibr_learner/record"), *recorder_args],
                                    env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                    start_new_session=True)
        time.sleep(3.0)  # the recorder is up and subscribed before the simulator starts stepping
        sim = subprocess.Popen([str(INSTALL / "vibr_sim/lib/vibr_sim/sim"), "--ros-args", "-p", "mode:=realtime",
                                "-p", "rate_hz:=0.0", "-p", "observers:=[C0, C2]"],
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            cpu_start = cpu_seconds(recorder.pid)
            time.sleep(args.seconds)
            recorder_cpu = (cpu_seconds(recorder.pid) - cpu_start) / args.seconds
        finally:
            os.killpg(sim.pid, signal.SIGINT)
            sim.wait(timeout=20)
            time.sleep(1.0)
            os.killpg(recorder.pid, signal.SIGINT)
            log, _ = recorder.communicate(timeout=30)
        summary = re.search(r"wrote (\d+) file\(s\); (\{.*\}); rejected (\d+)", log)
        if not summary:
            raise SystemExit(f"the recorder did not report:\n{log}")
        stats = ast.literal_eval(summary[2])
        episodes = read_episodes(sorted(Path(out).glob("*.mcap")), salvage=True)
        made = sum(max(s.step_index for s in e.steps) - min(s.step_index for s in e.steps) + 1
                   for e in episodes if e.steps)
        complete = sum(len(e.steps) for e in episodes)
    core = core_steps_per_s()
    results = {
        "seconds": args.seconds, "sim_steps": made, "sim_steps_per_s": made / args.seconds,
        "step_info_recorded": stats["steps"], "complete_steps_written": complete,
        "step_gaps": stats["step_gaps"],
        "images_missing": {k: v for k, v in stats["missing"].items() if k != ACTION_TOPIC},
        "complete_fraction": complete / made if made else 0.0, "recorder_cpu_cores": recorder_cpu,
        "core_steps_per_s": core,
    }
    print(f"{'measure':<32}{'value':>14}")
    for key, value in results.items():
        shown = f"{value:.2f}" if isinstance(value, float) else str(value)
        print(f"{key:<32}{shown:>14}")
    print("(files between the first and last step_info the recorder saw; the machine may be shared)")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
