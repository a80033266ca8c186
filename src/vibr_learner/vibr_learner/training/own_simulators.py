"""The learner's own ``sim`` nodes: child processes on a DDS domain of their own.

``train`` without ``--attach`` starts ``sims`` simulator nodes (``ros2 run vibr_sim sim``) with
the run's task, observers and image size, each under a namespace of its own; they get SIGTERM
when the learner dies, even by ``kill -9``. One whose process exits is started again under its
namespace (:class:`OwnSimulator`), ``sim_restarts`` times; then it is given up with its exit code
and the end of its log.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import threading
from pathlib import Path
from typing import Callable

from vibr_learner.training.collection import SimulatorGone
from vibr_learner.training.config import TrainConfig

LOG_TAIL_LINES = 5  # lines of its log that a simulator given up is reported with


def own_namespaces(count: int) -> list[str]:
    """Namespaces of their own for the own simulators, so that even a shared domain cannot mix runs."""
    run = f"train_{os.getpid()}_{random.randrange(16**6):06x}"
    return [run] if count == 1 else [f"{run}/sim{k}" for k in range(count)]


def sim_executable() -> Path:
    """What ``ros2 run vibr_sim sim`` runs, found through the ament index."""
    from ament_index_python.packages import get_package_prefix

    path = Path(get_package_prefix("vibr_sim")) / "lib" / "vibr_sim" / "sim"
    if not path.exists():
        raise RuntimeError(f"{path} is missing: build the workspace (ros_ws/setup or colcon build)")
    return path


def _die_with_parent() -> None:
    """In the child: SIGTERM when the learner dies, even by kill -9 (Linux prctl PR_SET_PDEATHSIG)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except OSError:
        pass


def simulator_parameters(config: TrainConfig, seed: int) -> dict[str, str]:
    """The ``sim`` node's parameters (``-p name:=value`` text) of an own simulator of ``config``."""
    return {"task": config.task, "observers": "[" + ", ".join(config.observers) + "]",
            "cameras": "[" + ", ".join(f"'{c}'" for c in config.cameras) + "]",  # quoted: names and indices are text
            "split": config.split, "mode": config.sim_mode, "image_size": str(config.image_size),
            "quality": config.quality, "seed": str(seed)}


def start_simulator(config: TrainConfig, namespace: str, seed: int, log_path: Path) -> subprocess.Popen:
    """One ``sim`` node under ``namespace``: config's task and observers, lockstep, on this
    process's DDS domain, its output appended to ``log_path``."""
    args = [str(sim_executable()), "--ros-args", "-r", f"__ns:=/{namespace}"]
    for name, value in simulator_parameters(config, seed).items():
        args += ["-p", f"{name}:={value}"]
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log = open(log_path, "ab")
    try:
        return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                preexec_fn=_die_with_parent, env=dict(os.environ))
    finally:
        log.close()


def simulator_logs(run_path: Path, count: int) -> list[Path]:
    """Where the own simulators log: ``<run>/sim.log`` for one, ``<run>/sim<k>.log`` for more."""
    return [run_path / "sim.log"] if count == 1 else [run_path / f"sim{k}.log" for k in range(count)]


def log_lines(log: Path) -> list[str]:
    """The non-empty lines of a simulator's log (none if it cannot be read)."""
    try:
        return [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return []


class OwnSimulator:
    """One own simulator process under its namespace, started again by ``restart`` (from a
    worker thread of the training loop) up to ``restarts`` times."""

    def __init__(self, config: TrainConfig, namespace: str, seed: int, log_path: Path,
                 log: Callable[[str], None] = print) -> None:
        self.config, self.namespace, self.seed, self.log_path, self._log = config, namespace, seed, log_path, log
        self.restarts = 0
        self._lock = threading.Lock()
        self.proc = start_simulator(config, namespace, seed, log_path)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def exit_text(self, lines: int = 1) -> str:
        """Its exit code and the last ``lines`` lines of its log."""
        tail = log_lines(self.log_path)[-lines:]
        return (f"exit code {self.proc.returncode}; last lines of {self.log_path}: " + " | ".join(tail) if tail
                else f"exit code {self.proc.returncode}; nothing in {self.log_path}")

    def restart(self) -> None:
        """Starts it again; SimulatorGone once it has been restarted ``sim_restarts`` times."""
        with self._lock:
            if self.alive():
                return
            limit = self.config.sim_restarts
            if self.restarts >= limit:
                raise SimulatorGone(f"/{self.namespace}: its process exited again after {self.restarts} restarts "
                                    f"(sim_restarts {limit}): {self.exit_text(LOG_TAIL_LINES)}")
            self.restarts += 1
            self._log(f"warning: own simulator /{self.namespace} (pid {self.proc.pid}) exited, {self.exit_text()}: "
                      f"restarting it ({self.restarts}/{limit})")
            self.proc = start_simulator(self.config, self.namespace, self.seed, self.log_path)
            self._log(f"own simulator /{self.namespace} restarted (pid {self.proc.pid})")


def start_simulators(config: TrainConfig, run_path: Path,
                     log: Callable[[str], None] = print) -> list[OwnSimulator]:
    """``config.sims`` simulators, started together (they import dm_control side by side), logging
    to ``simulator_logs``."""
    namespaces = own_namespaces(config.sims)
    logs = simulator_logs(run_path, config.sims)
    return [OwnSimulator(config, ns, config.seed + k, path, log)
            for k, (ns, path) in enumerate(zip(namespaces, logs))]


def start_errors(sims: list[OwnSimulator]) -> list[str]:
    """What the own simulators that exited said last: the sim node's one-line start-up error (a bad
    task, camera or parameter), else the last line of its log."""
    errors = []
    for sim in sims:
        if sim.alive():
            continue
        lines = log_lines(sim.log_path)
        said = [line for line in lines if line.startswith("vibr_sim sim:")] or lines[-1:]
        errors.append(f"{sim.log_path.name} (exit code {sim.proc.returncode}): "
                      f"{said[-1] if said else 'nothing logged'}")
    return errors


def stop_simulators(sims: list[OwnSimulator]) -> None:
    """SIGINT to every one still running, then a wait (and SIGKILL after 10 s)."""
    running = [s.proc for s in sims if s.alive()]
    for proc in running:
        proc.send_signal(signal.SIGINT)
    for proc in running:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
