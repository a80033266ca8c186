"""The CPU thread choice: the governor's decisions against a model of a shared 2-core machine,
the CPU ceiling from affinity and cgroup files, and OpenMP's spin set before torch loads."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from vibr_learner.cpu_threads import (SPIN_COUNT, ThreadGovernor, cgroup_cpu_quota, prepare_openmp, thread_ladder,
                                      usable_cpus)


class SharedMachine:
    """A unit's time on 2 cores as measured here (benchmarks/update_speed.py --scale cpu): 55 ms
    with 2 threads and 91 ms with 1 when quiet; beside a busy process 2 threads take 140 ms, 1
    thread 86 ms. The clock advances by each unit's time."""

    def __init__(self) -> None:
        self.now, self.busy, self.threads, self.set_calls = 0.0, False, None, []

    def set_threads(self, n: int) -> None:
        self.threads = n
        self.set_calls.append(n)

    def unit_s(self) -> float:
        if self.busy:
            return {1: 0.086, 2: 0.140}[self.threads]
        return {1: 0.091, 2: 0.055}[self.threads]

    def run(self, governor: ThreadGovernor, seconds: float) -> list[int]:
        """Runs units for ``seconds``; the thread count of each."""
        counts = []
        end = self.now + seconds
        while self.now < end:
            counts.append(self.threads)
            with governor.unit():
                self.now += self.unit_s()
        return counts


def make(machine: SharedMachine, **kw) -> ThreadGovernor:
    return ThreadGovernor(2, machine.set_threads, clock=lambda: machine.now, **kw)


def test_quiet_machine_keeps_both_threads_and_probes_less_often():
    machine = SharedMachine()
    governor = make(machine)
    counts = machine.run(governor, 300.0)
    assert governor.threads == 2 and governor.switches == 0
    one_thread = counts.count(1) / len(counts)
    assert 0 < one_thread < 0.01  # the probes' cost: under 1 % of the units
    assert governor.probe_every_s == governor.max_probe_every_s  # every lost probe doubled the interval


def test_busy_neighbour_moves_it_to_one_thread_and_back_when_gone():
    machine = SharedMachine()
    governor = make(machine)
    machine.run(governor, 30.0)
    machine.busy = True
    counts = machine.run(governor, 30.0)
    assert governor.threads == 1
    # the slowdown shows within one window of units and the next probe moves it
    first_single = counts.index(1)
    assert first_single <= governor.recent.maxlen + 1
    assert counts[-50:].count(2) < 10  # only the probes of two threads
    machine.busy = False
    counts = machine.run(governor, 2 * governor.max_probe_every_s + 10.0)
    assert governor.threads == 2 and governor.switches == 2
    assert counts[-50:].count(2) == 50


def test_probe_units_do_not_enter_the_current_counts_times():
    machine = SharedMachine()
    governor = make(machine, probe_every_s=1.0, window=5)
    machine.run(governor, 5.0)
    assert governor.threads == 2
    assert all(t == pytest.approx(0.055) for t in governor.recent)


def test_one_cpu_has_nothing_to_choose():
    calls = []
    governor = ThreadGovernor(1, calls.append, clock=lambda: 0.0)
    for _ in range(100):
        governor.record(0.1)
    assert governor.threads == 1 and calls == [1]


def test_thread_ladder():
    assert thread_ladder(1) == [1]
    assert thread_ladder(2) == [1, 2]
    assert thread_ladder(6) == [1, 2, 4, 6]
    assert thread_ladder(8) == [1, 2, 4, 8]


def test_cgroup_quota_v2_and_v1(tmp_path):
    v2 = tmp_path / "v2"
    v2.mkdir()
    (v2 / "cpu.max").write_text("150000 100000\n")
    assert cgroup_cpu_quota(v2) == pytest.approx(1.5)
    (v2 / "cpu.max").write_text("max 100000\n")
    assert cgroup_cpu_quota(v2) is None
    v1 = tmp_path / "v1"
    (v1 / "cpu").mkdir(parents=True)
    (v1 / "cpu" / "cpu.cfs_quota_us").write_text("100000\n")
    (v1 / "cpu" / "cpu.cfs_period_us").write_text("100000\n")
    assert cgroup_cpu_quota(v1) == pytest.approx(1.0)
    (v1 / "cpu" / "cpu.cfs_quota_us").write_text("-1\n")
    assert cgroup_cpu_quota(v1) is None
    assert cgroup_cpu_quota(tmp_path / "none") is None


def test_usable_cpus_is_capped_by_the_quota(tmp_path):
    affinity = len(os.sched_getaffinity(0))
    assert usable_cpus(tmp_path) == affinity  # no cgroup files: the affinity alone
    (tmp_path / "cpu.max").write_text("50000 100000\n")  # half a CPU still runs one thread
    assert usable_cpus(tmp_path) == 1


def test_prepare_openmp_leaves_a_users_choice():
    env = {"OMP_WAIT_POLICY": "ACTIVE"}
    assert not prepare_openmp(env) and "GOMP_SPINCOUNT" not in env
    env = {"GOMP_SPINCOUNT": "100"}
    assert not prepare_openmp(env) and env["GOMP_SPINCOUNT"] == "100"


def test_importing_vibr_learner_bounds_the_spin_before_torch_loads():
    code = ("import os, vibr_learner, torch; "
            "print(os.environ.get('GOMP_SPINCOUNT'), torch.get_num_threads() >= 1)")
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [SPIN_COUNT, "True"]
    # torch first: too late for libgomp to read it, so it is not pretended
    code = "import os, torch, vibr_learner; print(os.environ.get('GOMP_SPINCOUNT'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["None"]


def test_native_bf16_reads_the_cpu_flags(tmp_path):
    from vibr_learner.cpu_threads import native_bf16

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 avx512f\n")
    assert not native_bf16(info)
    info.write_text("processor\t: 0\nflags\t\t: fpu avx512f avx512_bf16\n")
    assert native_bf16(info)
    info.write_text("flags\t\t: fpu amx_bf16 amx_tile\n")
    assert native_bf16(info)
    assert not native_bf16(tmp_path / "missing")


def test_cpu_model_names_the_family_and_model_that_one_model_name_hides(tmp_path):
    from vibr_learner.cpu_threads import cpu_model

    info = tmp_path / "cpuinfo"
    processor = ("processor\t: {n}\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\n"
                 "flags\t\t: fpu avx2{extra}\n\n")
    info.write_text(processor.format(n=0, extra=" avx512_bf16") + processor.format(n=1, extra=" avx512_bf16"))
    assert cpu_model(info) == f"AMD EPYC (family 26, model 2, bf16), {os.cpu_count()} cores"
    info.write_text(processor.format(n=0, extra="").replace("26", "25").replace(": 2\n", ": 1\n"))
    assert cpu_model(info) == f"AMD EPYC (family 25, model 1), {os.cpu_count()} cores"
    assert cpu_model(tmp_path / "missing").endswith(f", {os.cpu_count()} cores")
