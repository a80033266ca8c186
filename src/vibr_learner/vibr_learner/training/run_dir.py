"""The run directory of one training run: what a person or a resumed run finds after it.

Layout::

    config.yaml              the resolved TrainConfig (resume reads it back)
    train.csv, eval.csv      metrics, one row per training episode / evaluation episode
    updates.csv              the agent's losses, averaged over each logging window
    tb/                      TensorBoard event files of the same metrics
    checkpoints/step_<N>.pt  agent + loop state; replay_<N>.npz beside it (the last two kept)
    policy.pt                the exported single-view policy (vibr_learner.training.export)
    curve.png                learning curve: training and evaluation returns against steps
    summary.json             the final one-line summary, as data
    .train.lock              held (flock) by the one train that writes the run, with its pid

Every file that matters is written atomically (``checkpoint.atomic_write``); the CSV files are
appended row by row and, on resume, rewritten without the rows logged after the checkpoint
(and without a row cut by ``kill -9``).
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import re
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml

from vibr_interface import task_label
from vibr_learner.training.checkpoint import atomic_write
from vibr_learner.training.config import TrainConfig, from_mapping, load_yaml

TRAIN_COLUMNS = ("step", "frames", "episode", "env", "return", "length", "updates", "wall_s")
EVAL_COLUMNS = ("step", "frames", "domain", "episode", "return", "length")
_CHECKPOINT = re.compile(r"step_(\d+)\.pt$")


class CsvLog:
    """An append-only CSV with a fixed header, flushed per row; ``truncate`` keeps rows up to a step."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = tuple(columns)
        self._file: io.TextIOBase | None = None

    def append(self, row: Mapping[str, Any]) -> None:
        if self._file is None:
            new = not self.path.exists() or self.path.stat().st_size == 0
            self._file = open(self.path, "a", newline="", encoding="utf-8")
            if new:
                self._file.write(",".join(self.columns) + "\n")
        writer = csv.DictWriter(self._file, self.columns, extrasaction="ignore")
        writer.writerow({k: _cell(row.get(k, "")) for k in self.columns})
        self._file.flush()

    def rows(self) -> list[dict[str, str]]:
        """Complete rows only (a row cut short by a crash has missing cells and is skipped)."""
        if not self.path.exists():
            return []
        with open(self.path, newline="", encoding="utf-8") as f:
            text = f.read()
        if not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]  # the last line was cut
        reader = csv.DictReader(io.StringIO(text))
        return [r for r in reader if None not in r.values() and None not in r]

    def truncate(self, max_step: int) -> None:
        """Rewrites the file (atomically) with the rows whose step is at most ``max_step``."""
        self.keep(lambda r: int(r["step"]) <= max_step)

    def keep(self, wanted: Callable[[dict[str, str]], bool]) -> None:
        """Rewrites the file (atomically) with the rows (with a step) that ``wanted`` keeps."""
        self.close()
        kept = [r for r in self.rows() if _is_int(r.get("step")) and wanted(r)]
        out = io.StringIO()
        writer = csv.DictWriter(out, self.columns, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(kept)
        write_text_atomic(self.path, out.getvalue())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_write(path) as f:
        f.write(text.encode("utf-8"))


def _cell(value: Any) -> Any:
    return f"{value:.6g}" if isinstance(value, float) else value


def _is_int(text: str | None) -> bool:
    return text is not None and text.strip().lstrip("-").isdigit()


LOCK_NAME = ".train.lock"


class RunDirBusy(RuntimeError):
    """Another process trains this run directory now."""


def try_lock(path: str | os.PathLike) -> io.TextIOWrapper | None:
    """The file ``path`` (made if missing), open and exclusively flocked, or None while another
    open file holds its lock (another process, or another open in this one); closing it lets go."""
    handle = open(path, "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    return handle


def _holder_pid(lock: Path) -> str:
    return lock.read_text(encoding="utf-8").strip() or "?"  # empty while the holder writes it


def holder(path: str | os.PathLike) -> int | None:
    """The pid of the train that holds run directory ``path`` now, else None."""
    lock = Path(path) / LOCK_NAME
    if not lock.exists():
        return None
    handle = try_lock(lock)
    if handle is not None:
        handle.close()
        return None
    pid = _holder_pid(lock)
    return int(pid) if pid.isdigit() else -1


class RunDir:
    """Owns the files of one run; the training loop calls it, it knows nothing of training."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        self.train_log = CsvLog(self.path / "train.csv", TRAIN_COLUMNS)
        self.eval_log = CsvLog(self.path / "eval.csv", EVAL_COLUMNS)
        self._updates_log: CsvLog | None = None
        self._tb = None
        self._lock: io.TextIOWrapper | None = None

    def hold(self) -> None:
        """Makes this process the run's one writer until ``close`` (or its exit): two trains of
        one run (a resume typed twice, two grids) would interleave its logs and checkpoints."""
        lock = try_lock(self.path / LOCK_NAME)
        if lock is None:
            raise RunDirBusy(f"{self.path} is being trained by another process (pid "
                             f"{_holder_pid(self.path / LOCK_NAME)}); wait for it to end, or stop it first")
        lock.truncate(0)
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        self._lock = lock

    @staticmethod
    def default_path(config: TrainConfig, root: str | os.PathLike = "runs") -> Path:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        return Path(root) / f"{task_label(config.task)}-{config.agent.algo}-seed{config.seed}-{stamp}"

    # --- configuration -------------------------------------------------------------------
    @property
    def config_path(self) -> Path:
        return self.path / "config.yaml"

    def save_config(self, config: TrainConfig) -> None:
        write_text_atomic(self.config_path, yaml.safe_dump(config.to_dict(), sort_keys=False))

    def load_config(self) -> TrainConfig:
        """The run's config; one written before the agent's parameters nested under ``agent``
        is read with their new names."""
        if not self.config_path.exists():
            raise FileNotFoundError(f"{self.path} is not a run directory: it has no config.yaml")
        return from_mapping(load_yaml(self.config_path, upgrade_flat=True))

    # --- checkpoints ---------------------------------------------------------------------
    def checkpoint_path(self, step: int) -> Path:
        return self.checkpoints / f"step_{step:09d}.pt"

    def replay_path(self, step: int) -> Path:
        return self.checkpoints / f"replay_{step:09d}.npz"

    def checkpoint_steps(self) -> list[int]:
        """Steps of the checkpoints present, newest first."""
        steps = [int(m.group(1)) for p in self.checkpoints.iterdir() if (m := _CHECKPOINT.search(p.name))]
        return sorted(steps, reverse=True)

    def prune_checkpoints(self, keep: int = 2) -> None:
        """Deletes all but the newest ``keep`` checkpoints and their replay snapshots."""
        for step in self.checkpoint_steps()[keep:]:
            self.checkpoint_path(step).unlink(missing_ok=True)
            self.replay_path(step).unlink(missing_ok=True)
        for stray in self.checkpoints.glob(".*"):  # temporary files of writes cut by kill -9
            stray.unlink(missing_ok=True)

    # --- metrics -------------------------------------------------------------------------
    def log_updates(self, step: int, values: Mapping[str, float]) -> None:
        if self._updates_log is None:
            self._updates_log = CsvLog(self.path / "updates.csv", ("step", *sorted(values)))
        self._updates_log.append({"step": step, **values})
        self.scalars(step, {f"update/{k}": v for k, v in values.items()})

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        """TensorBoard scalars at ``step``."""
        writer = self._writer(purge_step=None)
        for key, value in values.items():
            writer.add_scalar(key, float(value), step)

    def _writer(self, purge_step: int | None):
        if self._tb is None:
            from torch.utils.tensorboard import SummaryWriter  # heavy import, only when logging
            self._tb = SummaryWriter(str(self.path / "tb"), purge_step=purge_step)
        return self._tb

    def rewind(self, step: int) -> None:
        """Forgets metrics logged after ``step`` (resume): CSV rows, and TensorBoard events via purge_step."""
        self.train_log.truncate(step)
        self.eval_log.truncate(step)
        updates = self.path / "updates.csv"
        if updates.exists():
            with open(updates, encoding="utf-8") as f:
                header = f.readline().strip().split(",")
            self._updates_log = CsvLog(updates, header)
            self._updates_log.truncate(step)
        self._writer(purge_step=step + 1)

    def flush(self) -> None:
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        for log in (self.train_log, self.eval_log, self._updates_log):
            if log is not None:
                log.close()
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        if self._lock is not None:
            self._lock.close()  # releases the flock
            self._lock = None

    # --- results -------------------------------------------------------------------------
    @property
    def policy_path(self) -> Path:
        return self.path / "policy.pt"

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        write_text_atomic(self.path / "summary.json", json.dumps(summary, indent=2) + "\n")

    def plot_curve(self, title: str) -> Path:
        """curve.png: training episode returns and mean evaluation return per domain, against steps."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
        train = self.train_log.rows()
        if train:
            ax.plot([int(r["step"]) for r in train], [float(r["return"]) for r in train],
                    ".", color="0.6", alpha=0.6, label="training episodes")
        for domain, points in _eval_means(self.eval_log.rows()).items():
            xs, ys = zip(*points)
            ax.plot(xs, ys, "o-", label=f"eval {domain} (view 0)")
        ax.set_xlabel("agent step")
        ax.set_ylabel("episode return")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if train or self.eval_log.rows():
            ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        path = self.path / "curve.png"
        with atomic_write(path) as f:
            fig.savefig(f, format="png")
        plt.close(fig)
        return path


def _eval_means(rows: Iterable[Mapping[str, str]]) -> dict[str, list[tuple[int, float]]]:
    """Mean evaluation return per domain and step."""
    sums: dict[str, dict[int, list[float]]] = {}
    for r in rows:
        sums.setdefault(r["domain"], {}).setdefault(int(r["step"]), []).append(float(r["return"]))
    return {d: sorted((s, sum(v) / len(v)) for s, v in by_step.items()) for d, by_step in sums.items()}
