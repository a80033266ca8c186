"""How many CPU threads torch's updates get, chosen from what the machine offers now.

Two intra-op threads on a 2-core machine are fastest while nothing else runs, and many times
slower as soon as a third busy thread does (another terminal's job, the simulator's renderer,
the test suite): each parallel region ends at a barrier where one thread spins for the other,
which the scheduler has taken off its core. Three things keep the speed:

- ``prepare_openmp`` (called when ``vibr_learner`` is imported, before torch loads OpenMP)
  bounds that spin (``GOMP_SPINCOUNT``), so a descheduled partner costs microseconds rather
  than a scheduler slice;
- ``usable_cpus`` is the ceiling: the CPUs this process may run on (affinity) and its cgroup's
  CPU quota, not the machine's core count;
- ``ThreadGovernor`` times the updates themselves and now and then tries a neighbouring thread
  count for a few of them, keeping whichever is faster: fewer threads when others compete,
  more when they have gone. A user's explicit ``--threads`` / ``num_threads`` switches it off.

A node that commands actuators wants its few milliseconds per frame now, not after a busy
neighbour's slice: ``realtime_threads`` puts the process's threads on SCHED_FIFO where the
system permits it, as ros2_control's controller_manager does.
"""

from __future__ import annotations

import collections
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

# Spin iterations before a waiting OpenMP thread sleeps (libgomp's default is 300000, about a
# millisecond of a busy core at every barrier). benchmarks/train_loop.py --beside measures it.
SPIN_COUNT = "3000"
CGROUP_ROOT = Path("/sys/fs/cgroup")


def prepare_openmp(environ: dict[str, str] | None = None) -> bool:
    """Sets a bounded OpenMP spin unless the user chose a wait policy; returns whether it did.

    Effective only before torch is imported (libgomp reads it once, when it loads)."""
    environ = os.environ if environ is None else environ
    if "torch" in sys.modules or "OMP_WAIT_POLICY" in environ or "GOMP_SPINCOUNT" in environ:
        return False
    environ["GOMP_SPINCOUNT"] = SPIN_COUNT
    return True


def native_bf16(cpuinfo: Path = Path("/proc/cpuinfo")) -> bool:
    """Whether the CPU computes bf16 natively (AVX512-BF16 or AMX), where oneDNN's bf16 convs are
    fast; elsewhere they run on generic kernels, several times slower than fp32."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return "avx512_bf16" in flags or "amx_bf16" in flags


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU as results name their machine: model name, family and model (which tell apart the
    CPUs one cloud model name covers: Zen 3, Zen 4, Zen 5), its native bf16 and the cores, e.g.
    "AMD EPYC (family 26, model 2, bf16), 2 cores"; elsewhere the machine type."""
    try:
        fields: dict[str, str] = {}
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())  # the first processor's
    except OSError:
        fields = {}
    if "model name" not in fields:
        return f"{platform.machine()}, {os.cpu_count()} cores"
    detail = [f"family {fields['cpu family']}" if "cpu family" in fields else "",
              f"model {fields['model']}" if "model" in fields else "", "bf16" if native_bf16(cpuinfo) else ""]
    return f"{fields['model name']} ({', '.join(d for d in detail if d)}), {os.cpu_count()} cores"


def cgroup_cpu_quota(root: Path = CGROUP_ROOT) -> float | None:
    """The CPUs' worth of time the cgroup allows (cgroup v2 ``cpu.max``, v1 ``cfs_quota_us``), None if unlimited."""
    try:
        quota, period = (root / "cpu.max").read_text().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        pass
    try:
        quota = int((root / "cpu" / "cpu.cfs_quota_us").read_text())
        period = int((root / "cpu" / "cpu.cfs_period_us").read_text())
        return None if quota <= 0 or period <= 0 else quota / period
    except (OSError, ValueError):
        return None


def usable_cpus(root: Path = CGROUP_ROOT) -> int:
    """The CPUs this process can keep busy: its affinity, capped by its cgroup's quota (whole CPUs, at least 1)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    quota = cgroup_cpu_quota(root)
    if quota is not None:
        cpus = min(cpus, max(1, math.floor(quota + 1e-9)))
    return max(1, cpus)


def thread_ladder(max_threads: int) -> list[int]:
    """The thread counts the governor moves between: 1, 2, 4, ... and ``max_threads``."""
    counts, n = [], 1
    while n < max_threads:
        counts.append(n)
        n *= 2
    return [*counts, max_threads]


class ThreadGovernor:
    """Keeps the thread count whose recent work units (updates) were fastest.

    Each unit's wall time is recorded at the current count. Every ``probe_every_s`` (doubling,
    up to ``max_probe_every_s``, while probes keep losing; back to the base once the current
    count's times change by more than ``shift``) it runs ``probe_units`` units at a
    neighbouring count, the first of them a warm-up not counted, and moves there if their
    median is faster than the current count's recent median by more than ``margin``."""

    def __init__(self, max_threads: int, set_threads: Callable[[int], None], *, probe_every_s: float = 15.0,
                 max_probe_every_s: float = 60.0, probe_units: int = 5, window: int = 15, margin: float = 0.1,
                 shift: float = 0.3, clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], None] | None = None) -> None:
        self.ladder = thread_ladder(max(1, max_threads))
        self._set = set_threads
        self._clock = clock
        self._log = log
        self.base_probe_every_s, self.max_probe_every_s = probe_every_s, max_probe_every_s
        self.probe_every_s = probe_every_s
        self.probe_units, self.margin, self.shift = probe_units, margin, shift
        self.index = len(self.ladder) - 1  # start from the most threads: a quiet machine's best
        self.recent: collections.deque[float] = collections.deque(maxlen=window)
        self._reference: float | None = None  # the current count's median when it was last judged
        self._probe: int | None = None  # the ladder index being probed
        self._probe_times: list[float] = []
        self._next_probe = clock() + probe_every_s
        self._toward_fewer = True  # which neighbour the next probe tries first
        self.switches = 0
        self._set(self.threads)

    @property
    def threads(self) -> int:
        """The thread count in force now (the probed one during a probe)."""
        return self.ladder[self.index if self._probe is None else self._probe]

    @contextmanager
    def unit(self) -> Iterator[None]:
        """Times the block as one unit of work at the current thread count."""
        started = self._clock()
        yield
        self.record(self._clock() - started)

    def record(self, seconds: float) -> None:
        """One unit took ``seconds`` at ``threads``."""
        if self._probe is not None:
            self._probe_times.append(seconds)
            if len(self._probe_times) > self.probe_units:
                self._judge()
            return
        self.recent.append(seconds)
        if len(self.recent) < self.recent.maxlen:
            return
        current = statistics.median(self.recent)
        if self._reference is None:
            self._reference = current
        elif abs(current - self._reference) > self.shift * self._reference:
            self._reference, self.probe_every_s = current, self.base_probe_every_s
            self._next_probe = self._clock()  # the machine changed: look again now
        if self._clock() >= self._next_probe:
            self._start_probe()

    def _start_probe(self) -> None:
        neighbours = [i for i in (self.index - 1, self.index + 1) if 0 <= i < len(self.ladder)]
        if not neighbours:
            self._next_probe = math.inf  # one thread only: nothing to choose
            return
        if not self._toward_fewer:
            neighbours.reverse()
        self._toward_fewer = not self._toward_fewer
        self._probe, self._probe_times = neighbours[0], []
        self._set(self.threads)

    def _judge(self) -> None:
        probed = statistics.median(self._probe_times[1:])  # the first unit wakes the new threads
        current = statistics.median(self.recent)
        if probed < (1.0 - self.margin) * current:
            old = self.ladder[self.index]
            self.index, self.switches = self._probe, self.switches + 1
            self.recent.clear()
            self.recent.extend(self._probe_times[1:])
            self._reference, self.probe_every_s = None, self.base_probe_every_s
            if self._log:
                self._log(f"cpu threads: {old} -> {self.ladder[self.index]} "
                          f"({current * 1e3:.0f} -> {probed * 1e3:.0f} ms a unit)")
        else:
            self.probe_every_s = min(2.0 * self.probe_every_s, self.max_probe_every_s)
        self._probe = None
        self._set(self.threads)
        self._next_probe = self._clock() + self.probe_every_s


def torch_governor(threads: int, log: Callable[[str], None] | None = None) -> ThreadGovernor | None:
    """The process's torch threads: ``threads`` fixed when given (> 0), else a governor over
    ``usable_cpus()`` (None when only one CPU is usable: nothing to choose)."""
    import torch

    if threads > 0:
        torch.set_num_threads(threads)
        return None
    cpus = usable_cpus()
    if cpus == 1:
        torch.set_num_threads(1)
        return None
    return ThreadGovernor(cpus, torch.set_num_threads, log=log)


def realtime_threads(priority: int) -> tuple[int, str | None]:
    """Puts every thread of this process on SCHED_FIFO at ``priority`` (1-99; threads made later
    by them inherit it). Returns how many threads it moved and, where the system refused (no
    root, CAP_SYS_NICE or rtprio limit), why; ``priority`` 0 does nothing."""
    if priority <= 0:
        return 0, None
    if not hasattr(os, "sched_setscheduler"):
        return 0, "this platform has no SCHED_FIFO"
    moved = 0
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            moved += 1
        except PermissionError:
            return moved, ("the system does not permit SCHED_FIFO (run as root, grant CAP_SYS_NICE, or raise the "
                           "rtprio limit in /etc/security/limits.conf)")
        except ProcessLookupError:
            continue  # a thread that has ended meanwhile
    return moved, None
