"""Keeping DDS on this host and off other runs' traffic: loopback discovery and a ROS domain id
that no participant of this host holds. Plain Python (sockets and environment variables), so
that the learner, the benchmarks, the experiments and the tests share one way of picking one.
"""

from __future__ import annotations

import os
import random
import socket
import threading
from collections.abc import Collection, Iterator
from contextlib import contextmanager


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


def free_domain_id(rng: random.Random | None = None, exclude: Collection[int] = ()) -> int:
    """A random ROS_DOMAIN_ID in 101..200, not in ``exclude``, that no participant of this host
    uses now."""
    rng = rng or random.Random()
    candidates = [d for d in range(101, 201) if d not in exclude]
    rng.shuffle(candidates)
    for domain in candidates:
        if not domain_in_use(domain):
            return domain
    raise RuntimeError("no free ROS_DOMAIN_ID in 101..200")


_CLAIMED: set[int] = set()
_CLAIMS = threading.Lock()


@contextmanager
def claimed_domain(rng: random.Random | None = None) -> Iterator[int]:
    """A free domain that no other claim of this process holds, for as long as the block runs.
    Runs that one process starts at once (a grid's jobs) pick before any of them has bound a
    port, so ``free_domain_id`` alone could hand two of them the same domain; processes that
    start apart (another grid, a test) see the ports of the domains already in use."""
    with _CLAIMS:
        domain = free_domain_id(rng, exclude=_CLAIMED)
        _CLAIMED.add(domain)
    try:
        yield domain
    finally:
        with _CLAIMS:
            _CLAIMED.discard(domain)


def isolate_dds() -> str:
    """LOCALHOST discovery and a free domain, unless the user set their own; returns the domain."""
    if not any(os.environ.get(v) for v in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS",
                                             "ROS_LOCALHOST_ONLY")):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if not os.environ.get("ROS_DOMAIN_ID"):
        os.environ["ROS_DOMAIN_ID"] = str(free_domain_id())
    return os.environ["ROS_DOMAIN_ID"]
