"""Sets of frames from free-running cameras, as message_filters' ApproximateTime defines them,
and which cameras are in the set at all.

A real rig's cameras are not synchronized: each has its own clock, rate and dropped frames,
so their stamps never agree. A set is one frame per live camera, all stamped within
``max_skew_s`` of each other (message_filters' slop); the newest such set is what the policy
acts on. A camera whose next frame is overdue (``LATE_INTERVALS`` of its own frame intervals
plus the skew) sits out the sets until it comes, so the others go on at once; one from which no
frame came for ``image_timeout_s``, or whose stamps stopped advancing for that long (a driver
republishing its last frame), has failed (``silent``, ``stalled``: what the diagnostics and the
log say). Either way the others go on without it, down to ``min_cameras``, and it comes back
with its next advancing frame. Fewer cameras than that make no set, and the policy node's
watchdog then sends the safe action.
"""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import dataclass

import numpy as np

LIVE, SILENT, STALLED, WAITING = "live", "silent", "stalled", "waiting"
LATE_INTERVALS = 1.5  # a camera's frame is overdue after this many of its frame intervals (plus the skew)


@dataclass(frozen=True)
class CameraSet:
    """Frames of the cameras ``views`` (ascending), ``[len(views), H, W, 3] uint8``; ``stamp_ns``
    is the newest frame's stamp, ``skew_ns`` the spread of the set's stamps."""

    views: tuple[int, ...]
    stamps_ns: tuple[int, ...]
    frames: np.ndarray

    @property
    def stamp_ns(self) -> int:
        return max(self.stamps_ns)

    @property
    def skew_ns(self) -> int:
        return max(self.stamps_ns) - min(self.stamps_ns)


@dataclass(frozen=True)
class CameraReport:
    """One camera as the diagnostics show it."""

    view: int
    state: str  # live, silent (no frame for image_timeout_s), stalled (stamps not advancing), waiting (none yet)
    rate_hz: float | None  # from the stamps of its recent frames
    skew_ms: float | None  # its frame's stamp against the newest of the last set it was in


class _Camera:
    __slots__ = ("frames", "intervals", "last_stamp_ns", "last_advance_s", "last_arrival_s", "state", "skew_ns")

    def __init__(self, queue_size: int) -> None:
        self.frames: deque[tuple[int, np.ndarray]] = deque(maxlen=queue_size)  # (stamp, frame), stamps rising
        self.intervals: deque[int] = deque(maxlen=16)
        self.last_stamp_ns: int | None = None  # kept when the frames are dropped: a repeat stays a repeat
        self.last_arrival_s: float | None = None
        self.last_advance_s: float | None = None
        self.state = WAITING
        self.skew_ns: int | None = None


class ApproximateTimeJoiner:
    """Joins free-running cameras' frames into sets (see the module).

    ``add_frame`` for every frame as it comes; ``newest_set`` for the newest set not handed out
    before (None if there is none); ``changes`` for the cameras' state changes since the last
    call, each once, for the log; ``reports`` for the diagnostics."""

    def __init__(self, num_views: int, max_skew_s: float, image_timeout_s: float, min_cameras: int = 1,
                 queue_size: int = 8, now_s: float = 0.0) -> None:
        if num_views < 1:
            raise ValueError(f"num_views must be at least 1, got {num_views}")
        if not max_skew_s > 0:
            raise ValueError(f"max_skew_s must be positive, got {max_skew_s!r}")
        if not image_timeout_s > 0:
            raise ValueError(f"image_timeout_s must be positive, got {image_timeout_s!r}")
        if not 1 <= min_cameras <= num_views:
            raise ValueError(f"min_cameras must be between 1 and the {num_views} camera(s), got {min_cameras}")
        self.num_views = num_views
        self.max_skew_ns = round(max_skew_s * 1e9)
        self.image_timeout_s = float(image_timeout_s)
        self.min_cameras = min_cameras
        self._queue_size = queue_size
        self.sets = 0
        self.start(now_s)

    def start(self, now_s: float) -> None:
        """Forgets every frame and camera state (the node's activation): a camera not heard from
        within ``image_timeout_s`` of ``now_s`` is silent (``waiting`` until then; the sets go on
        without it, as without any camera that has not sent a frame)."""
        self._cameras = [_Camera(self._queue_size) for _ in range(self.num_views)]
        self._started_s = now_s
        self._handed_ns: int | None = None  # the newest stamp of the last set handed out
        self._changes: list[tuple[int, str, str]] = []

    def add_frame(self, view: int, stamp_ns: int, frame: np.ndarray, now_s: float) -> None:
        """Camera ``view``'s frame stamped ``stamp_ns``, received at ``now_s`` (monotonic s)."""
        if not 0 <= view < self.num_views:
            raise ValueError(f"view {view} is outside 0..{self.num_views - 1}")
        camera = self._cameras[view]
        camera.last_arrival_s = now_s
        last = camera.last_stamp_ns
        if last is not None and stamp_ns == last:
            self._update(now_s)
            return  # the same frame again: no news
        if last is not None and stamp_ns < last:  # the camera's clock went back (a restart): start again
            camera.frames.clear()
            camera.intervals.clear()
        elif camera.frames:
            camera.intervals.append(stamp_ns - camera.frames[-1][0])
        camera.last_stamp_ns = stamp_ns
        camera.frames.append((stamp_ns, frame))
        camera.last_advance_s = now_s
        self._update(now_s)

    def _update(self, now_s: float) -> None:
        """Each camera's state at ``now_s``; a change is queued for ``changes``."""
        for view, camera in enumerate(self._cameras):
            if camera.last_arrival_s is None:
                state = WAITING if now_s - self._started_s <= self.image_timeout_s else SILENT
            elif now_s - camera.last_arrival_s > self.image_timeout_s:
                state = SILENT
            elif now_s - camera.last_advance_s > self.image_timeout_s:
                state = STALLED
            else:
                state = LIVE
            if state != camera.state:
                if state != LIVE:
                    camera.frames.clear()  # what it sent before its silence is no longer the present
                    camera.intervals.clear()
                self._changes.append((view, camera.state, state))
                camera.state = state

    def live_views(self, now_s: float) -> list[int]:
        """The cameras that are live and whose next frame is not overdue: the ones a set holds."""
        self._update(now_s)
        return [v for v, c in enumerate(self._cameras) if c.state == LIVE and not self._overdue(c, now_s)]

    def _overdue(self, camera: _Camera, now_s: float) -> bool:
        if not camera.intervals:
            return False
        interval_s = statistics.median(camera.intervals) / 1e9
        return now_s - camera.last_arrival_s > LATE_INTERVALS * interval_s + self.max_skew_ns / 1e9

    def newest_set(self, now_s: float) -> CameraSet | None:
        """The newest set of the cameras that ``live_views`` names whose newest frame is newer
        than the last set's, or None (none, or fewer than ``min_cameras`` cameras)."""
        views = self.live_views(now_s)
        if len(views) < self.min_cameras:
            return None
        best: tuple[int, list[tuple[int, np.ndarray]]] | None = None
        for lo in sorted({s for v in views for s, _ in self._cameras[v].frames}, reverse=True):
            hi = lo + self.max_skew_ns
            chosen = []
            for v in views:
                inside = [f for f in self._cameras[v].frames if lo <= f[0] <= hi]
                if not inside:
                    break
                chosen.append(inside[-1])  # the newest of the camera's frames in the window
            else:
                best = (lo, chosen)
                break  # windows are tried newest first: the first complete one is the newest set
        if best is None:
            return None
        stamps = tuple(s for s, _ in best[1])
        if self._handed_ns is not None and max(stamps) <= self._handed_ns:
            return None
        self._handed_ns = max(stamps)
        for v, stamp in zip(views, stamps):
            self._cameras[v].skew_ns = stamp - max(stamps)
        self.sets += 1
        return CameraSet(tuple(views), stamps, np.stack([f for _, f in best[1]]))

    def changes(self, now_s: float) -> list[tuple[int, str, str]]:
        """(view, old state, new state) of every change since the last call."""
        self._update(now_s)
        changes, self._changes = self._changes, []
        return changes

    def states(self) -> list[str]:
        """Each camera's state as of the last frame or call."""
        return [c.state for c in self._cameras]

    def reports(self, now_s: float) -> list[CameraReport]:
        self._update(now_s)
        return [CameraReport(v, c.state, 1e9 / statistics.median(c.intervals) if c.intervals else None,
                             c.skew_ns / 1e6 if c.skew_ns is not None else None)
                for v, c in enumerate(self._cameras)]
