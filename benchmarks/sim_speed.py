#!/usr/bin/env python3
"""Simulator speed: agent steps per second and ms per step of the vibr_sim core (World) and of
the `sim` node while it publishes to a subscriber in another process, for K = 1, 2, 4 views,
quality fast and standard, every view in domain C0, C2 or C4, plus the headline setting
(cartpole_swingup, observers C0 + C2, 84x84, fast) with the node in lockstep too.

Prints a table and, as its last line, JSON. Run inside the workspace:
    source ros_ws/env.bash && python benchmarks/sim_speed.py            # full grid (~6 min)
    source ros_ws/env.bash && python benchmarks/sim_speed.py --quick    # headline rows only
Timings on a shared machine are noisy: each core figure is the median over blocks of steps.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vibr_interface.dds import free_domain_id
from vibr_sim.world import World

REPO = Path(__file__).resolve().parents[1]
SIM = REPO / "ros_ws" / "install" / "vibr_sim" / "lib" / "vibr_sim" / "sim"


def core_speeds(task: str, settings: dict[str, tuple[list[str], str]], steps: dict[str, int],
                rounds: int = 5) -> tuple[dict[str, dict], dict[str, list[float]]]:
    """ms per agent step of World.step for every setting, measured in interleaved rounds (one
    block of steps per setting per round, in the given order) so that load from other
    processes hits neighbouring settings alike. Returns per setting the median and best block,
    and the per-round block times (for paired ratios)."""
    worlds = {name: World(task, observers, quality=quality) for name, (observers, quality) in settings.items()}
    rng = np.random.default_rng(0)
    per_block: dict[str, list[float]] = {name: [] for name in settings}
    cpu_block: dict[str, list[float]] = {name: [] for name in settings}
    try:
        for world in worlds.values():
            world.reset()
            for _ in range(5):
                world.step(rng.uniform(world.action_low, world.action_high))
        for _ in tqdm(range(rounds), desc="core rounds", unit="round", leave=False):
            for name, world in worlds.items():
                actions = rng.uniform(world.action_low, world.action_high, (steps[name], world.action_dim))
                start, start_cpu = time.perf_counter(), time.process_time()
                for a in actions:
                    world.step(a)
                per_block[name].append((time.perf_counter() - start) / steps[name] * 1e3)
                cpu_block[name].append((time.process_time() - start_cpu) / steps[name] * 1e3)
    finally:
        for world in worlds.values():
            world.close()
    summary = {name: {"ms_per_step": statistics.median(ms), "ms_best": min(ms),
                      "steps_per_s": 1e3 / statistics.median(ms), "steps_per_s_best": 1e3 / min(ms),
                      "cpu_ms_per_step": statistics.median(cpu_block[name]),
                      "steps_per_cpu_s": 1e3 / statistics.median(cpu_block[name])}
               for name, ms in per_block.items()}
    return summary, cpu_block


def pixel_difference(task: str, steps: int = 10) -> dict:
    """How far ``fast`` images are from ``standard`` ones of the same states (C0, one view):
    mean absolute difference (0-255 scale), PSNR, share of pixels off by more than 16."""
    worlds = [World(task, ["C0"], quality=q, seed=1) for q in ("standard", "fast")]
    try:
        rng = np.random.default_rng(0)
        pairs = [[w.reset().images[0] for w in worlds]]
        for _ in range(steps):
            a = rng.uniform(worlds[0].action_low, worlds[0].action_high)
            pairs.append([w.step(a).images[0] for w in worlds])
    finally:
        for w in worlds:
            w.close()
    diff = np.stack([np.abs(s.astype(np.int16) - f.astype(np.int16)) for s, f in pairs]).astype(np.float64)
    mse = float((diff ** 2).mean())
    return {"mean_abs": float(diff.mean()), "psnr_db": 10 * np.log10(255.0 ** 2 / mse) if mse else float("inf"),
            "share_off_by_16": float((diff.max(axis=-1) > 16).mean())}


def skybox_cost(task: str, views: int = 200) -> dict:
    """ms per C2 view, fast quality, of the two ways to show a background on the skybox:
    the observer's (the frame sampled along each pixel's ray, composited: what World.render
    does) and DCS's (the frame uploaded as the skybox texture, its height set to 800, then
    rendered), interleaved. DCS builds its textures at reset, so they are built before the
    timing here too (from the frames at DAVIS's 480p size)."""
    import mujoco

    from vibr_sim import skybox

    with World(task, ["C2"], quality="fast") as world:
        world.reset(seed=0)
        observer, scene = world._observers[0], world._scene
        renderer, data = scene.renderer, scene.data
        width = renderer.skybox_width
        textures = [skybox.texture(f, width) for f in scene.backgrounds.frames(observer.video, 480, 854)]
        ours, dcs = [], []
        for _ in range(views):
            world.step(np.zeros(world.action_dim))
            start = time.perf_counter()
            observer.render()
            ours.append(time.perf_counter() - start)
            start = time.perf_counter()
            renderer.upload_skybox(textures[observer.background.index])
            renderer.render(data, observer.camera_id, skybox=True)
            dcs.append(time.perf_counter() - start)
        renderer.upload_skybox(None)
    return {"ours_ms": statistics.median(ours) * 1e3, "dcs_upload_ms": statistics.median(dcs) * 1e3,
            "skybox_texture": f"{width}x{width}, on all six faces", "mujoco": mujoco.__version__}


def c2_step_parts(task: str, steps: int = 300) -> dict[str, float]:
    """Median ms of the parts of one agent step of a lone C2 observer (fast): the physics of
    the action repeat, the distractions' control steps, each distraction's apply, the render
    (skybox off, depth read), the background's rays and sky/floor masks, its cube-map lookup
    and sampling, the composite, and the restore."""
    from vibr_sim import skybox
    from vibr_sim.observers import Background, RenderPass, _composite

    with World(task, ["C2"], quality="fast") as world:
        world.reset(seed=0)
        observer, scene = world._observers[0], world._scene
        renderer, background = scene.renderer, observer.distractions[Background]
        laps: dict[str, list[float]] = {}
        rng = np.random.default_rng(0)

        def lap(name: str, start: float) -> float:
            now = time.perf_counter()
            laps.setdefault(name, []).append(now - start)
            return now

        for _ in range(steps):
            action = rng.uniform(world.action_low, world.action_high)
            t = time.perf_counter()
            for _ in range(world.action_repeat):
                if world._control_step(action)[1] is not None:
                    world.reset()
            t = lap("physics (action repeat)", t)
            for _ in range(world.action_repeat):
                observer.step()
            t = lap("distraction steps", t)
            render = RenderPass()
            for d in observer.distractions.values():
                d.apply(render)
                t = lap(f"apply {type(d).__name__}", t)
            image, depth = renderer.render(scene.data, observer.camera_id, skybox=render.skybox,
                                           with_depth=render.with_depth)
            t = lap("render + read", t)
            directions = renderer.view_directions()
            sky, floor = renderer.background_masks(depth, scene.floor_geoms, scene.data)
            t = lap("rays + sky/floor masks", t)
            sampled = skybox.sample(background.playback.frame, directions)
            t = lap("cube map + sampling", t)
            _composite(image, sampled, sky, floor, scene.floor_alpha)
            t = lap("composite", t)
            for d in reversed(observer.distractions.values()):
                d.restore()
            lap("restore", t)
    return {name: statistics.median(v) * 1e3 for name, v in laps.items()}


def node_speed(task: str, observers: list[str], quality: str, seconds: float, mode: str) -> dict:
    """Steps per second a subscriber in this process receives from a `sim` node: free-running
    realtime (rate_hz 0) or lockstep answered by this process as fast as it can."""
    from vibr_sim.client import SimClient

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=os.environ.get("SIM_SPEED_DOMAIN_ID", str(free_domain_id())))
    os.environ.update(env)
    args = [str(SIM), "--ros-args", "-p", f"task:={task}", "-p", f"observers:=[{', '.join(observers)}]",
            "-p", f"quality:={quality}", "-p", f"mode:={'realtime' if mode == 'publish' else 'lockstep'}",
            "-p", "rate_hz:=0.0"]
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    result: dict = {}
    client = SimClient(num_views=len(observers), name="sim_speed")
    try:
        client.wait_ready(60.0, alive=lambda: proc.poll() is None)
        if mode == "publish":
            deadline = time.monotonic() + 30.0
            while client.produced() < 20 and time.monotonic() < deadline:  # warm up (first videos load)
                time.sleep(0.1)
            p0, n0, t0 = client.produced(), client.count(), time.perf_counter()
            time.sleep(seconds)
            p1, n1, t1 = client.produced(), client.count(), time.perf_counter()
            sps = (p1 - p0) / (t1 - t0)
            result = {"steps_per_s": sps, "ms_per_step": 1e3 / sps if sps else float("inf"),
                      "delivered_complete": (n1 - n0) / max(p1 - p0, 1)}
        else:
            response, step = client.reset(seed=0)
            episode, steps, t0 = response.episode_index, 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                client.act(step, [0.0] * 1 if task.startswith("cartpole") else [0.0] * 6)
                if step.info.last:
                    episode += 1
                    step = client.wait_step(episode, 0)
                else:
                    step = client.wait_step(episode, step.info.step_index + 1)
                steps += 1
            t1 = time.perf_counter()
            sps = steps / (t1 - t0)
            result = {"steps_per_s": sps, "ms_per_step": 1e3 / sps if sps else float("inf")}
    finally:
        client.close()
        if proc.poll() is None:
            os.killpg(proc.pid, 2)
        try:
            log, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)
            log, _ = proc.communicate()
    # The node's own account: time in World.step vs in building and publishing messages.
    match = re.search(r"world ([0-9.]+) ms/step, publishing ([0-9.]+) ms/step, wall ([0-9.]+) ms/step; "
                      r"CPU time: world ([0-9.]+) ms/step, publishing ([0-9.]+) ms/step", log or "")
    if match:
        world_ms, publish_ms, wall_ms, world_cpu, publish_cpu = (float(g) for g in match.groups())
        result.update(node_world_ms=world_ms, node_publish_ms=publish_ms, node_wall_ms=wall_ms,
                      node_world_cpu_ms=world_cpu, node_publish_cpu_ms=publish_cpu,
                      node_overhead=(world_cpu + publish_cpu) / world_cpu, node_wall_over_world=wall_ms / world_ms)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="cartpole_swingup")
    parser.add_argument("--quick", action="store_true", help="only the headline setting and its C0/C2 rows")
    parser.add_argument("--steps", type=int, default=60, help="steps per timing block (fast quality)")
    parser.add_argument("--seconds", type=float, default=4.0, help="node measurement window")
    parser.add_argument("--rounds", type=int, default=12, help="interleaved core rounds (fast quality)")
    parser.add_argument("--no-node", action="store_true", help="core only")
    args = parser.parse_args()
    if not args.no_node and not SIM.exists():
        sys.exit(f"{SIM} is not built; run ros_ws/setup")

    grid = [(k, q, d) for q in ("fast", "standard") for k in (1, 2, 4) for d in ("C0", "C2", "C4")]
    if args.quick:
        grid = [(2, "fast", "C0"), (2, "fast", "C2")]
    jobs = [("headline", 2, "fast", ["C0", "C2"])] + [(f"{d}x{k}-{q}", k, q, [d] * k) for k, q, d in grid]
    settings = {label: (observers, quality) for label, _, quality, observers in jobs}
    steps = {label: args.steps if quality == "fast" else max(8, args.steps // 6) for label, _, quality, _ in jobs}
    core, blocks = {}, {}
    for quality, rounds in (("fast", args.rounds), ("standard", max(3, args.rounds // 4))):
        subset = {k: v for k, v in settings.items() if v[1] == quality}
        if subset:
            c, b = core_speeds(args.task, subset, steps, rounds)
            core.update(c)
            blocks.update(b)
    rows = []
    for label, k, quality, observers in tqdm(jobs, desc="node settings", unit="setting", disable=args.no_node):
        row = {"setting": label, "K": k, "quality": quality, "observers": observers, "core": core[label]}
        if not args.no_node:
            row["node"] = node_speed(args.task, observers, quality, args.seconds, "publish")
            row["core_again"] = core_speeds(args.task, {label: settings[label]}, steps, rounds=3)[0][label]
            if label == "headline":
                row["node_lockstep"] = node_speed(args.task, observers, quality, args.seconds, "lockstep")
        rows.append(row)

    print(f"\n{args.task}, 84x84. core: World.step in this process, median (best) over interleaved blocks. "
          "node: steps/s the `sim` node published (realtime, rate 0) to a subscriber in this process, "
          "next to the core measured again right after it (core*); delivered: share of steps whose "
          "K images, joint state and step_info all reached the subscriber; cpu ms / st/cpu-s: process CPU "
          "time per step and steps per CPU second (robust to other load); pub ms: the node's CPU time per "
          "step building and publishing messages, pub/world: that over its CPU time in World.step, "
          "wall/world: the node's wall-clock time per step over its time in World.step. "
          "Shared machine: noisy.")
    print(f"{'setting':>16} {'K':>2} {'quality':>8} | {'core st/s':>9} {'(best)':>7} {'core ms':>7} "
          f"{'cpu ms':>6} {'st/cpu-s':>8} | "
          f"{'node st/s':>9} {'core* st/s':>10} {'node/core*':>10} {'delivered':>9} {'pub ms':>6} "
          f"{'pub/world':>9} {'wall/world':>10} | {'lockstep st/s':>13}")
    for r in rows:
        c, node, again, lock = r["core"], r.get("node"), r.get("core_again"), r.get("node_lockstep")
        line = (f"{r['setting']:>16} {r['K']:>2} {r['quality']:>8} | {c['steps_per_s']:9.1f} "
                f"{c['steps_per_s_best']:7.1f} {c['ms_per_step']:7.2f} {c['cpu_ms_per_step']:6.2f} "
                f"{c['steps_per_cpu_s']:8.1f} | ")
        if node:
            r["node_over_core"] = node["steps_per_s"] / again["steps_per_s"]
            line += (f"{node['steps_per_s']:9.1f} {again['steps_per_s']:10.1f} {r['node_over_core']:10.2f} "
                     f"{node['delivered_complete']:9.2f} {node.get('node_publish_cpu_ms', float('nan')):6.2f} "
                     f"{node.get('node_overhead', float('nan')) - 1:9.1%} "
                     f"{node.get('node_wall_over_world', float('nan')):10.2f} | ")
        else:
            line += f"{'-':>9} {'-':>10} {'-':>10} {'-':>9} {'-':>6} {'-':>9} {'-':>10} | "
        line += f"{lock['steps_per_s']:13.1f}" if lock else f"{'-':>13}"
        print(line)
    ratios = {}
    for r in rows:
        if r["setting"].startswith("C2x"):
            c2, c0 = blocks[r["setting"]], blocks[f"C0x{r['K']}-{r['quality']}"]
            ratios[f"K{r['K']}_{r['quality']}"] = statistics.median(a / b for a, b in zip(c2, c0))
    print("C2 cost / C0 cost (core CPU ms per step, same K and quality; median over rounds of the ratio of "
          "neighbouring blocks): " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()))
    tasks = ("cartpole_swingup", "walker_walk", "cheetah_run", "finger_spin", "reacher_easy", "ball_in_cup_catch")
    pixels = {t: pixel_difference(t) for t in tqdm(tasks, desc="pixel difference", unit="task")}
    print("\nfast vs standard, same states (C0, 84x84, 11 images per task)")
    print(f"{'task':>18} | {'mean |diff|':>11} {'PSNR dB':>8} {'px off >16':>10}")
    for t, d in pixels.items():
        print(f"{t:>18} | {d['mean_abs']:11.2f} {d['psnr_db']:8.1f} {d['share_off_by_16']:10.3f}")
    sky = skybox_cost(args.task)
    print(f"\nbackground on the skybox, one C2 view (fast): ray-sampled composite {sky['ours_ms']:.2f} ms, "
          f"DCS's texture upload ({sky['skybox_texture']}) + render {sky['dcs_upload_ms']:.2f} ms "
          f"({sky['dcs_upload_ms'] / sky['ours_ms']:.1f}x)")
    parts = c2_step_parts(args.task)
    print("\none agent step of a lone C2 observer (fast, 84x84), median ms per part: "
          + ", ".join(f"{k} {v:.3f}" for k, v in parts.items()) + f"; sum {sum(parts.values()):.2f}")
    head = rows[0]
    summary = {"skybox": sky, "c2_step_parts_ms": parts, "task": args.task, "image_size": 84,
               "headline": {"observers": head["observers"], "quality": "fast",
                            "core_steps_per_s": head["core"]["steps_per_s"],
                            "core_steps_per_s_best": head["core"]["steps_per_s_best"],
                            "core_steps_per_cpu_s": head["core"]["steps_per_cpu_s"],
                            "node_steps_per_s": head.get("node", {}).get("steps_per_s"),
                            "node_over_core": head.get("node_over_core"),
                            "node_publish_over_world": (head.get("node", {}).get("node_overhead", 0) - 1
                                                        if "node" in head else None),
                            "node_wall_over_world": head.get("node", {}).get("node_wall_over_world"),
                            "node_lockstep_steps_per_s": head.get("node_lockstep", {}).get("steps_per_s")},
               "c2_over_c0": ratios, "fast_vs_standard": pixels, "load_average": os.getloadavg(), "rows": rows}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
