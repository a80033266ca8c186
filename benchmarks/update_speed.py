"""Speed of one VIBR-SAC update at batch 128 (the paper's networks), K = 1 and K = 2 views,
fp32 and bf16, beside the machine's fp32 matmul throughput measured in the same run.

Prints a table, then (last line) JSON with K1_ms, K2_ms, K2_bf16_ms, matmul_gflops and
more (medians, process CPU time per update, the load average). Times are the best of --reps updates after --warmup (the best is the least disturbed
by other processes on a shared machine; medians are in the JSON too). The bf16 check runs
--loss-updates updates in fp32 and in bf16 from the same initial weights on the same
batches and compares the mean losses.

    python benchmarks/update_speed.py                    # full run (a few minutes on 2 cores)
    python benchmarks/update_speed.py --loss-updates 0   # timings only
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from vibr_learner.agent import VIBRSAC, AgentConfig

OBS = (9, 84, 84)
ACTION_DIM = 6  # walker / cheetah


def matmul_gflops(n: int = 2048, reps: int = 8) -> float:
    """Best fp32 square-matmul throughput, GFLOP/s."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = min(_timed(lambda: a @ b) for _ in range(reps))
    return 2 * n**3 / best / 1e9


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def make_batch(batch_size: int, num_views: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randint(0, 256, (batch_size, num_views, *OBS), dtype=torch.uint8, generator=g),
        "next_obs": torch.randint(0, 256, (batch_size, num_views, *OBS), dtype=torch.uint8, generator=g),
        "action": torch.rand(batch_size, ACTION_DIM, generator=g) * 2 - 1,
        "reward": torch.rand(batch_size, generator=g),
        "discount": torch.ones(batch_size),
    }


def update_flops(num_views: int, batch_size: int) -> float:
    """FLOPs of one update (convs and matmuls, forward and backward), counted by torch."""
    agent = VIBRSAC(OBS, ACTION_DIM, num_views, AgentConfig(), "cpu")
    agent.encoder.fused_inference = False  # the counter does not see oneDNN's fused conv
    batch = make_batch(batch_size, num_views, 0)
    with FlopCounterMode(display=False) as counter:
        agent.update(batch)
    return float(counter.get_total_flops())


def time_updates(num_views: int, precision: str, batch_size: int, warmup: int, reps: int) -> dict[str, float]:
    agent = VIBRSAC(OBS, ACTION_DIM, num_views, AgentConfig(precision=precision), "cpu")
    batch = make_batch(batch_size, num_views, 0)
    for _ in range(warmup):
        agent.update(batch)
    wall, cpu = [], []
    for _ in range(reps):
        c0, w0 = time.process_time(), time.perf_counter()
        agent.update(batch)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"best_s": min(wall), "median_s": statistics.median(wall), "cpu_s": statistics.median(cpu)}


def loss_agreement(num_views: int, batch_size: int, updates: int) -> dict[str, float]:
    """Mean losses over `updates` updates, fp32 vs bf16, same initial weights and batches."""
    means = {}
    for precision in ("fp32", "bf16"):
        agent = VIBRSAC(OBS, ACTION_DIM, num_views, AgentConfig(precision=precision), "cpu")
        history = [agent.update(make_batch(batch_size, num_views, 1000 + i)) for i in range(updates)]
        means[precision] = {k: statistics.fmean(h[k] for h in history) for k in ("critic_loss", "actor_loss")}
    return {
        f"{k}_rel_diff": abs(means["bf16"][k] - means["fp32"][k]) / abs(means["fp32"][k])
        for k in ("critic_loss", "actor_loss")
    } | {f"{p}_{k}": v for p, m in means.items() for k, v in m.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--loss-updates", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()[0]

    peak = matmul_gflops()
    flops = {k: update_flops(k, args.batch) for k in (1, 2)}
    runs = {
        "K1": (1, "fp32"),
        "K2": (2, "fp32"),
        "K2_bf16": (2, "bf16"),
    }
    results = {name: time_updates(k, p, args.batch, args.warmup, args.reps) for name, (k, p) in runs.items()}
    peak_after = matmul_gflops()  # the machine is shared: bracket the timings

    load_after = os.getloadavg()[0]
    print(f"threads={args.threads} batch={args.batch} best of {args.reps} after {args.warmup} warm-up updates; "
          f"load average {load_before:.1f} before, {load_after:.1f} after (other processes share the CPUs)")
    print(f"fp32 matmul: {peak:.0f} GFLOP/s before, {peak_after:.0f} after")
    print(f"{'run':8} {'GFLOP':>7} {'best ms':>9} {'median ms':>10} {'cpu s':>7} {'GFLOP/s':>8} {'% peak':>7}")
    summary: dict[str, float] = {}
    for name, (k, _) in runs.items():
        r = results[name]
        achieved = flops[k] / r["best_s"] / 1e9
        print(f"{name:8} {flops[k] / 1e9:7.1f} {r['best_s'] * 1e3:9.0f} {r['median_s'] * 1e3:10.0f} "
              f"{r['cpu_s']:7.2f} {achieved:8.0f} {100 * achieved / peak:6.0f}%")
        summary[f"{name}_ms"] = round(r["best_s"] * 1e3, 1)
        summary[f"{name}_median_ms"] = round(r["median_s"] * 1e3, 1)
        summary[f"{name}_cpu_ms"] = round(r["cpu_s"] * 1e3, 1)
        summary[f"{name}_gflops"] = round(achieved, 1)
        summary[f"{name}_gflop_per_update"] = round(flops[k] / 1e9, 2)
    if args.loss_updates > 0:
        agreement = loss_agreement(2, args.batch, args.loss_updates)
        print(f"bf16 vs fp32 over {args.loss_updates} updates (same init, same batches): "
              f"critic loss {agreement['fp32_critic_loss']:.4f} vs {agreement['bf16_critic_loss']:.4f} "
              f"({100 * agreement['critic_loss_rel_diff']:.2f}%), actor loss {agreement['fp32_actor_loss']:.4f} vs "
              f"{agreement['bf16_actor_loss']:.4f} ({100 * agreement['actor_loss_rel_diff']:.2f}%)")
        summary |= {f"bf16_{k}": round(v, 5) for k, v in agreement.items()}
    summary["matmul_gflops"] = round(peak, 1)
    summary["matmul_gflops_after"] = round(peak_after, 1)
    summary["threads"] = args.threads
    summary["load_average"] = round(load_before, 2)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
