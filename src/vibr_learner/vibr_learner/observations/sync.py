"""Joins the messages of one simulator step into one multi-view step, without ROS.

The simulator publishes, for every step, K images (``camera_<k>/image_raw``), one
``joint_states`` and one ``step_info``, all with the same ``header.stamp``. They travel on
separate topics (images best-effort), so they arrive in any order and some never arrive.
:class:`StepSynchronizer` keys the parts by stamp, hands out a :class:`SyncedStep` (the fields
of ``vibr_sim.world.WorldStep``) as soon as a set is complete, drops sets left incomplete for
longer than ``timeout_s`` (counting which part was missing), and never holds more than
``max_pending`` incomplete sets, whatever arrives.
"""

from __future__ import annotations

import time
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from vibr_interface import JOINT_STATES_TOPIC, STEP_INFO_TOPIC, StepInfo, camera_name


@dataclass(kw_only=True)
class SyncedStep(StepInfo):
    """One simulator step as the learner sees it: every ``StepInfo`` field, the images and joint
    state (the ``WorldStep`` fields), and the stamp the step went out with."""

    images: list[np.ndarray]
    joint_names: list[str]
    joint_positions: np.ndarray
    joint_velocities: np.ndarray
    stamp_ns: int = 0


@dataclass
class SyncStats:
    """Counters of what the synchronizer did; ``missing`` counts dropped sets per absent part."""

    completed: int = 0
    dropped_timeout: int = 0
    dropped_overflow: int = 0
    duplicates: int = 0
    late: int = 0
    abandoned: int = 0  # incomplete sets older than a step the receiver took: never needed, not lost
    missing: Counter = field(default_factory=Counter)

    @property
    def dropped(self) -> int:
        return self.dropped_timeout + self.dropped_overflow

    def as_dict(self) -> dict[str, Any]:
        return {"completed": self.completed, "dropped": self.dropped,
                "dropped_timeout": self.dropped_timeout, "dropped_overflow": self.dropped_overflow,
                "duplicates": self.duplicates, "late": self.late, "abandoned": self.abandoned,
                "missing": dict(self.missing)}


@dataclass(frozen=True)
class DroppedSet:
    """An incomplete set that was given up, and the parts it lacked."""

    stamp_ns: int
    missing: tuple[str, ...]
    reason: str  # "timeout" or "overflow"


class _Pending:
    """The parts of one stamp received so far."""

    __slots__ = ("arrival_ns", "images", "joints", "info")

    def __init__(self, num_views: int, arrival_ns: int) -> None:
        self.arrival_ns = arrival_ns
        self.images: list[np.ndarray | None] = [None] * num_views
        self.joints: tuple[list[str], np.ndarray, np.ndarray] | None = None
        self.info: Any = None

    def missing(self) -> tuple[str, ...]:
        parts = [camera_name(k) for k, img in enumerate(self.images) if img is None]
        if self.joints is None:
            parts.append(JOINT_STATES_TOPIC)
        if self.info is None:
            parts.append(STEP_INFO_TOPIC)
        return tuple(parts)

    def complete(self) -> bool:
        return self.info is not None and self.joints is not None and all(i is not None for i in self.images)


class StepSynchronizer:
    """Joins K images, a joint state and a step info of equal stamp into a :class:`SyncedStep`.

    Every ``add_*`` returns the completed step when its part was the last one missing, else
    None. A part that arrives twice for a pending stamp keeps the first copy (``duplicates``);
    a part for a stamp already completed or dropped is ignored (``late``), so a straggler
    never starts a set that could only time out. Arrival times come from ``clock`` (monotonic
    nanoseconds) unless ``arrival_ns`` is given; stamps are only keys, never compared with it.
    """

    def __init__(self, num_views: int, timeout_s: float = 1.0, max_pending: int = 64,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        if num_views < 1:
            raise ValueError(f"num_views must be at least 1, got {num_views}")
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        if max_pending < 1:
            raise ValueError(f"max_pending must be at least 1, got {max_pending}")
        self.num_views = num_views
        self.timeout_ns = int(timeout_s * 1e9)
        self.max_pending = max_pending
        self.stats = SyncStats()
        self._clock = clock
        self._pending: OrderedDict[int, _Pending] = OrderedDict()  # in order of first arrival
        # Stamps already completed or dropped, remembered (bounded) to recognise stragglers.
        self._finished_order: deque[int] = deque()
        self._finished: set[int] = set()
        self._finished_capacity = max(4 * max_pending, 256)

    def __len__(self) -> int:
        """Number of incomplete sets held now (never more than ``max_pending``)."""
        return len(self._pending)

    def add_image(self, view: int, stamp_ns: int, image: np.ndarray,
                  arrival_ns: int | None = None) -> SyncedStep | None:
        """Adds view ``view``'s image (``H x W x 3 uint8``) of the step stamped ``stamp_ns``."""
        if not 0 <= view < self.num_views:
            raise ValueError(f"view {view} is outside 0..{self.num_views - 1}")
        pending = self._slot(stamp_ns, arrival_ns)
        if pending is None:
            return None
        if pending.images[view] is not None:
            self.stats.duplicates += 1
            return None
        pending.images[view] = image
        return self._finish_if_complete(stamp_ns, pending)

    def add_joint_state(self, stamp_ns: int, names: Sequence[str], positions: Sequence[float],
                        velocities: Sequence[float], arrival_ns: int | None = None) -> SyncedStep | None:
        """Adds the joint state of the step stamped ``stamp_ns``."""
        pending = self._slot(stamp_ns, arrival_ns)
        if pending is None:
            return None
        if pending.joints is not None:
            self.stats.duplicates += 1
            return None
        pending.joints = (list(names), np.asarray(positions, dtype=np.float64),
                          np.asarray(velocities, dtype=np.float64))
        return self._finish_if_complete(stamp_ns, pending)

    def add_step_info(self, stamp_ns: int, info: Any, arrival_ns: int | None = None) -> SyncedStep | None:
        """Adds the step info of the step stamped ``stamp_ns``: a :class:`StepInfo`, or anything
        it is read from (a ``vibr_msgs/StepInfo``, a decoded MCAP message)."""
        pending = self._slot(stamp_ns, arrival_ns)
        if pending is None:
            return None
        if pending.info is not None:
            self.stats.duplicates += 1
            return None
        pending.info = info
        return self._finish_if_complete(stamp_ns, pending)

    def expire(self, now_ns: int | None = None) -> list[DroppedSet]:
        """Drops the sets first seen more than ``timeout_s`` before ``now_ns``; returns them."""
        now = self._clock() if now_ns is None else now_ns
        dropped: list[DroppedSet] = []
        while self._pending:
            stamp, pending = next(iter(self._pending.items()))
            if now - pending.arrival_ns <= self.timeout_ns:
                break  # sets are in arrival order: the rest are younger
            dropped.append(self._drop(stamp, "timeout"))
        return dropped

    def abandon_before(self, stamp_ns: int) -> int:
        """Gives up the incomplete sets stamped before ``stamp_ns`` without counting them as
        drops (``abandoned``): a receiver that took that step needs no older one (copies of a step
        that a simulator re-published for late subscribers, say). Returns how many."""
        old = [s for s in self._pending if s < stamp_ns]
        for stamp in old:
            del self._pending[stamp]
            self._remember(stamp)
        self.stats.abandoned += len(old)
        return len(old)

    def _slot(self, stamp_ns: int, arrival_ns: int | None) -> _Pending | None:
        """The pending set of ``stamp_ns``, created if new; None for a finished stamp."""
        pending = self._pending.get(stamp_ns)
        if pending is not None:
            return pending
        if stamp_ns in self._finished:
            self.stats.late += 1
            return None
        now = self._clock() if arrival_ns is None else arrival_ns
        self.expire(now)
        while len(self._pending) >= self.max_pending:
            self._drop(next(iter(self._pending)), "overflow")
        pending = _Pending(self.num_views, now)
        self._pending[stamp_ns] = pending
        return pending

    def _finish_if_complete(self, stamp_ns: int, pending: _Pending) -> SyncedStep | None:
        if not pending.complete():
            return None
        del self._pending[stamp_ns]
        self._remember(stamp_ns)
        self.stats.completed += 1
        names, positions, velocities = pending.joints
        return SyncedStep(**StepInfo.of(pending.info).info_fields(), images=list(pending.images), joint_names=names,
                          joint_positions=positions, joint_velocities=velocities, stamp_ns=stamp_ns)

    def _drop(self, stamp_ns: int, reason: str) -> DroppedSet:
        pending = self._pending.pop(stamp_ns)
        self._remember(stamp_ns)
        missing = pending.missing()
        self.stats.missing.update(missing)
        if reason == "timeout":
            self.stats.dropped_timeout += 1
        else:
            self.stats.dropped_overflow += 1
        return DroppedSet(stamp_ns, missing, reason)

    def _remember(self, stamp_ns: int) -> None:
        self._finished.add(stamp_ns)
        self._finished_order.append(stamp_ns)
        if len(self._finished_order) > self._finished_capacity:
            self._finished.discard(self._finished_order.popleft())
