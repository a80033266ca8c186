"""Speed of one VIBR-SAC update at batch 128 (the paper's networks: 4 convs of 32 filters,
hidden 512, feature 50, 84x84 frame stacks of 3), K = 1 and K = 2 views, fp32 and bf16,
beside the device's matmul and conv peaks in fp32 and bf16 measured in the same run.
``--scale cpu`` times train's CPU scale instead (64x64, 16 filters, batch 64); ``--image-size``,
``--num-filters`` and ``--batch`` any other.

Each run's throughput is reported as a share of its own precision's peaks (matmul: 2048^2;
conv: the encoder's stride-1 layer, 3x3 F->F on the first conv's output maps (41x41 at 84 px),
batch 256, channels-last, forward). A per-phase breakdown of
one update (default: K = 2 bf16) comes from the PyTorch profiler: the agent names its phases
``vibr::<phase>``; on CUDA each phase ends with a device synchronization, so its wall time is
its kernels' time. Times are the best of --reps updates after --warmup (the least disturbed
by other processes on a shared machine; medians are in the JSON too). The bf16 check runs
--loss-updates updates in fp32 and in bf16 from the same initial weights on the same
batches and compares the mean losses.

``algo_ms``: ms per K = 2 update of vibr and the representation baselines curl, spr, dbc
(--algo-precision, default bf16), timed in rounds of one update of each, so that a shared
machine's load falls on all of them alike; ``algo_x_vibr`` their ratios to vibr's.

Prints the tables, then (last line) JSON: K2_bf16_ms, K2_bf16_gflops, bf16_matmul_gflops,
bf16_conv_gflops, fp32_*, each run's *_matmul_share and *_conv_share, phase_ms, algo_ms, and more.

    python benchmarks/update_speed.py                    # full run
    python benchmarks/update_speed.py --device cuda      # the same on a GPU
    python benchmarks/update_speed.py --loss-updates 0   # timings only
    python benchmarks/update_speed.py --runs K1 K2 --profile-run K2 --loss-updates 0
    python benchmarks/update_speed.py --runs --profile-run none --loss-updates 0 --algo-precision fp32  # algo_ms
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import time
from typing import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

from vibr_learner.agent import VIBRSAC, AgentConfig
from vibr_learner.training.presets import CPU_SCALE, PRESETS

OBS = (9, 84, 84)  # main() sets OBS and NETWORK from --scale, --image-size and --num-filters
NETWORK: dict[str, float] = {"num_filters": 32}
ACTION_DIM = 6  # walker / cheetah
RUNS = {"K1": (1, "fp32"), "K2": (2, "fp32"), "K2_bf16": (2, "bf16")}
ALGOS = ("vibr", "curl", "spr", "dbc")  # vibr and the representation baselines, for algo_ms
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}
# The phases the agent names (agent.sac), in update order, and what each holds.
PHASES = {
    "augment": "to device, random shift, uint8 -> conv dtype and channels-last",
    "target": "next_obs conv (no grad), actor sample, target critic",
    "encoder_forward": "obs conv stack (with grad)",
    "critic_forward": "critic trunk, Q heads, objective loss",
    "critic_backward": "Q heads and trunk backward",
    "encoder_backward": "conv stack backward (input and weight gradients)",
    "actor": "actor forward and backward, critic heads on its action",
    "temperature": "alpha loss and backward",
    "optimizer": "gradient norm, fused Adam steps (critic, actor, alpha)",
    "ema": "target critic EMA",
    "metrics": "one device-to-host copy of the metrics",
}


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def best_seconds(fn: Callable[[], object], device: torch.device, reps: int, budget_s: float = 3.0) -> float:
    """Best of `reps` timed calls after one untimed, fewer once `budget_s` is spent (a CPU
    without native bf16 takes seconds per call)."""
    fn()
    synchronize(device)
    best, spent = float("inf"), 0.0
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        synchronize(device)
        elapsed = time.perf_counter() - start
        best, spent = min(best, elapsed), spent + elapsed
        if spent > budget_s:
            break
    return best


def matmul_gflops(device: torch.device, dtype: torch.dtype, n: int = 2048, reps: int = 5) -> float:
    """Best square-matmul throughput as nn.Linear computes it (x @ W^T), GFLOP/s. (On a CPU
    without native bf16, a plain bf16 `a @ b` takes a generic kernel ~40x slower still.)"""
    a, b = torch.randn(n, n, device=device).to(dtype), torch.randn(n, n, device=device).to(dtype)
    return 2 * n**3 / best_seconds(lambda: torch.nn.functional.linear(a, b), device, reps) / 1e9


def conv_gflops(device: torch.device, dtype: torch.dtype, reps: int = 3) -> float:
    """Best forward throughput of the encoder's typical layer (3x3, F->F stride 1 on the first
    conv's output maps, batch 256, channels-last), GFLOP/s."""
    f, side = NETWORK["num_filters"], (OBS[1] - 3) // 2 + 1
    x = torch.randn(256, f, side, side, device=device).to(dtype, memory_format=torch.channels_last)
    w = torch.randn(f, f, 3, 3, device=device).to(dtype, memory_format=torch.channels_last)
    flops = 2 * 256 * f * f * 9 * (side - 2) ** 2
    with torch.no_grad():
        return flops / best_seconds(lambda: torch.nn.functional.conv2d(x, w), device, reps) / 1e9


def peaks(device: torch.device) -> dict[str, float]:
    return {f"{p}_{kind}_gflops": fn(device, dtype) for p, dtype in DTYPES.items()
            for kind, fn in (("matmul", matmul_gflops), ("conv", conv_gflops))}


def describe(device: torch.device) -> str:
    if device.type == "cuda":
        return f"CUDA {torch.cuda.get_device_name(device)}"
    native = torch.ops.mkldnn._is_mkldnn_bf16_supported()
    return (f"CPU, {torch.backends.cpu.get_cpu_capability()} kernels, oneDNN bf16 "
            f"{'native (AVX512-BF16/AMX)' if native else 'NOT native: bf16 runs on generic kernels'}")


def make_batch(batch_size: int, num_views: int, seed: int, device: torch.device) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    batch = {
        "obs": torch.randint(0, 256, (batch_size, num_views, *OBS), dtype=torch.uint8, generator=g),
        "next_obs": torch.randint(0, 256, (batch_size, num_views, *OBS), dtype=torch.uint8, generator=g),
        "action": torch.rand(batch_size, ACTION_DIM, generator=g) * 2 - 1,
        "reward": torch.rand(batch_size, generator=g),
        "discount": torch.ones(batch_size),
    }
    return {k: v.to(device) for k, v in batch.items()}


def make_agent(num_views: int, precision: str, device: torch.device) -> VIBRSAC:
    return VIBRSAC(OBS, ACTION_DIM, num_views, AgentConfig(precision=precision, **NETWORK), device)


def update_flops(num_views: int, batch_size: int, device: torch.device) -> float:
    """FLOPs of one update (convs and matmuls, forward and backward), counted by torch."""
    agent = make_agent(num_views, "fp32", device)
    agent.encoder.fused_inference = False  # the counter does not see oneDNN's fused conv
    batch = make_batch(batch_size, num_views, 0, device)
    with FlopCounterMode(display=False) as counter:
        agent.update(batch)
    return float(counter.get_total_flops())


def time_updates(num_views: int, precision: str, batch_size: int, warmup: int, reps: int,
                 device: torch.device) -> dict[str, float]:
    agent = make_agent(num_views, precision, device)
    batch = make_batch(batch_size, num_views, 0, device)
    for _ in range(warmup):
        agent.update(batch)
    wall, cpu = [], []
    for _ in range(reps):
        synchronize(device)
        c0, w0 = time.process_time(), time.perf_counter()
        agent.update(batch)  # ends with the metrics' copy to the host: synchronized
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"best_s": min(wall), "median_s": statistics.median(wall), "cpu_s": statistics.median(cpu)}


def algo_batch(agent: VIBRSAC, batch_size: int, seed: int, device: torch.device) -> dict[str, torch.Tensor]:
    """make_batch, plus the replay's future sequences when the algo asks for them (spr)."""
    batch = make_batch(batch_size, agent.num_views, seed, device)
    n = agent.future_steps
    if n:
        g = torch.Generator().manual_seed(seed + 1)
        future = {"future_obs": torch.randint(0, 256, (batch_size, n, agent.num_views, *OBS), dtype=torch.uint8,
                                              generator=g),
                  "future_action": torch.rand(batch_size, n, ACTION_DIM, generator=g) * 2 - 1,
                  "future_valid": torch.ones(batch_size, n, dtype=torch.bool)}
        batch |= {k: v.to(device) for k, v in future.items()}
    return batch


def time_algos(algos: list[str], precision: str, batch_size: int, warmup: int, reps: int,
               device: torch.device) -> dict[str, dict[str, float]]:
    """Best and median wall seconds and least process CPU seconds per K = 2 update of each
    algo; each round runs one update of every algo, so that the load of a shared machine
    changes for all of them alike."""
    agents = {algo: VIBRSAC(OBS, ACTION_DIM, 2, AgentConfig(algo=algo, precision=precision, **NETWORK), device)
              for algo in algos}
    batches = {algo: algo_batch(agent, batch_size, 0, device) for algo, agent in agents.items()}
    for algo, agent in agents.items():
        for _ in range(warmup):
            agent.update(batches[algo])
    wall: dict[str, list[float]] = collections.defaultdict(list)
    cpu: dict[str, list[float]] = collections.defaultdict(list)
    for _ in range(reps):
        for algo, agent in agents.items():
            synchronize(device)
            c0, w0 = time.process_time(), time.perf_counter()
            agent.update(batches[algo])  # ends with the metrics' copy to the host: synchronized
            wall[algo].append(time.perf_counter() - w0)
            cpu[algo].append(time.process_time() - c0)
    return {algo: {"best_s": min(wall[algo]), "median_s": statistics.median(wall[algo]), "cpu_s": min(cpu[algo])}
            for algo in algos}


def _phase_of(event) -> str | None:
    """The ``vibr::`` phase an op ran in (its nearest labelled ancestor)."""
    parent = event.cpu_parent
    while parent is not None:
        if parent.name.startswith("vibr::"):
            return parent.name[len("vibr::"):]
        parent = parent.cpu_parent
    return None


def phase_breakdown(num_views: int, precision: str, batch_size: int, warmup: int, updates: int,
                    device: torch.device) -> dict[str, dict]:
    """Per-phase wall ms of one update (mean over `updates` profiled updates), and each
    phase's costliest op by self time."""
    agent = make_agent(num_views, precision, device)
    agent.synchronize_phases = True
    batch = make_batch(batch_size, num_views, 0, device)
    for _ in range(warmup):
        agent.update(batch)
    activities = [torch.profiler.ProfilerActivity.CPU]
    if device.type == "cuda":
        activities.append(torch.profiler.ProfilerActivity.CUDA)
    synchronize(device)
    start = time.perf_counter()
    with torch.profiler.profile(activities=activities) as prof:
        for _ in range(updates):
            with torch.profiler.record_function("vibr_update"):
                agent.update(batch)
    wall = (time.perf_counter() - start) / updates
    events = prof.events()
    phase_us: dict[str, float] = collections.defaultdict(float)
    op_us: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    update_us = 0.0
    for event in events:
        if event.name.startswith("vibr::"):
            phase_us[event.name[len("vibr::"):]] += event.cpu_time_total
        elif event.name == "vibr_update":
            update_us += event.cpu_time_total
        elif event.name.startswith("aten::") or "::" in event.name:
            phase = _phase_of(event)
            if phase is not None:
                op_us[phase][event.name] += event.self_cpu_time_total
    rows = {}
    for phase in [*PHASES, *(p for p in phase_us if p not in PHASES)]:
        if phase not in phase_us:
            continue
        top = op_us[phase].most_common(1)
        rows[phase] = {"ms": phase_us[phase] / updates / 1e3,
                       "top_op": f"{top[0][0]} {top[0][1] / updates / 1e3:.0f} ms" if top else ""}
    tagged = sum(r["ms"] for r in rows.values())
    rows["untagged"] = {"ms": max(update_us / updates / 1e3 - tagged, 0.0), "top_op": "Python, checks"}
    return {"rows": rows, "update_ms": update_us / updates / 1e3, "wall_ms": wall * 1e3}


def loss_agreement(num_views: int, batch_size: int, updates: int, device: torch.device) -> dict[str, float]:
    """Mean losses over `updates` updates, fp32 vs bf16, same initial weights and batches."""
    means = {}
    for precision in ("fp32", "bf16"):
        agent = make_agent(num_views, precision, device)
        history = [agent.update(make_batch(batch_size, num_views, 1000 + i, device)) for i in range(updates)]
        means[precision] = {k: statistics.fmean(h[k] for h in history) for k in ("critic_loss", "actor_loss")}
    return {
        f"{k}_rel_diff": abs(means["bf16"][k] - means["fp32"][k]) / abs(means["fp32"][k])
        for k in ("critic_loss", "actor_loss")
    } | {f"{p}_{k}": v for p, m in means.items() for k, v in m.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--scale", default="paper", choices=("paper", "cpu"),
                        help="paper: 84 px, 32 filters, batch 128; cpu: train's cpu preset (64 px, 16 filters, 64)")
    parser.add_argument("--image-size", type=int, default=0, help="image side (0: the scale's)")
    parser.add_argument("--num-filters", type=int, default=0, help="conv filters (0: the scale's)")
    parser.add_argument("--batch", type=int, default=0, help="transitions per update (0: the scale's)")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", nargs="*", default=list(RUNS), choices=list(RUNS), help="none: only algo_ms")
    parser.add_argument("--profile-run", default="K2_bf16", choices=[*RUNS, "none"],
                        help="the run whose update is broken down by phase")
    parser.add_argument("--profile-updates", type=int, default=2)
    parser.add_argument("--loss-updates", type=int, default=100)
    parser.add_argument("--algos", nargs="*", default=list(ALGOS), choices=list(ALGOS),
                        help="algos of algo_ms, K = 2 (none: skip it)")
    parser.add_argument("--algo-precision", default="bf16", choices=list(DTYPES))
    args = parser.parse_args()
    global OBS
    scale = {"image_size": 84, "agent.num_filters": 32, "batch_size": 128} if args.scale == "paper" else PRESETS["cpu"]
    OBS = (9, args.image_size or scale["image_size"], args.image_size or scale["image_size"])
    if args.scale == "cpu":  # the scale's agent: its heads' width and clipping too, not only its filters
        NETWORK.update({k.split(".", 1)[1]: v for k, v in CPU_SCALE.items() if k.startswith("agent.")})
    NETWORK["num_filters"] = args.num_filters or scale["agent.num_filters"]
    hidden = AgentConfig(**NETWORK).hidden_dim  # the agent's default where the scale sets none
    args.batch = args.batch or scale["batch_size"]
    device = torch.device(args.device)
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()[0]

    peak = peaks(device)
    views = {RUNS[name][0] for name in [*args.runs, args.profile_run] if name in RUNS}
    flops = {k: update_flops(k, args.batch, device) for k in sorted(views)}
    results = {name: time_updates(*RUNS[name], args.batch, args.warmup, args.reps, device) for name in args.runs}
    algo_results = time_algos(args.algos, args.algo_precision, args.batch, args.warmup, args.reps, device)
    breakdown = None
    if args.profile_run != "none":
        breakdown = phase_breakdown(*RUNS[args.profile_run], args.batch, 1, args.profile_updates, device)
    peak_after = peaks(device)  # the machine may be shared: bracket the timings
    load_after = os.getloadavg()[0]

    print(f"{describe(device)}; threads={args.threads} batch={args.batch} images {OBS[1]} px, "
          f"{NETWORK['num_filters']} filters, hidden {hidden}; best of {args.reps} after "
          f"{args.warmup} warm-up updates; load average {load_before:.1f} before, {load_after:.1f} after")
    print("peaks (GFLOP/s, before / after):  " + ",  ".join(
        f"{name[:-7].replace('_', ' ')} {peak[name]:.0f} / {peak_after[name]:.0f}" for name in peak))
    print(f"{'run':8} {'GFLOP':>7} {'best ms':>9} {'median ms':>10} {'cpu s':>7} {'GFLOP/s':>8} "
          f"{'% matmul':>9} {'% conv':>7}   (shares of the same precision's peaks, before)")
    summary: dict[str, object] = {}
    for name in args.runs:
        k, precision = RUNS[name]
        r = results[name]
        achieved = flops[k] / r["best_s"] / 1e9
        matmul_share = achieved / peak[f"{precision}_matmul_gflops"]
        conv_share = achieved / peak[f"{precision}_conv_gflops"]
        print(f"{name:8} {flops[k] / 1e9:7.1f} {r['best_s'] * 1e3:9.0f} {r['median_s'] * 1e3:10.0f} "
              f"{r['cpu_s']:7.2f} {achieved:8.0f} {100 * matmul_share:8.0f}% {100 * conv_share:6.0f}%")
        summary |= {f"{name}_ms": round(r["best_s"] * 1e3, 1), f"{name}_median_ms": round(r["median_s"] * 1e3, 1),
                    f"{name}_cpu_ms": round(r["cpu_s"] * 1e3, 1), f"{name}_gflops": round(achieved, 1),
                    f"{name}_gflop_per_update": round(flops[k] / 1e9, 2),
                    f"{name}_matmul_share": round(matmul_share, 3), f"{name}_conv_share": round(conv_share, 3)}
    if breakdown is not None:
        k, _ = RUNS[args.profile_run]
        total = breakdown["update_ms"]
        print(f"\nphases of one {args.profile_run} update (PyTorch profiler, mean of {args.profile_updates}; "
              f"{total:.0f} ms profiled, {breakdown['wall_ms']:.0f} ms wall, "
              f"{flops[k] / 1e9 / (total / 1e3):.0f} GFLOP/s)")
        print(f"| {'phase':16} | {'ms':>7} | {'%':>5} | costliest op | what |")
        print(f"|{'-' * 18}|{'-' * 9}|{'-' * 7}|---|---|")
        for phase, row in breakdown["rows"].items():
            print(f"| {phase:16} | {row['ms']:7.1f} | {100 * row['ms'] / total:5.1f} | {row['top_op']} | "
                  f"{PHASES.get(phase, '')} |")
        summary["phase_run"] = args.profile_run
        summary["phase_ms"] = {p: round(r["ms"], 1) for p, r in breakdown["rows"].items()}
    if algo_results:
        base = algo_results.get("vibr", next(iter(algo_results.values())))
        print(f"\nK=2 {args.algo_precision}, one update of each algo per round, best of {args.reps}:")
        print(f"{'algo':6} {'best ms':>9} {'median ms':>10} {'cpu s':>7} {'x vibr':>7} {'x vibr cpu':>11}")
        for algo, r in algo_results.items():
            print(f"{algo:6} {r['best_s'] * 1e3:9.0f} {r['median_s'] * 1e3:10.0f} {r['cpu_s']:7.2f} "
                  f"{r['best_s'] / base['best_s']:7.2f} {r['cpu_s'] / base['cpu_s']:11.2f}")
        summary |= {"algo_ms": {a: round(r["best_s"] * 1e3, 1) for a, r in algo_results.items()},
                    "algo_median_ms": {a: round(r["median_s"] * 1e3, 1) for a, r in algo_results.items()},
                    "algo_cpu_ms": {a: round(r["cpu_s"] * 1e3, 1) for a, r in algo_results.items()},
                    "algo_x_vibr": {a: round(r["best_s"] / base["best_s"], 3) for a, r in algo_results.items()},
                    "algo_precision": args.algo_precision}
    if args.loss_updates > 0:
        agreement = loss_agreement(2, args.batch, args.loss_updates, device)
        print(f"\nbf16 vs fp32 over {args.loss_updates} updates (same init, same batches): "
              f"critic loss {agreement['fp32_critic_loss']:.4f} vs {agreement['bf16_critic_loss']:.4f} "
              f"({100 * agreement['critic_loss_rel_diff']:.2f}%), actor loss {agreement['fp32_actor_loss']:.4f} vs "
              f"{agreement['bf16_actor_loss']:.4f} ({100 * agreement['actor_loss_rel_diff']:.2f}%)")
        summary |= {f"bf16_{k}": round(v, 5) for k, v in agreement.items()}
    summary |= {name: round(v, 1) for name, v in peak.items()}
    summary |= {f"{name[:-7]}_after_gflops": round(v, 1) for name, v in peak_after.items()}
    summary |= {"device": describe(device), "threads": args.threads, "batch": args.batch, "image_size": OBS[1],
                "num_filters": NETWORK["num_filters"], "hidden_dim": hidden,
                "load_average": round(load_before, 2), "load_average_after": round(load_after, 2)}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
