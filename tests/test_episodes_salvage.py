"""Salvaging a cut MCAP file, swept over every kind of cut: the salvaged steps are exactly those
whose messages all lie in chunks written completely before the cut, as computed from the intact
file's own chunk index."""

from __future__ import annotations

import pytest
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from test_episodes import assert_same_steps, record_cartpole, write_episode

from vibr_learner.episodes import McapError, read_episodes


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    steps, actions = record_cartpole(16)
    path = write_episode(tmp_path_factory.mktemp("salvage") / "full", steps, actions, chunk_size=8 * 1024,
                         compression="zstd")
    chunks, topics = [], {}  # per chunk in file order: start, end offset, (topic, log time) of its messages
    with open(path, "rb") as f:
        start = f.tell()
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                inner = set()
                for rec in breakup_chunk(record):
                    if isinstance(rec, Channel):
                        topics[rec.id] = rec.topic
                    elif isinstance(rec, Message):
                        inner.add((topics[rec.channel_id], rec.log_time))
                chunks.append((start, f.tell(), inner))
            start = f.tell()
    with open(path, "rb") as f:  # the chunk index the writer recorded agrees
        index = sorted((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length)
                       for c in make_reader(f).get_summary().chunk_indexes)
    assert [(a, b) for a, b, _ in chunks] == index
    assert len(chunks) >= 4
    return steps, path, path.read_bytes(), chunks


def _expected_steps(steps, chunks, cut: int) -> list:
    """The steps whose 2 images, joint state and step info all lie in chunks ending by ``cut``."""
    kept = set().union(*[inner for _, end, inner in chunks if end <= cut])
    topics = ("/camera_0/image_raw", "/camera_1/image_raw", "/joint_states", "/step_info")
    return [s for s in steps if all((t, s.stamp_ns) in kept for t in topics)]


def test_salvage_keeps_exactly_the_steps_of_the_complete_chunks(recording, tmp_path):
    steps, path, data, chunks = recording
    first_chunk = chunks[0][0]
    footer = len(data) - 8 - 29  # the footer record (29 bytes) and the closing magic
    cuts = {"after the header": first_chunk, "summary start": chunks[-1][1],
            "in the summary": (chunks[-1][1] + footer) // 2,
            "before the footer": footer}
    for i, (start, end, _) in enumerate(chunks):
        cuts[f"chunk {i} boundary"] = end
        cuts[f"chunk {i} middle"] = (start + end) // 2
        cuts[f"chunk {i} first byte"] = start + 1
    seen = set()
    for name, cut in sorted(cuts.items(), key=lambda kv: kv[1]):
        cut_path = tmp_path / f"cut-{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        with pytest.raises(McapError, match="salvage"):
            read_episodes(cut_path)
        expected = _expected_steps(steps, chunks, cut)
        if not expected:  # no complete chunk holds a step: said so, nothing made up
            with pytest.raises(McapError, match="no step_info topic|no complete"):
                read_episodes(cut_path, salvage=True)
            seen.add(0)
            continue
        episodes = read_episodes(cut_path, salvage=True)
        got = episodes[0].steps
        assert [s.step_index for s in got] == [s.step_index for s in expected], name
        assert_same_steps(got, expected)
        assert not episodes[0].complete or len(got) == len(steps)
        seen.add(len(expected))
    assert 0 in seen and len(steps) in seen and len(seen) >= 4  # the sweep saw none, some and all steps
    # Only the closing magic missing: the footer was written, every record is there.
    cut_path = tmp_path / "no-magic.mcap"
    cut_path.write_bytes(data[:-8])
    assert_same_steps(read_episodes(cut_path)[0].steps, steps)
