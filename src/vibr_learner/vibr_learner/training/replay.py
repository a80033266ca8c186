"""Multi-view replay: K views per time step, each frame stored once as uint8.

Time steps go into a ring of `capacity + frame_stack` slots in the order dm_env yields
them; a slot holds the K frames of one step (channels first, so that building stacks
copies whole image planes), the action that led to it, its reward and
discount, and its step index within the episode. Frame stacks are rebuilt from indices at
sampling time (at an episode's start the first frame repeats, as in dm_env's frame
stacking), so no frame is stored three times. The slot of an episode's first step holds
frames but no transition.
"""

from __future__ import annotations

import bisect
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vibr_learner.training.checkpoint import atomic_write

FORMAT_VERSION = 1


class ReplayError(ValueError):
    """Bad input to the buffer, or a replay file that cannot be loaded (names the file)."""


class MultiViewReplay:
    """Ring buffer of multi-view time steps; samples batches in the agent's layout."""

    def __init__(self, capacity: int = 100_000, num_views: int = 2, frame_shape: tuple[int, int, int] = (84, 84, 3),
                 action_dim: int | None = None, frame_stack: int = 3, seed: int = 0) -> None:
        if action_dim is None or action_dim < 1:
            raise ReplayError(f"action_dim must be a positive int, not {action_dim!r}")
        if capacity < 1 or num_views < 1 or frame_stack < 1:
            raise ReplayError(f"capacity, num_views, frame_stack must be >= 1: {capacity}, {num_views}, {frame_stack}")
        if len(frame_shape) != 3 or frame_shape[2] != 3:
            raise ReplayError(f"frame_shape must be (H, W, 3), not {frame_shape}")
        self.capacity = int(capacity)
        self.num_views = int(num_views)
        self.frame_shape = tuple(int(x) for x in frame_shape)
        self.action_dim = int(action_dim)
        self.frame_stack = int(frame_stack)
        self.rng = np.random.default_rng(seed)
        slots = self.capacity + self.frame_stack  # the extra slots hold the oldest stacks' frames
        height, width, channels = self.frame_shape
        self._frames = np.empty((slots, self.num_views, channels, height, width), np.uint8)
        self._action = np.zeros((slots, self.action_dim), np.float32)
        self._reward = np.zeros(slots, np.float32)
        self._discount = np.zeros(slots, np.float32)
        self._step = np.zeros(slots, np.int32)  # index within the episode; 0 = first step
        self._total = 0  # time steps ever added; slot of step a is a % slots
        self._episode_step = -1  # step index of the last added step; -1 before the first episode
        self._firsts: list[int] = []  # absolute indices of episode starts (for len())

    # ---- writing ---------------------------------------------------------------------

    @property
    def _slots(self) -> int:
        return len(self._frames)

    def add(self, views: np.ndarray, action: np.ndarray | None, reward: float, discount: float, first: bool) -> None:
        """One time step as dm_env gives it; on `first` the action, reward, discount are ignored.
        Everything is checked before anything is written, so bad input changes nothing."""
        views = np.asarray(views)
        expected = (self.num_views, *self.frame_shape)
        if views.dtype != np.uint8 or views.shape != expected:
            raise ReplayError(f"views must be {list(expected)} uint8, got {list(views.shape)} {views.dtype}")
        if not first:
            if self._episode_step < 0:
                raise ReplayError("the first time step added must have first=True")
            action = np.asarray(action, np.float32)
            if action.shape != (self.action_dim,) or not np.all(np.isfinite(action)):
                raise ReplayError(f"action must be {self.action_dim} finite numbers, got {action!r}")
            if not (np.isfinite(reward) and np.isfinite(discount)):
                raise ReplayError(f"reward and discount must be finite, got {reward}, {discount}")
        slot = self._total % self._slots
        self._frames[slot] = views.transpose(0, 3, 1, 2)
        if first:
            self._episode_step = 0
            self._action[slot] = 0.0
            self._reward[slot] = 0.0
            self._discount[slot] = 0.0
            self._firsts.append(self._total)
        else:
            self._episode_step += 1
            self._action[slot] = action
            self._reward[slot] = reward
            self._discount[slot] = discount
        self._step[slot] = self._episode_step
        self._total += 1

    # ---- reading ---------------------------------------------------------------------

    def _window_start(self) -> int:
        """Oldest absolute index whose transition still has all its stack frames."""
        return max(0, self._total - self._slots + self.frame_stack)

    def __len__(self) -> int:
        """Transitions available for sampling."""
        lo = self._window_start()
        firsts = len(self._firsts) - bisect.bisect_left(self._firsts, lo)
        return self._total - lo - firsts

    @property
    def bytes_per_transition(self) -> float:
        """Bytes of storage per transition of capacity (frames and per-step data)."""
        arrays = (self._frames, self._action, self._reward, self._discount, self._step)
        return sum(a.nbytes for a in arrays) / self.capacity

    def _stack_frames(self, last: np.ndarray, start: np.ndarray) -> np.ndarray:
        """Absolute indices [B, F] of the frame stacks that end at steps ``last``, oldest
        first; frames before the episode's first step ``start`` are replaced by it."""
        window = last[:, None] - self.frame_stack + 1 + np.arange(self.frame_stack)[None, :]
        return np.maximum(window, start[:, None])

    def _n_step_lengths(self, index: np.ndarray, n_step: int) -> np.ndarray:
        """Steps m (1..n) of each n-step transition: fewer at an episode's end (the next
        step is a first step) and at the newest data (the next step is not there yet)."""
        length = np.ones_like(index)
        going = np.ones(index.shape, bool)
        for j in range(1, n_step):
            nxt = index + j
            going &= (nxt < self._total) & (self._step[nxt % self._slots] != 0)
            length += going
        return length

    def sample(self, batch_size: int, device: str | torch.device = "cpu", n_step: int = 1,
               gamma: float | None = None, future: int = 0) -> dict[str, torch.Tensor]:
        """Uniform batch: obs, next_obs [B, K, 3F, H, W] uint8, action [B, A], reward [B], discount [B].

        With ``n_step`` > 1 a transition spans m <= n steps (DrQ-v2's n-step returns):
        reward = sum_j gamma^j r_{t+j} and discount = gamma^(m-1) * prod_j d_{t+j}, so that the
        agent's target r + gamma * discount * V(next_obs) is the m-step one (so ``gamma`` is
        the agent's and must be given); n_step=1 is the one-step transition.

        With ``future`` = n > 0 the batch also holds the n steps that follow obs (for latent
        prediction): ``future_action`` [B, n, A] (a_t .. a_{t+n-1}), ``future_obs``
        [B, n, K, 3F, H, W] (o_{t+1} .. o_{t+n}) and ``future_valid`` [B, n] bool, false for
        the steps past the episode's end or past the newest step (their entries repeat the
        last valid step)."""
        if len(self) == 0:
            raise ReplayError("cannot sample from a replay buffer without transitions")
        lo = self._window_start()
        index = self.rng.integers(lo, self._total, size=batch_size)
        while True:  # redraw episode starts (they hold no transition)
            bad = self._step[index % self._slots] == 0
            if not bad.any():
                break
            index[bad] = self.rng.integers(lo, self._total, size=int(bad.sum()))
        return self._gather(index, device, n_step, gamma, future)

    def transitions(self) -> np.ndarray:
        """Indices of every transition held, oldest first (what ``batch`` takes)."""
        index = np.arange(self._window_start(), self._total)
        return index[self._step[index % self._slots] != 0]  # episode starts hold no transition

    def batch(self, index: np.ndarray, device: str | torch.device = "cpu", n_step: int = 1,
              gamma: float | None = None, future: int = 0) -> dict[str, torch.Tensor]:
        """The batch of the transitions ``index`` (from ``transitions``), as ``sample`` returns it."""
        index = np.asarray(index, np.int64)
        lo = self._window_start()
        if (index.ndim != 1 or len(index) == 0 or ((index < lo) | (index >= self._total)).any()
                or (self._step[index % self._slots] == 0).any()):
            raise ReplayError("batch: indices must be a non-empty 1-d array of transitions the replay holds "
                              "(see transitions())")
        return self._gather(index, device, n_step, gamma, future)

    def _gather(self, index: np.ndarray, device: str | torch.device, n_step: int,
                gamma: float | None, future: int = 0) -> dict[str, torch.Tensor]:
        """The batch of valid transition indices (``sample`` draws only those, ``batch`` checks)."""
        if n_step < 1:
            raise ReplayError(f"n_step must be >= 1, not {n_step}")
        if future < 0:
            raise ReplayError(f"future must be >= 0, not {future}")
        if n_step > 1 and gamma is None:
            raise ReplayError("n_step > 1 needs the agent's gamma to sum the rewards")
        batch_size = len(index)
        slots = index % self._slots
        length = self._n_step_lengths(index, n_step)
        reward = np.zeros(batch_size, np.float64)
        discount = np.zeros(batch_size, np.float64)
        weight = np.ones(batch_size, np.float64)  # gamma^j * prod_{i<j} d_{t+i}
        for j in range(int(length.max())):
            step_slots = (index + j) % self._slots
            reward += np.where(j < length, weight * self._reward[step_slots], 0.0)
            discount = np.where(j == length - 1, weight * self._discount[step_slots], discount)
            if j + 1 < length.max():
                weight = weight * gamma * self._discount[step_slots]
        start = index - self._step[slots].astype(np.int64)  # episode's first step
        windows = [self._stack_frames(index - 1, start), self._stack_frames(index + length - 1, start)]
        if future:
            # Step j (0-based) of the sequence: action a_{t+j} in slot index + j, and o_{t+j+1}
            # the stack ending there; steps past the valid ones repeat the last valid one.
            valid_steps = self._n_step_lengths(index, future)
            offsets = np.minimum(np.arange(future)[None, :], valid_steps[:, None] - 1)
            future_slots = index[:, None] + offsets  # [B, n] absolute indices
            windows.append(self._stack_frames(future_slots.reshape(-1), np.repeat(start, future))
                           .reshape(batch_size, -1))
        frames_at = np.concatenate(windows, axis=1)
        frames = torch.from_numpy(np.take(self._frames, frames_at % self._slots, axis=0))
        h, w, c = self.frame_shape
        f = self.frame_stack

        def stacks(part: torch.Tensor) -> torch.Tensor:  # [N, F, K, 3, H, W] -> [N, K, 3F, H, W]
            return part.permute(0, 2, 1, 3, 4, 5).reshape(len(part), self.num_views, f * c, h, w)

        device = torch.device(device)
        pin = device.type == "cuda"

        def put(x: torch.Tensor) -> torch.Tensor:
            return (x.pin_memory() if pin else x).to(device, non_blocking=pin)

        batch = {
            "obs": put(stacks(frames[:, :f])),
            "next_obs": put(stacks(frames[:, f:2 * f])),
            "action": put(torch.from_numpy(self._action[slots])),
            "reward": put(torch.from_numpy(reward.astype(np.float32))),
            "discount": put(torch.from_numpy(discount.astype(np.float32))),
        }
        if future:
            sequence = frames[:, 2 * f:].reshape(batch_size * future, f, *frames.shape[2:])
            batch["future_obs"] = put(stacks(sequence).view(batch_size, future, self.num_views, f * c, h, w))
            batch["future_action"] = put(torch.from_numpy(self._action[future_slots % self._slots]))
            batch["future_valid"] = put(torch.from_numpy(np.arange(future)[None, :] < valid_steps[:, None]))
        return batch

    # ---- persistence -----------------------------------------------------------------

    def _meta(self) -> dict[str, Any]:
        return {
            "format": FORMAT_VERSION, "capacity": self.capacity, "num_views": self.num_views,
            "frame_shape": list(self.frame_shape), "action_dim": self.action_dim,
            "frame_stack": self.frame_stack, "total": self._total, "episode_step": self._episode_step,
            "rng": self.rng.bit_generator.state,
        }

    def save(self, path: str | os.PathLike) -> None:
        """Writes the buffer (and its sampling RNG) atomically as an uncompressed .npz."""
        used = min(self._total, self._slots)
        with atomic_write(path) as f:
            np.savez(f, meta=np.array(json.dumps(self._meta())), frames=self._frames[:used],
                     action=self._action[:used], reward=self._reward[:used],
                     discount=self._discount[:used], step=self._step[:used])

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MultiViewReplay":
        """Reads a buffer written by save(); ReplayError naming the file if it is damaged."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                arrays = {k: data[k] for k in ("frames", "action", "reward", "discount", "step")}
        except Exception as e:
            raise ReplayError(f"{path}: cannot read replay buffer: {e}") from e
        try:
            if meta.get("format") != FORMAT_VERSION:
                raise ValueError(f"format {meta.get('format')!r}, expected {FORMAT_VERSION}")
            buffer = cls(meta["capacity"], meta["num_views"], tuple(meta["frame_shape"]),
                         meta["action_dim"], meta["frame_stack"])
            used = min(meta["total"], buffer._slots)
            for name, array in arrays.items():
                target = getattr(buffer, "_" + name)
                if array.shape != (used, *target.shape[1:]) or array.dtype != target.dtype:
                    raise ValueError(f"array {name!r} is {array.shape} {array.dtype}, "
                                     f"expected {(used, *target.shape[1:])} {target.dtype}")
                target[:used] = array
            buffer._total = int(meta["total"])
            buffer._episode_step = int(meta["episode_step"])
            buffer.rng.bit_generator.state = meta["rng"]
        except (KeyError, TypeError, ValueError) as e:
            raise ReplayError(f"{path}: invalid replay buffer: {e}") from e
        lo = max(0, buffer._total - buffer._slots)
        present = np.arange(lo, buffer._total)
        buffer._firsts = present[buffer._step[present % buffer._slots] == 0].tolist()
        return buffer
