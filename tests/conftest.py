"""Shared fixtures: DDS isolation for every test that touches ROS, child processes that never
outlive their test, and an rclpy node of the test process spun in the background.

Every ROS test gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ROS_DOMAIN_ID of
its own (no two tests of one run share one, in one worker or several; the order is random
and a domain that a participant of this host already holds is passed over, so that two runs
side by side are unlikely to meet), so no DDS traffic leaves this machine and no test sees another's nodes.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

from vibr_interface.dds import domain_in_use

REPO = Path(__file__).resolve().parents[1]
WS = REPO / "ros_ws"

# Fast DDS maps a domain to UDP ports; 1..100 is safe for the default port formula. Under
# pytest-xdist each worker takes its own residue class, so no two workers ever pick one domain.
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw"))
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_DOMAINS = [d for d in range(1, 101) if d % _WORKERS == _WORKER % _WORKERS]
random.Random(os.getpid() ^ time.time_ns()).shuffle(_DOMAINS)


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    """Loopback-only discovery and a ROS_DOMAIN_ID no other running test holds, for this process
    and its children. The domain goes back to the end of the worker's queue when the test ends
    (its processes are gone by then, and one still held is passed over), so a worker that runs
    more ROS tests than it has domains does not run out."""
    for _ in range(len(_DOMAINS)):
        domain = _DOMAINS.pop()
        if not domain_in_use(domain):  # else another run's (or a leftover) participant holds it
            break
        _DOMAINS.insert(0, domain)
    else:
        pytest.fail("ran out of free ROS domain ids for this test run")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    yield dict(os.environ)
    _DOMAINS.insert(0, domain)


class Processes:
    """Starts child processes in their own process groups and ends every one of them."""

    def __init__(self) -> None:
        self._procs: list[subprocess.Popen] = []

    def start(self, args: list[str], env: dict[str, str] | None = None, **kwargs) -> subprocess.Popen:
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.STDOUT)
        kwargs.setdefault("text", True)
        proc = subprocess.Popen(args, env=env, start_new_session=True, **kwargs)
        self._procs.append(proc)
        return proc

    def python(self, code_or_args: list[str], env: dict[str, str] | None = None, **kwargs) -> subprocess.Popen:
        """Runs the workspace's Python (this interpreter) with the given arguments."""
        return self.start([sys.executable, *code_or_args], env=env, **kwargs)

    def executable(self, pkg: str, exe: str, args: list[str] = (), env: dict[str, str] | None = None,
                   prefix: list[str] = (), **kwargs) -> subprocess.Popen:
        """Runs what ``ros2 run pkg exe`` would run: install/<pkg>/lib/<pkg>/<exe>, after ``prefix``
        (e.g. ``ip netns exec NS``, which execs it: the process is the executable's)."""
        path = WS / "install" / pkg / "lib" / pkg / exe
        assert path.exists(), f"{path} is not built; run ros_ws/setup"
        return self.start([*prefix, str(path), *args], env=env, **kwargs)

    @staticmethod
    def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Signals the process group, waits, and kills it if it does not end in time."""
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(timeout=5)
        return proc.returncode

    def close(self) -> None:
        for proc in self._procs:
            self.stop(proc, timeout=5.0)
            # Anything left in the group (grandchildren) goes too.
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.fixture
def processes() -> Iterator[Processes]:
    procs = Processes()
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture
def ros_node(ros_env):
    """An rclpy node of this test process (a context of its own), spun in the background."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from vibr_interface.ros import BackgroundSpin

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("test_node", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin = BackgroundSpin(executor, name="test-node")
    yield node
    spin.stop()
    node.destroy_node()
    rclpy.shutdown(context=context)


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory) -> Path:
    """A small exported policy (tests.test_serving.make_policy): the serving core's and the policy node's tests."""
    from tests.test_serving import make_policy

    return make_policy(tmp_path_factory.mktemp("policy") / "policy.pt")


@pytest.fixture(scope="module")
def nan_policy_file(tmp_path_factory) -> Path:
    """Like ``policy_file``, but every action it computes is NaN."""
    from tests.test_serving import make_policy

    return make_policy(tmp_path_factory.mktemp("policy") / "nan_policy.pt", nan=True)
