"""Stand-in hosts for DDS across machines: one network namespace per host, each joined by a veth
pair to a bridge that lives in a namespace of its own, with addresses only inside them.

Nothing touches this machine's interfaces: every interface is made inside a namespace of ours
(``ip -n BRIDGE link add ... peer name eth0 netns HOST``), and deleting the namespaces deletes
them all. Namespace names carry the process id and a random tag, so pytest-xdist workers and
runs side by side never meet. Inside, DDS discovers over the SUBNET range, UDP only (shared
memory would join the processes past the network); ``env`` gives a process those variables.
Used by tests/test_hosts.py and benchmarks/hosts.py.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
from pathlib import Path

SUBNET = "10.47.0"  # /24, inside our namespaces only


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def unavailable() -> str | None:
    """Why namespaces cannot be made here (no privilege, no ``ip``), or None when they can."""
    name = f"v47probe{os.getpid()}{random.randrange(16**4):04x}"
    try:
        made = _ip("netns", "add", name, check=False)
    except FileNotFoundError:
        return "the ip command (iproute2) is missing"
    if made.returncode != 0:
        return f"cannot make a network namespace ({made.stderr.strip() or 'ip netns add failed'}; needs root)"
    _ip("netns", "del", name, check=False)
    return None


class HostNetwork:
    """``hosts`` namespaces on one bridge; ``close()`` removes everything (call it in a finalizer).

    Host ``k`` has ``eth0`` at ``10.47.0.<k+1>/24``; its port on the bridge is ``p<k>`` in the
    bridge's namespace: ``cut``/``restore`` set that port down/up, as a pulled cable or a switch
    port that fails, so the host's own address and routes stay as they were."""

    def __init__(self, hosts: list[str]) -> None:
        self.hosts = list(hosts)
        tag = f"v47-{os.getpid()}-{random.randrange(16**4):04x}"
        self.bridge = f"{tag}-br"
        self.namespaces = {host: f"{tag}-{host}" for host in self.hosts}
        self._made: list[str] = []
        try:
            self._make()
        except BaseException:
            self.close()
            raise

    def _make(self) -> None:
        _ip("netns", "add", self.bridge)
        self._made.append(self.bridge)
        _ip("-n", self.bridge, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")  # multicast floods
        _ip("-n", self.bridge, "link", "set", "br0", "up")
        for k, host in enumerate(self.hosts):
            ns = self.namespaces[host]
            _ip("netns", "add", ns)
            self._made.append(ns)
            _ip("-n", self.bridge, "link", "add", f"p{k}", "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("-n", self.bridge, "link", "set", f"p{k}", "master", "br0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "addr", "add", f"{self.address(host)}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")  # discovery's multicast goes out on eth0

    def address(self, host: str) -> str:
        return f"{SUBNET}.{self.hosts.index(host) + 1}"

    def env(self, base: dict[str, str]) -> dict[str, str]:
        """``base`` (its ROS_DOMAIN_ID) with discovery over the subnet, UDP only."""
        env = dict(base, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
                   MUJOCO_GL="egl")
        for name in ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY"):
            env.pop(name, None)
        return env

    def command(self, host: str, args: list[str]) -> list[str]:
        """``args`` run on ``host``."""
        return ["ip", "netns", "exec", self.namespaces[host], *args]

    def cut(self, host: str) -> None:
        _ip("-n", self.bridge, "link", "set", f"p{self.hosts.index(host)}", "down")

    def restore(self, host: str) -> None:
        _ip("-n", self.bridge, "link", "set", f"p{self.hosts.index(host)}", "up")

    def shape(self, rate: str | None) -> None:
        """Every link at ``rate`` (``tc`` tbf, e.g. ``100mbit``) both ways; None: unshaped."""
        for k, host in enumerate(self.hosts):
            for ns, dev in ((self.namespaces[host], "eth0"), (self.bridge, f"p{k}")):
                if rate is None:
                    subprocess.run(["tc", "-n", ns, "qdisc", "del", "dev", dev, "root"], capture_output=True)
                else:
                    subprocess.run(["tc", "-n", ns, "qdisc", "replace", "dev", dev, "root", "tbf", "rate", rate,
                                    "burst", "64kb", "latency", "100ms"], capture_output=True, text=True,
                                   check=True)

    def netem(self, args: list[str]) -> str | None:
        """Adds ``tc netem ARGS`` on every host's eth0; the error when the kernel lacks netem."""
        for host in self.hosts:
            done = subprocess.run(["tc", "-n", self.namespaces[host], "qdisc", "replace", "dev", "eth0", "root",
                                   "netem", *args], capture_output=True, text=True)
            if done.returncode != 0:
                return done.stderr.strip() or f"tc netem exited with {done.returncode}"
        return None

    def counters(self, host: str) -> tuple[int, int]:
        """Bytes ``host`` received and sent on its eth0 so far."""
        out = _ip("-n", self.namespaces[host], "-j", "-s", "link", "show", "eth0").stdout
        stats = json.loads(out)[0]["stats64"]
        return int(stats["rx"]["bytes"]), int(stats["tx"]["bytes"])

    def close(self) -> None:
        """Deletes the namespaces, and with them every interface in them."""
        for ns in reversed(self._made):
            _ip("netns", "del", ns, check=False)
        self._made = []

    def __enter__(self) -> HostNetwork:
        return self

    def __exit__(self, *_) -> None:
        self.close()


def leftovers() -> list[str]:
    """Namespaces of this process still present (none after ``close``)."""
    run = Path("/run/netns")
    return sorted(p.name for p in run.glob(f"v47-{os.getpid()}-*")) if run.exists() else []
