"""The recorder's core: one simulator's raw CDR messages, as the recorder node receives
them, routed into one MCAP file per episode, camera images as they came or compressed (JPEG,
PNG) as image_transport sends them."""

from __future__ import annotations

import json
import os
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vibr_interface import (ACTION_TOPIC, IMAGE_TYPE, JOINT_STATES_TOPIC, STEP_INFO_TOPIC, STEP_INFO_TYPE, StepInfo,
                            camera_info_topic, camera_topic, compressed_topic, full_topic, stamp_ns, topic_type)
from vibr_learner.observations.images import decode_image

from .cdr import cdr_stamp_ns, decoder, encode_compressed_image
from .writer import DEFAULT_CHUNK_SIZE, MCAP_SUFFIX, PART_SUFFIX, EpisodeWriter, episode_metadata

IMAGE_CODECS = ("jpeg", "png")  # what camera images can be recorded as, besides raw

@dataclass
class RecorderStats:
    """What the recorder wrote and what it could not place."""

    messages: int = 0
    steps: int = 0
    episodes: int = 0
    late: int = 0          # a message for an episode whose file was already closed
    repeated: int = 0      # a copy of a message already recorded (a lockstep simulator republishes its waiting step)
    orphaned: int = 0      # a message whose step_info never came, written where it fits
    step_gaps: int = 0     # step_info messages missed: gaps in step_index, and the first steps of an episode
    missing: Counter = field(default_factory=Counter)  # per topic: steps recorded without it

    def as_dict(self) -> dict[str, Any]:
        return {"messages": self.messages, "steps": self.steps, "episodes": self.episodes, "late": self.late,
                "repeated": self.repeated,
                "orphaned": self.orphaned, "step_gaps": self.step_gaps, "missing": dict(self.missing)}


class _OpenEpisode:
    __slots__ = ("writer", "episode_index", "first_stamp", "last_info_stamp", "last_step_index", "parts",
                 "ended_ns")

    def __init__(self, writer: EpisodeWriter, episode_index: int, stamp: int, step_index: int) -> None:
        self.writer = writer
        self.episode_index = episode_index
        self.first_stamp = stamp
        self.last_info_stamp = stamp
        self.last_step_index = step_index
        self.parts: dict[int, set[str]] = defaultdict(set)  # stamp -> relative topics seen
        self.ended_ns: int | None = None  # log time of the last step's step_info


class EpisodeRecorder:
    """Routes one simulator's raw CDR messages into one MCAP file per episode.

    The simulator publishes a step's images and joint state before its ``step_info``, and only
    ``step_info`` says which episode a stamp belongs to, so messages of a stamp not yet
    announced wait (at most ``max_buffered_stamps`` stamps) until its ``step_info`` comes.
    Stamps increase within one simulator. An episode's file is closed ``linger_s`` after its
    last step's ``step_info`` (messages of other topics may still be on their way: the action
    answering the step before it), when the next episode starts, or by ``close()``; the node
    calls ``poll()`` periodically so that happens without further traffic. Files are named
    ``<prefix>[<namespace>-]episode_<index>.mcap`` in ``output_dir``. With ``image_codec``
    (jpeg or png) camera images are stored as ``sensor_msgs/CompressedImage`` on
    ``camera_<k>/image_raw/compressed``, as image_transport's compressed transport sends them.
    Each camera's ``camera_<k>/camera_info`` is recorded beside its images as it came (and
    counted missing from a step once that camera has sent one).
    """

    def __init__(self, output_dir: str | os.PathLike, num_views: int, namespace: str = "",
                 seed: int | None = None, prefix: str | None = None, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 max_buffered_stamps: int = 64, linger_s: float = 1.0, record_action: bool = True,
                 image_codec: str | None = None, jpeg_quality: int = 90) -> None:
        if image_codec is not None and image_codec not in IMAGE_CODECS:
            raise ValueError(f"image codec must be one of {', '.join(IMAGE_CODECS)} (or none), got {image_codec!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be within 1..100, got {jpeg_quality!r}")
        self.image_codec = image_codec
        self.jpeg_quality = int(jpeg_quality)
        self.output_dir = Path(output_dir)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.num_views = num_views
        self.namespace = namespace.strip("/")
        self.seed = seed
        self.prefix = prefix if prefix is not None else time.strftime("rec-%Y%m%dT%H%M%SZ-", time.gmtime())
        self.chunk_size = chunk_size
        self.max_buffered_stamps = max_buffered_stamps
        self.linger_ns = int(linger_s * 1e9)
        self.stats = RecorderStats()
        self.files: list[Path] = []
        self._current: _OpenEpisode | None = None
        self._closed_until = -1  # last stamp of the episodes closed so far
        self._buffer: dict[int, list[tuple[str, bytes, int, int]]] = {}
        self._decode_step_info = decoder(STEP_INFO_TYPE)
        self._decode_image = decoder(IMAGE_TYPE)
        self._expected = [camera_topic(k, compressed=image_codec is not None) for k in range(num_views)]
        self._expected.append(JOINT_STATES_TOPIC)
        if record_action:
            self._expected.append(ACTION_TOPIC)
        # A camera's intrinsics are expected once it has sent them: a rig's camera may have none.
        self._camera_infos = {camera_info_topic(k) for k in range(num_views)}

    def add(self, relative_topic: str, cdr: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Takes one message of ``relative_topic`` (e.g. ``camera_0/image_raw``) as CDR bytes."""
        if topic_type(relative_topic) == IMAGE_TYPE and self.image_codec is not None:
            relative_topic, cdr = compressed_topic(relative_topic), self._compress(cdr)
        self.poll(log_time_ns)
        if relative_topic in self._camera_infos and relative_topic not in self._expected:
            self._expected.append(relative_topic)
        stamp = cdr_stamp_ns(cdr)
        item = (relative_topic, bytes(cdr), log_time_ns, log_time_ns if publish_time_ns is None else publish_time_ns)
        if relative_topic == STEP_INFO_TOPIC:
            self._add_step_info(stamp, item)
            return
        current = self._current
        if current is not None and current.first_stamp <= stamp <= current.last_info_stamp:
            self._write(current, stamp, item)
        elif stamp <= self._closed_until or (current is not None and stamp < current.first_stamp):
            self.stats.late += 1
        else:
            self._buffer.setdefault(stamp, []).append(item)
            while len(self._buffer) > self.max_buffered_stamps:
                oldest = min(self._buffer)
                self._flush_orphans(oldest)

    def _compress(self, cdr: bytes) -> bytes:
        """A raw ``sensor_msgs/Image`` (CDR) as the CompressedImage (CDR) that is recorded instead."""
        msg = self._decode_image(bytes(cdr))
        rgb = decode_image(msg.encoding, msg.height, msg.width, msg.step, msg.data)
        return encode_compressed_image(stamp_ns(msg.header.stamp), rgb, self.image_codec, self.jpeg_quality,
                                       msg.header.frame_id)

    def poll(self, now_ns: int) -> None:
        """Closes the open episode once ``linger_s`` passed since its last step arrived."""
        current = self._current
        if current is not None and current.ended_ns is not None and now_ns - current.ended_ns > self.linger_ns:
            self._close_current()

    def close(self) -> list[Path]:
        """Writes what is still buffered and closes the open episode; returns all files written."""
        for stamp in sorted(self._buffer):
            self._flush_orphans(stamp)
        self._close_current()
        return self.files

    def _add_step_info(self, stamp: int, item: tuple[str, bytes, int, int]) -> None:
        info = StepInfo.of(self._decode_step_info(item[1]))
        episode_index, step_index = info.episode_index, info.step_index
        current = self._current
        if current is not None and episode_index == current.episode_index:
            if stamp == current.last_info_stamp:
                self.stats.repeated += 1  # the simulator published its waiting step again
                return
            if stamp < current.last_info_stamp:
                self.stats.late += 1  # a reordered step_info
                return
            self.stats.step_gaps += max(0, step_index - current.last_step_index - 1)
        elif stamp <= self._closed_until or (current is not None and stamp < current.last_info_stamp):
            self.stats.late += 1  # step_info of an episode already closed
            return
        else:
            for older in sorted(s for s in self._buffer if s < stamp):
                self._flush_orphans(older)  # they belong to the episode that ends now
            self._close_current()
            if self.stats.episodes:  # listening already, it missed this episode's first steps
                self.stats.step_gaps += step_index
            self._open(info, episode_index, stamp, step_index)  # the first one may start past step 0: joined late
            current = self._current
        current.last_info_stamp = stamp
        current.last_step_index = step_index
        for older in sorted(s for s in self._buffer if s < stamp):
            self._flush_orphans(older)
        for buffered in self._buffer.pop(stamp, []):
            self._write(current, stamp, buffered)
        self._write(current, stamp, item)
        self.stats.steps += 1
        if info.last:
            current.ended_ns = item[2]

    def _open(self, info: StepInfo, episode_index: int, stamp: int, step_index: int) -> None:
        ns = f"{self.namespace.replace('/', '_')}-" if self.namespace else ""
        stem = f"{self.prefix}{ns}episode_{episode_index:06d}"
        path, n = self.output_dir / f"{stem}{MCAP_SUFFIX}", 0
        while path.exists() or path.with_name(path.name + PART_SUFFIX).exists():  # never overwrite a recording
            n += 1
            path = self.output_dir / f"{stem}-{n}{MCAP_SUFFIX}"
        metadata = episode_metadata(
            task=info.task, observers=info.observer_names, seed=self.seed, num_views=self.num_views,
            namespace=self.namespace, episode_index=episode_index, action_repeat=info.action_repeat)
        writer = EpisodeWriter(path, metadata, chunk_size=self.chunk_size)
        for relative in self._expected + [STEP_INFO_TOPIC]:  # every topic listed, even one left empty
            writer.channel(full_topic(self.namespace, relative), topic_type(relative))
        self._current = _OpenEpisode(writer, episode_index, stamp, step_index)
        self.stats.episodes += 1

    def _close_current(self) -> None:
        current = self._current
        if current is None:
            return
        self._current = None
        self._closed_until = max(self._closed_until, current.last_info_stamp)
        missing = Counter()
        for seen in current.parts.values():
            if STEP_INFO_TOPIC not in seen:
                continue
            for topic in self._expected:
                if topic not in seen:
                    missing[topic] += 1
        # The last step of an episode is answered by no action.
        if missing[ACTION_TOPIC]:
            missing[ACTION_TOPIC] -= 1
        missing = +missing
        self.stats.missing.update(missing)
        current.writer.add_metadata("vibr_recording", {
            "steps": str(sum(1 for seen in current.parts.values() if STEP_INFO_TOPIC in seen)),
            "missing": json.dumps(dict(missing))})
        self.files.append(current.writer.close())

    def _flush_orphans(self, stamp: int) -> None:
        items = self._buffer.pop(stamp, [])
        current = self._current
        if current is None or stamp < current.first_stamp:
            self.stats.late += len(items)
            return
        self.stats.orphaned += len(items)
        for item in items:
            self._write(current, stamp, item)

    def _write(self, current: _OpenEpisode, stamp: int, item: tuple[str, bytes, int, int]) -> None:
        relative, cdr, log_time, publish_time = item
        if relative in current.parts[stamp]:
            self.stats.repeated += 1  # the first copy is kept
            return
        current.writer.write(full_topic(self.namespace, relative), topic_type(relative), cdr, log_time, publish_time)
        current.parts[stamp].add(relative)
        self.stats.messages += 1


