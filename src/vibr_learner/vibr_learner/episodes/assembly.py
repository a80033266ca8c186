"""Episodes from MCAP files: ours and those of ``ros2 bag record -s mcap`` (same topics, any
namespace, several namespaces per file; camera topics as ``sensor_msgs/Image`` or as
``<camera>/compressed`` ``sensor_msgs/CompressedImage``), steps joined by
:class:`~vibr_learner.observations.sync.StepSynchronizer`."""

from __future__ import annotations

import logging
import os
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
from mcap.records import Channel
from mcap_ros2.decoder import DecoderFactory

from vibr_interface import (JOINT_STATES_TOPIC, STATE_TOPICS, STEP_INFO_TOPIC, camera_info_of, camera_of,
                            camera_topic, full_topic, split_topic, stamp_ns, topic_type)
from vibr_learner.observations.images import decode_compressed, decode_image
from vibr_learner.observations.sync import StepSynchronizer, SyncedStep

from .definitions import normal_type
from .reader import McapError, RawFile, mcap_files, read_raw
from .writer import METADATA_NAME

log = logging.getLogger(__name__)

@dataclass
class Episode:
    """One recorded episode: its steps in order and the action that answered each step."""

    path: str
    namespace: str
    episode_index: int
    steps: list[SyncedStep]
    actions: dict[int, np.ndarray]  # step_index -> action (task units) sent in answer to that step
    metadata: dict[str, str] = field(default_factory=dict)
    missing: Counter = field(default_factory=Counter)  # steps dropped, per absent part

    @property
    def complete(self) -> bool:
        """True when the episode starts at its first step and ends at its last."""
        return bool(self.steps) and self.steps[0].first and self.steps[-1].last

    @property
    def episode_return(self) -> float:
        return float(sum(s.reward for s in self.steps if not s.first))


def _assemble(path: Path, raw: RawFile, num_views: int | None) -> list[Episode]:
    topics = sorted({c.topic for c in raw.channels.values()})
    by_namespace: dict[str, dict[str, Channel]] = defaultdict(dict)
    for channel in raw.channels.values():
        split = split_topic(channel.topic)
        if split is None:
            continue
        ns, relative = split
        schema = raw.schemas.get(channel.schema_id)
        expected = topic_type(relative)
        if schema is None or normal_type(schema.name) != expected:
            found = schema.name if schema is not None else "no schema"
            raise McapError(path, f"topic {channel.topic} has type {found}, expected {expected}")
        if channel.message_encoding != "cdr":
            raise McapError(path, f"topic {channel.topic} is encoded {channel.message_encoding!r}, expected 'cdr'")
        by_namespace[ns][relative] = channel
    meta = raw.metadata.get(METADATA_NAME, {})
    episodes: list[Episode] = []
    namespaces = [ns for ns, chans in by_namespace.items() if STEP_INFO_TOPIC in chans]
    if not namespaces:
        raise McapError(path, f"no step_info topic; topics present: {', '.join(topics) or 'none'}")
    for ns in sorted(namespaces):
        chans = by_namespace[ns]
        cameras = {camera[0] for camera in map(camera_of, chans) if camera}
        views = num_views if num_views is not None else (
            int(meta["num_views"]) if meta.get("num_views") else len(cameras))
        absent = [full_topic(ns, camera_topic(k)) for k in range(views) if k not in cameras]
        absent += [full_topic(ns, r) for r in STATE_TOPICS if r not in chans]
        if views == 0 or absent:
            raise McapError(path, f"missing topics {', '.join(absent) or 'camera_<k>/image_raw'}; "
                                  f"topics present: {', '.join(topics)}")
        episodes += _assemble_namespace(path, raw, ns, chans, views, meta)
    return episodes


def _assemble_namespace(path: Path, raw: RawFile, ns: str, chans: dict[str, Channel], views: int,
                        meta: dict[str, str]) -> list[Episode]:
    factory = DecoderFactory()
    role = {}
    for relative, channel in chans.items():
        if camera_info_of(relative) is not None:
            continue  # a camera's intrinsics: recorded beside its images, no part of a step
        view, compressed = camera_of(relative) or (None, False)
        if view is not None and (view >= views or (compressed and camera_topic(view) in chans)):
            continue  # a view beyond those used, or a compressed copy of a raw stream that is read instead
        role[channel.id] = (relative, view, factory.decoder_for("cdr", raw.schemas[channel.schema_id]))
    sync = StepSynchronizer(views, timeout_s=3600.0, max_pending=1 << 20)
    actions: dict[tuple[int, int], np.ndarray] = {}
    rejected: set[str] = set()
    steps: list[SyncedStep] = []
    for message in raw.messages:
        if message.channel_id not in role:
            continue
        relative, view, decode = role[message.channel_id]
        msg = decode(message.data)
        stamp = stamp_ns(msg.header.stamp)
        done = None
        if view is not None:
            try:
                if hasattr(msg, "format"):  # sensor_msgs/CompressedImage
                    rgb = decode_compressed(msg.format, msg.data)
                else:
                    rgb = decode_image(msg.encoding, msg.height, msg.width, msg.step, msg.data)
            except ValueError as err:
                if relative not in rejected:
                    rejected.add(relative)
                    log.warning("%s: rejecting images on %s: %s", path, full_topic(ns, relative), err)
                continue
            done = sync.add_image(view, stamp, rgb, arrival_ns=message.log_time)
        elif relative == JOINT_STATES_TOPIC:
            done = sync.add_joint_state(stamp, msg.name, msg.position, msg.velocity, arrival_ns=message.log_time)
        elif relative == STEP_INFO_TOPIC:
            done = sync.add_step_info(stamp, msg, arrival_ns=message.log_time)
        else:
            actions[(int(msg.episode_index), int(msg.step_index))] = np.asarray(msg.data, dtype=np.float64)
        if done is not None:
            steps.append(done)
    dropped = sync.expire(np.iinfo(np.int64).max)
    by_episode: dict[int, list[SyncedStep]] = defaultdict(list)
    for step in steps:
        by_episode[step.episode_index].append(step)
    episodes = []
    for index in sorted(by_episode):
        ep_steps = sorted(by_episode[index], key=lambda s: s.step_index)
        ep_actions = {s: a for (e, s), a in actions.items() if e == index}
        episodes.append(Episode(str(path), ns, index, ep_steps, ep_actions, dict(meta)))
    for d in dropped:  # a dropped set counts against the episode whose stamps it falls among
        owners = [ep for ep in episodes if ep.steps[0].stamp_ns <= d.stamp_ns] or episodes[:1]
        for owner in owners[-1:]:
            owner.missing.update(d.missing)
    return episodes


def iter_episodes(paths: str | os.PathLike | Iterable[str | os.PathLike], salvage: bool = False,
                  num_views: int | None = None) -> Iterator[Episode]:
    """Yields the episodes of MCAP files (or of every ``*.mcap`` in a folder), file by file.

    Unfinished ``.part`` files in a folder (a recorder still writing, or killed) are skipped
    with a warning unless ``salvage``; named explicitly, they are read like any file.
    ``num_views`` defaults to the file's metadata record, else to the camera topics present.
    Raises :class:`McapError` for a file that is truncated or corrupt (unless ``salvage``),
    that lacks a needed topic (listing those present), or has a topic of the wrong type.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    for path in mcap_files(paths, salvage):
        if not path.is_file():
            raise McapError(path, "no such file")
        yield from _assemble(path, read_raw(path, salvage), num_views)


def read_episodes(paths: str | os.PathLike | Iterable[str | os.PathLike], salvage: bool = False,
                  num_views: int | None = None) -> list[Episode]:
    """All episodes of ``paths`` (see :func:`iter_episodes`)."""
    return list(iter_episodes(paths, salvage=salvage, num_views=num_views))


