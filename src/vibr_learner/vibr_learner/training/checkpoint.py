"""Atomic checkpoints that fail loudly when damaged.

A checkpoint file is a magic line, the SHA-256 of the payload, then the payload (torch.save
of the state). Writing goes to a temporary file in the same folder, fsync, then os.replace,
so a crash leaves either the old file or the new one, never half of one; reading checks the
digest, so a truncated or corrupted file raises CheckpointError naming it.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import random
import tempfile
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np
import torch

MAGIC = b"VIBR-CHECKPOINT 1\n"
DIGEST_SIZE = 32


class CheckpointError(Exception):
    """A checkpoint that cannot be read; the message names the file and what is wrong."""


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """Yields a binary file; on success it becomes `path` (fsync + os.replace + fsync of the
    folder), on error it is removed and `path` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """Writes `state` (tensors, numbers, strings, lists, dicts) atomically to `path`."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    payload = buffer.getbuffer()
    with atomic_write(path) as f:
        f.write(MAGIC)
        f.write(hashlib.sha256(payload).digest())
        f.write(payload)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device | None = "cpu") -> dict[str, Any]:
    """Reads a checkpoint written by save_checkpoint; CheckpointError if it is damaged."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read checkpoint: {e}") from e
    if not data.startswith(MAGIC):
        raise CheckpointError(f"{path}: not a VIBR checkpoint (bad header)")
    start = len(MAGIC) + DIGEST_SIZE
    if len(data) < start:
        raise CheckpointError(f"{path}: truncated checkpoint ({len(data)} bytes)")
    digest, payload = data[len(MAGIC):start], memoryview(data)[start:]
    if hashlib.sha256(payload).digest() != digest:
        raise CheckpointError(f"{path}: checkpoint is truncated or corrupt (checksum mismatch)")
    try:
        state = torch.load(io.BytesIO(payload), map_location=map_location, weights_only=True)
    except Exception as e:  # the digest matched, so this is a format problem, still named
        raise CheckpointError(f"{path}: cannot decode checkpoint: {e}") from e
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: checkpoint holds {type(state).__name__}, expected a dict")
    return state


def capture_rng_state() -> dict[str, Any]:
    """The global random states (Python, NumPy, torch CPU and CUDA) as checkpointable values."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    py_version, py_keys, py_gauss = random.getstate()
    state: dict[str, Any] = {
        "python": {"version": py_version, "keys": list(py_keys), "gauss_next": py_gauss},
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict[str, Any]) -> None:
    """Inverse of capture_rng_state."""
    py = state["python"]
    random.setstate((py["version"], tuple(py["keys"]), py["gauss_next"]))
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
