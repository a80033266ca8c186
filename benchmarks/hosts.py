"""Training from simulators on other hosts: steps/s over a network against the same two
simulators on loopback, in one run, and the bytes the learner receives and sends per step.

Two ``vibr_sim sim`` nodes (``/sim0``, ``/sim1``) feed ``train --attach sim0 sim1``:

- ``loopback``: all three on this host, LOCALHOST discovery, Fast DDS's default transports
  (shared memory and UDP), as a one-host run goes;
- ``network``: each on a stand-in host of its own (tests/netns.py: a network namespace per host,
  veth pairs to a bridge, 10.47.0.0/24 only there), SUBNET discovery, UDP only;
- ``100mbit``, ``10mbit``: that network with every link shaped (``tc`` tbf, both ways);
- ``netem``: that network with ``tc netem delay`` on every host, where the kernel has netem
  (these machines' does not: "Specified qdisc kind is unknown"; the JSON says why it is left out).

Regimes: ``collect`` (random actions, no updates: nothing hides the network) and ``smoke`` (the
smoke preset's budget and update ratio). The kinds alternate, ``--repeats`` times; the best run of
each counts (the machine may be shared). Bytes per step: the learner host's eth0 counters over
the ``train`` process (start-up, discovery and the connecting reset included), divided by its
steps. Needs root (network namespaces). Prints a table and, last, one JSON line.

    ros_ws/.venv/bin/python benchmarks/hosts.py [--regimes collect smoke] [--repeats 1]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # tests.netns: the stand-in hosts the tests use

from tests.netns import HostNetwork, unavailable  # noqa: E402
from train_loop import TRAIN, settings, train_flags  # noqa: E402
from vibr_interface.dds import free_domain_id  # noqa: E402
from vibr_learner.cpu_threads import cpu_model  # noqa: E402
from vibr_learner.training.config import PRESETS  # noqa: E402

SIM = REPO / "ros_ws" / "install" / "vibr_sim" / "lib" / "vibr_sim" / "sim"
STEPS = 1000  # agent steps per run, over both simulators
NETEM = ["delay", "5ms"]  # each way: a 10 ms round trip


def regime_values(args: argparse.Namespace, regime: str) -> dict:
    values = {**settings(args, "collect"), "steps": STEPS, "initial_steps": STEPS, "replay_capacity": STEPS}
    if regime == "smoke":
        smoke = PRESETS["smoke"]
        values.update(initial_steps=smoke["initial_steps"], updates_per_step=smoke["updates_per_step"],
                      batch_size=smoke["batch_size"])
    return values


class Hosts:
    """The two simulators and where ``train`` runs: on this host (``net`` None) or on stand-in hosts."""

    def __init__(self, net: HostNetwork | None, image_size: int, task: str, log_dir: Path) -> None:
        self.net = net
        base = dict(os.environ, ROS_DOMAIN_ID=str(free_domain_id()), MUJOCO_GL="egl")
        if net is None:
            self.env = dict(base, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
            self.env.pop("ROS_STATIC_PEERS", None)
        else:
            self.env = net.env(base)
        self.sims = [subprocess.Popen(
            [*self.prefix(f"sim{k}"), str(SIM), "--ros-args", "-r", f"__ns:=/sim{k}", "-p", f"task:={task}",
             "-p", f"image_size:={image_size}", "-p", "quality:=fast", "-p", f"seed:={k + 1}"],
            env=self.env, stdout=open(log_dir / f"{'net' if net else 'lo'}-sim{k}.log", "w"),
            stderr=subprocess.STDOUT, start_new_session=True) for k in range(2)]

    def prefix(self, host: str) -> list[str]:
        return [] if self.net is None else self.net.command(host, [])

    def train(self, values: dict, out: Path) -> dict:
        before = self.net.counters("learner") if self.net else (0, 0)
        proc = subprocess.run([*self.prefix("learner"), str(TRAIN), *train_flags(values), "--attach", "sim0", "sim1",
                               "--run-dir", str(out)], env=self.env, capture_output=True, text=True, timeout=1200)
        if proc.returncode != 0:
            raise RuntimeError(f"train exited with {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
        summary = json.loads((out / "summary.json").read_text())
        if self.net:
            after = self.net.counters("learner")
            summary["rx_bytes_per_step"] = (after[0] - before[0]) / summary["steps"]
            summary["tx_bytes_per_step"] = (after[1] - before[1]) / summary["steps"]
        return summary

    def close(self) -> None:
        for proc in self.sims:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for proc in self.sims:
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="cartpole_swingup")
    parser.add_argument("--image-size", type=int, default=0, help="image side (0: the cpu preset's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1, help="alternating runs of each kind; the best counts")
    parser.add_argument("--regimes", nargs="+", default=["collect", "smoke"], choices=["collect", "smoke"])
    args = parser.parse_args(argv)
    why = unavailable()
    if why:
        print(f"hosts: {why}", file=sys.stderr)
        return 2
    image_size = args.image_size or PRESETS["cpu"]["image_size"]
    best: dict[tuple[str, str], dict] = {}
    result: dict[str, object] = {"machine": cpu_model(), "kernel": platform.release()}
    with tempfile.TemporaryDirectory(prefix="hosts_") as tmp, HostNetwork(["learner", "sim0", "sim1"]) as net:
        netem_error = net.netem(NETEM)
        if netem_error is None:
            net.shape(None)  # netem replaced, per run below
        kinds = ["loopback", "network", "100mbit", "10mbit"] + (["netem"] if netem_error is None else [])
        result["netem"] = "used: " + " ".join(NETEM) if netem_error is None else f"left out: {netem_error}"
        loopback = Hosts(None, image_size, args.task, Path(tmp))
        network = Hosts(net, image_size, args.task, Path(tmp))
        try:
            for i in range(args.repeats):
                for regime in args.regimes:
                    for kind in kinds:
                        net.shape(kind if kind.endswith("mbit") else None)
                        if kind == "netem":
                            net.netem(NETEM)
                        hosts = loopback if kind == "loopback" else network
                        summary = hosts.train(regime_values(args, regime), Path(tmp) / f"{regime}-{kind}-{i}")
                        print(f"  {regime} {kind} run {i}: {summary['steps_per_s']:.1f} steps/s", file=sys.stderr,
                              flush=True)
                        if summary["steps_per_s"] > best.get((regime, kind), {"steps_per_s": -1})["steps_per_s"]:
                            best[(regime, kind)] = summary
        finally:
            loopback.close()
            network.close()
    print(f"{'regime':<9}{'network':<10}{'steps/s':>9}{'x loopback':>12}{'updates':>9}{'loop s':>8}"
          f"{'rx KB/step':>12}{'tx KB/step':>12}{'failed':>8}")
    for regime in args.regimes:
        base = best[(regime, "loopback")]["steps_per_s"]
        for kind in kinds:
            s = best[(regime, kind)]
            rx, tx = s.get("rx_bytes_per_step"), s.get("tx_bytes_per_step")
            traffic = f"{rx / 1e3:>12.1f}{tx / 1e3:>12.2f}" if rx is not None else f"{'-':>12}{'-':>12}"
            print(f"{regime:<9}{kind:<10}{s['steps_per_s']:>9.1f}{s['steps_per_s'] / base:>12.3f}{s['updates']:>9}"
                  f"{s['loop_s']:>8.1f}{traffic}{s['failed_episodes']:>8}")
            result[f"{regime}_{kind}"] = {"steps_per_s": s["steps_per_s"],
                                          "x_loopback": round(s["steps_per_s"] / base, 3),
                                          "updates": s["updates"], "failed_episodes": s["failed_episodes"],
                                          **({"rx_bytes_per_step": round(rx), "tx_bytes_per_step": round(tx)}
                                             if rx is not None else {})}
    result["settings"] = {"steps": STEPS, "simulators": 2, "image_size": image_size, "task": args.task,
                          "observers": ["C0", "C2"], "quality": "fast", "repeats": args.repeats,
                          "regimes": {r: {k: regime_values(args, r)[k] for k in ("initial_steps", "updates_per_step",
                                                                                 "batch_size")}
                                      for r in args.regimes}}
    result["load_average"] = list(os.getloadavg())
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
