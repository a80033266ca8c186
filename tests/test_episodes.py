"""MCAP episodes: write and read back (camera topics raw or compressed), truncated and corrupt
files, rosbag2-style files, missing topics, unknown encodings, the per-episode recorder core
(raw or recording JPEG), and replay filling."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from dm_control import suite
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message

from tests.test_observations_images import psnr
from vibr_interface import ACTION_TYPE, COMPRESSED_IMAGE_TYPE, IMAGE_TYPE, JOINT_STATE_TYPE, STEP_INFO_TYPE, Qos
from vibr_learner.episodes import (EpisodeRecorder, EpisodeWriter, McapError, episode_metadata, fill_replay,
                                   read_episodes)
from vibr_learner.episodes.cdr import (encode_action, encode_compressed_image, encode_image, encode_joint_state,
                                       encode_step_info)
from vibr_learner.episodes.definitions import message_definition
from vibr_learner.episodes.writer import offered_qos_yaml
from vibr_learner.training.replay import MultiViewReplay
from vibr_learner.observations.sync import SyncedStep

T0 = 1_765_000_000_000_000_000
DT = 40_000_000


def record_cartpole(steps: int, seed: int = 0, episode_index: int = 0):
    """A real cartpole episode rendered by MuJoCo from two cameras: (steps, actions)."""
    env = suite.load("cartpole", "swingup", task_kwargs={"random": seed})
    rng = np.random.default_rng(seed)
    ts = env.reset()
    out, actions = [], []
    for t in range(steps):
        physics = env.physics
        out.append(SyncedStep(
            images=[physics.render(84, 84, camera_id=k) for k in (0, 1)],
            reward=0.0 if t == 0 else float(ts.reward), discount=1.0, first=t == 0, last=t == steps - 1,
            episode_index=episode_index, step_index=t, joint_names=["slider", "hinge_1"],
            joint_positions=physics.data.qpos.copy(), joint_velocities=physics.data.qvel.copy(),
            stamp_ns=T0 + t * DT, observer_names=["C0-train-cam0-seed1", "C0-train-cam1-seed2"]))
        if t < steps - 1:
            action = rng.uniform(-1, 1, size=1)
            actions.append(action)
            ts = env.step(action)
    return out, actions


@pytest.fixture(scope="module")
def cartpole():
    return record_cartpole(24)


def write_episode(path, steps, actions, namespace="", chunk_size=16 * 1024, image_codec=None, **kwargs):
    meta = episode_metadata(task="cartpole_swingup", observers=steps[0].observer_names, seed=7, num_views=2,
                            namespace=namespace, episode_index=steps[0].episode_index, action_repeat=8)
    with EpisodeWriter(path, meta, chunk_size=chunk_size, **kwargs) as writer:
        for t, step in enumerate(steps):
            writer.write_step(step, step.stamp_ns, namespace=namespace, task="cartpole_swingup", action_repeat=8,
                              image_codec=image_codec)
            if t < len(actions):
                writer.write_action(step.stamp_ns, step.episode_index, step.step_index, actions[t],
                                    namespace=namespace, log_time_ns=step.stamp_ns + 1000)
    return writer.path


def assert_same_steps(read, written):
    assert [s.step_index for s in read] == [s.step_index for s in written]
    for a, b in zip(read, written):
        for va, vb in zip(a.images, b.images):
            np.testing.assert_array_equal(va, vb)
        assert (a.reward, a.discount, a.first, a.last) == (b.reward, b.discount, b.first, b.last)
        np.testing.assert_array_equal(a.joint_positions, b.joint_positions)
        assert a.stamp_ns == b.stamp_ns and a.observer_names == b.observer_names


def test_written_episode_reads_back_identically(tmp_path, cartpole):
    steps, actions = cartpole
    path = write_episode(tmp_path / "ep0", steps, actions, compression="zstd")
    assert path.name == "ep0.mcap" and path.exists() and not list(tmp_path.glob("*.part"))
    [episode] = read_episodes(path)
    assert episode.complete and episode.episode_index == 0 and episode.namespace == ""
    assert_same_steps(episode.steps, steps)
    assert sorted(episode.actions) == list(range(len(actions)))
    for t, action in enumerate(actions):
        np.testing.assert_array_equal(episode.actions[t], action)
    assert episode.episode_return == pytest.approx(sum(s.reward for s in steps))
    assert episode.metadata["task"] == "cartpole_swingup" and episode.metadata["seed"] == "7"
    assert json.loads(episode.metadata["observers"]) == steps[0].observer_names
    assert "mcap" in json.loads(episode.metadata["versions"])

    # What Foxglove and rosbag2's MCAP plugin rely on.
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert summary.statistics.message_count == len(steps) * 4 + len(actions)
    assert {s.name for s in summary.schemas.values()} == {IMAGE_TYPE, JOINT_STATE_TYPE, STEP_INFO_TYPE, ACTION_TYPE}
    assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
    image_schema = next(s for s in summary.schemas.values() if s.name == IMAGE_TYPE)
    assert "\nMSG: std_msgs/Header\n" in image_schema.data.decode()
    assert "\nMSG: builtin_interfaces/Time\n" in image_schema.data.decode()
    assert {c.topic for c in summary.channels.values()} == {
        "/camera_0/image_raw", "/camera_1/image_raw", "/joint_states", "/step_info", "/action"}
    assert all(c.message_encoding == "cdr" and "offered_qos_profiles" in c.metadata
               for c in summary.channels.values())
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert len(summary.chunk_indexes) > 2
    # A generic ROS 2 MCAP consumer decodes every message from the schemas alone.
    with open(path, "rb") as f:
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len(decoded) == summary.statistics.message_count
    rewards = [m.reward for _, c, _, m in decoded if c.topic == "/step_info"]
    assert rewards == [s.reward for s in steps]


def channel_types(path) -> dict[str, str]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}


def test_compressed_camera_topics_read_back_within_the_codec_error(tmp_path, cartpole):
    """Recordings from real robots often hold only image_transport's compressed streams."""
    steps, actions = cartpole
    png = write_episode(tmp_path / "png", steps, actions, image_codec="png")
    assert channel_types(png)["/camera_1/image_raw/compressed"] == COMPRESSED_IMAGE_TYPE
    assert "/camera_1/image_raw" not in channel_types(png)
    [episode] = read_episodes(png)
    assert_same_steps(episode.steps, steps)  # PNG is lossless
    assert sorted(episode.actions) == list(range(len(actions)))
    [jpeg] = read_episodes(write_episode(tmp_path / "jpeg", steps, actions, image_codec="jpeg"))
    assert [s.step_index for s in jpeg.steps] == [s.step_index for s in steps]
    for read, written in zip(jpeg.steps, steps):
        for a, b in zip(read.images, written.images):
            assert a.shape == b.shape and psnr(a, b) >= 30.0 and not np.array_equal(a, b)


def test_a_raw_stream_is_read_instead_of_its_compressed_copy(tmp_path, cartpole):
    steps, actions = cartpole
    meta = episode_metadata(task="cartpole_swingup", observers=steps[0].observer_names, seed=7, num_views=2)
    with EpisodeWriter(tmp_path / "both", meta) as writer:
        for t, step in enumerate(steps):
            writer.write_step(step, step.stamp_ns, task="cartpole_swingup", action_repeat=8)
            for k, rgb in enumerate(step.images):  # what `ros2 bag record -a` keeps of an image_transport camera
                writer.write(f"/camera_{k}/image_raw/compressed", COMPRESSED_IMAGE_TYPE,
                             encode_compressed_image(step.stamp_ns, rgb, "jpeg", 20), step.stamp_ns)
            if t < len(actions):
                writer.write_action(step.stamp_ns, step.episode_index, step.step_index, actions[t])
    [episode] = read_episodes(writer.path)
    assert_same_steps(episode.steps, steps)  # exact: the raw pixels, not the JPEG ones


def test_file_cut_in_half_gives_clear_error_and_salvaged_prefix(tmp_path, cartpole):
    steps, actions = cartpole
    path = write_episode(tmp_path / "full", steps, actions)
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(McapError) as err:
        read_episodes(cut)
    message = str(err.value)
    assert str(cut) in message and "at byte" in message and "truncated" in message
    assert "salvage" in message and err.value.offset is not None and 0 < err.value.offset < len(data) // 2
    [episode] = read_episodes(cut, salvage=True)
    assert 0 < len(episode.steps) < len(steps)
    assert_same_steps(episode.steps, steps[: len(episode.steps)])
    assert not episode.complete


def test_unfinished_part_file_of_a_killed_writer_is_salvaged(tmp_path, cartpole):
    steps, actions = cartpole
    writer = EpisodeWriter(tmp_path / "killed", {"task": "cartpole_swingup", "num_views": "2"}, chunk_size=16 * 1024)
    for t, step in enumerate(steps[:12]):
        writer.write_step(step, step.stamp_ns)
        writer.write_action(step.stamp_ns, 0, t, actions[t])
    writer._file.flush()  # the process dies here: no footer, still named .part
    part = tmp_path / "killed.mcap.part"
    assert part.exists() and not (tmp_path / "killed.mcap").exists()
    with pytest.raises(McapError, match="without a footer|truncated"):
        read_episodes(part)
    [episode] = read_episodes(part, salvage=True)
    assert 0 < len(episode.steps) <= 12
    assert_same_steps(episode.steps, steps[: len(episode.steps)])
    # In a folder, an unfinished file is skipped (with a warning) unless salvaging.
    assert read_episodes(tmp_path) == []
    assert len(read_episodes(tmp_path, salvage=True)[0].steps) == len(episode.steps)
    writer._file.close()


def test_corrupt_chunk_is_named_with_its_offset(tmp_path, cartpole):
    steps, actions = cartpole
    path = write_episode(tmp_path / "ok", steps, actions)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle: middle + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(McapError) as err:
        read_episodes(bad)
    assert str(bad) in str(err.value) and "CHUNK record" in str(err.value) and "corrupt" in str(err.value)
    salvaged = read_episodes(bad, salvage=True)
    assert_same_steps(salvaged[0].steps, steps[: len(salvaged[0].steps)])


def test_not_an_mcap_file_is_named(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("not a recording\n")
    with pytest.raises(McapError, match=r"notes.mcap at byte 0: not an MCAP file"):
        read_episodes(path)
    with pytest.raises(McapError, match="not an MCAP file"):
        read_episodes(path, salvage=True)
    with pytest.raises(McapError, match="no such file"):
        read_episodes(tmp_path / "absent.mcap")


def write_rosbag2_style(path, episodes_by_ns):
    """A file laid out as ``ros2 bag record -s mcap`` writes it: rclpy-serialized CDR, absolute
    topics under a namespace, offered_qos_profiles per channel, a ``rosbag2`` metadata record,
    unchunked-compression chunks, receive-time log times."""
    from sensor_msgs.msg import Image, JointState
    from vibr_msgs.msg import ActionCommand, StepInfo

    def header(msg, stamp):
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        return msg

    writer = Writer(str(path), chunk_size=786432, compression=CompressionType.NONE)
    writer.start(profile="ros2", library="rosbag2_storage_mcap")
    schema_ids = {t: writer.register_schema(t, "ros2msg", message_definition(t).encode())
                  for t in (IMAGE_TYPE, JOINT_STATE_TYPE, STEP_INFO_TYPE, ACTION_TYPE)}
    channels = {}

    def channel(topic, type_name):
        if topic not in channels:
            channels[topic] = writer.register_channel(topic, "cdr", schema_ids[type_name], {
                "offered_qos_profiles": offered_qos_yaml(Qos(type_name == IMAGE_TYPE, 5)), "topic_type_hash": ""})
        return channels[topic]

    count = 0
    for ns, (steps, actions) in episodes_by_ns.items():
        for t, step in enumerate(steps):
            received = step.stamp_ns + 2_000_000 + count
            for k, rgb in enumerate(step.images):
                img = header(Image(), step.stamp_ns)
                img.height, img.width, img.encoding, img.step = 84, 84, "rgb8", 252
                img.data = rgb.tobytes()
                writer.add_message(channel(f"{ns}/camera_{k}/image_raw", IMAGE_TYPE), received,
                                   serialize_message(img), step.stamp_ns)
            js = header(JointState(), step.stamp_ns)
            js.name = step.joint_names
            js.position, js.velocity = list(step.joint_positions), list(step.joint_velocities)
            writer.add_message(channel(f"{ns}/joint_states", JOINT_STATE_TYPE), received + 1, serialize_message(js),
                               step.stamp_ns)
            info = header(StepInfo(), step.stamp_ns)
            info.episode_index, info.step_index, info.reward, info.discount = (
                step.episode_index, step.step_index, step.reward, step.discount)
            info.first, info.last, info.task, info.action_repeat = step.first, step.last, "cartpole_swingup", 8
            info.observer_names = step.observer_names
            writer.add_message(channel(f"{ns}/step_info", STEP_INFO_TYPE), received + 2, serialize_message(info),
                               step.stamp_ns)
            if t < len(actions):
                cmd = header(ActionCommand(), step.stamp_ns)
                cmd.episode_index, cmd.step_index, cmd.data = step.episode_index, step.step_index, list(actions[t])
                writer.add_message(channel(f"{ns}/action", ACTION_TYPE), received + 3, serialize_message(cmd),
                                   received + 3)
            count += 1
    writer.add_metadata("rosbag2", {"serialized_metadata": "rosbag2_bagfile_information:\n  version: 9\n"})
    writer.finish()


def test_rosbag2_style_file_with_two_namespaces_reads(tmp_path, cartpole):
    steps, actions = cartpole
    other_steps, other_actions = record_cartpole(10, seed=3, episode_index=5)
    path = tmp_path / "rosbag2_0.mcap"
    write_rosbag2_style(path, {"/sim0": (steps, actions), "/robots/sim1": (other_steps, other_actions)})
    episodes = read_episodes(path)
    assert [(e.namespace, e.episode_index) for e in episodes] == [("robots/sim1", 5), ("sim0", 0)]
    assert_same_steps(episodes[1].steps, steps)
    assert_same_steps(episodes[0].steps, other_steps)
    for t, action in enumerate(other_actions):
        np.testing.assert_array_equal(episodes[0].actions[t], action)


def test_missing_topics_are_listed(tmp_path, cartpole):
    steps, actions = cartpole
    path = write_episode(tmp_path / "no_action", steps, [])
    with pytest.raises(McapError) as err:
        read_episodes(path)
    assert "missing topics /action" in str(err.value)
    assert "/camera_0/image_raw" in str(err.value) and "/step_info" in str(err.value)
    with pytest.raises(McapError, match=r"missing topics /camera_2/image_raw"):
        read_episodes(write_episode(tmp_path / "two", steps, actions), num_views=3)


def test_unknown_image_encoding_is_rejected_once_per_topic(tmp_path, cartpole, caplog):
    steps, actions = cartpole
    path = tmp_path / "bayer.mcap"
    from sensor_msgs.msg import Image

    with EpisodeWriter(path, {"num_views": "2"}) as writer:
        for t, step in enumerate(steps[:6]):
            bayer = Image(height=84, width=84, encoding="bayer_rggb8", step=84, data=bytes(84 * 84))
            bayer.header.stamp.sec, bayer.header.stamp.nanosec = divmod(step.stamp_ns, 1_000_000_000)
            writer.write("/camera_0/image_raw", IMAGE_TYPE, encode_image(step.stamp_ns, step.images[0]), step.stamp_ns)
            writer.write("/camera_1/image_raw", IMAGE_TYPE, serialize_message(bayer), step.stamp_ns)
            writer.write("/joint_states", JOINT_STATE_TYPE, encode_joint_state(step.stamp_ns, ["a"], [0], [0]),
                         step.stamp_ns)
            writer.write("/step_info", STEP_INFO_TYPE, encode_step_info(step.stamp_ns, step), step.stamp_ns)
            writer.write("/action", ACTION_TYPE, encode_action(step.stamp_ns, 0, t, actions[t]), step.stamp_ns)
    with caplog.at_level(logging.WARNING, logger="vibr_learner.episodes"):
        episodes = read_episodes(path)
    warnings = [r for r in caplog.records if "bayer_rggb8" in r.getMessage()]
    assert len(warnings) == 1 and "/camera_1/image_raw" in warnings[0].getMessage()
    assert episodes == []  # every step lacks its camera_1 view, so none is complete


def raw_messages(steps, actions):
    """The CDR messages of an episode in the simulator's publishing order."""
    for t, step in enumerate(steps):
        for k, rgb in enumerate(step.images):
            yield f"camera_{k}/image_raw", encode_image(step.stamp_ns, rgb), step.stamp_ns
        yield "joint_states", encode_joint_state(step.stamp_ns, step.joint_names, step.joint_positions,
                                                 step.joint_velocities), step.stamp_ns
        yield "step_info", encode_step_info(step.stamp_ns, step, "cartpole_swingup", 8), step.stamp_ns
        if t < len(actions):
            yield "action", encode_action(step.stamp_ns, step.episode_index, step.step_index, actions[t]), step.stamp_ns


def test_recorder_core_writes_one_file_per_episode(tmp_path, cartpole):
    steps, actions = cartpole
    second, second_actions = record_cartpole(8, seed=1, episode_index=1)
    second = [SyncedStep(**{**s.__dict__, "stamp_ns": s.stamp_ns + 10**12}) for s in second]
    recorder = EpisodeRecorder(tmp_path, num_views=2, namespace="sim0", seed=4, prefix="t-", chunk_size=16 * 1024)
    messages = list(raw_messages(steps, actions)) + list(raw_messages(second, second_actions))
    # One image of step 3 is lost on the way (best-effort), another comes twice late.
    lost = next(i for i, (topic, data, stamp) in enumerate(messages)
                if topic == "camera_1/image_raw" and stamp == steps[3].stamp_ns)
    del messages[lost]
    for topic, data, stamp in messages:
        recorder.add(topic, data, log_time_ns=stamp + 1)
    recorder.add("camera_0/image_raw", encode_image(steps[1].stamp_ns, steps[1].images[0]), log_time_ns=0)
    files = recorder.close()
    assert [f.name for f in files] == ["t-sim0-episode_000000.mcap", "t-sim0-episode_000001.mcap"]
    assert recorder.stats.episodes == 2 and recorder.stats.steps == len(steps) + len(second)
    assert recorder.stats.missing == {"camera_1/image_raw": 1} and recorder.stats.late == 1
    first, last = read_episodes(files)
    assert first.namespace == "sim0" and first.metadata["seed"] == "4" and first.metadata["episode_index"] == "0"
    assert [s.step_index for s in first.steps] == [t for t in range(len(steps)) if t != 3]
    assert first.missing == {"camera_1": 1}
    assert_same_steps(last.steps, second)
    assert last.complete and len(last.actions) == len(second_actions)


def test_first_steps_of_an_episode_missed_are_counted_as_gaps_unless_the_recorder_just_joined(tmp_path, cartpole):
    """A recorder that stalls (a starved process: DDS brings back only the publisher's last few
    step_info) can lose the first steps of an episode; they count as step gaps, as a gap inside
    one does. The first episode it sees may start past step 0 without a gap: it joined late."""
    steps, actions = cartpole
    second, second_actions = record_cartpole(8, seed=1, episode_index=1)
    second = [SyncedStep(**{**s.__dict__, "stamp_ns": s.stamp_ns + 10**12}) for s in second]
    recorder = EpisodeRecorder(tmp_path, num_views=2, seed=4, chunk_size=16 * 1024)
    first_stamps, second_stamps = {s.stamp_ns for s in steps[:5]}, {s.stamp_ns for s in second[:3]}
    for topic, data, stamp in list(raw_messages(steps, actions)) + list(raw_messages(second, second_actions)):
        if stamp not in first_stamps | second_stamps:
            recorder.add(topic, data, log_time_ns=stamp + 1)
    first, last = read_episodes(recorder.close())
    assert recorder.stats.step_gaps == 3 and recorder.stats.steps == len(steps) - 5 + len(second) - 3
    assert first.steps[0].step_index == 5 and last.steps[0].step_index == 3


def test_a_step_the_simulator_publishes_again_is_recorded_once_and_counted(tmp_path, cartpole):
    """A lockstep simulator republishes its waiting step (same stamp) for late joiners: the
    recorder keeps the first copy of each message and counts the copies, none as late."""
    steps, actions = cartpole
    recorder = EpisodeRecorder(tmp_path, num_views=2, namespace="sim0", seed=4, chunk_size=16 * 1024)
    messages = list(raw_messages(steps, actions))
    copies = [m for m in raw_messages(steps[2:3], []) ]  # step 2 again: 2 images, joint state, step_info
    at = max(i for i, (topic, _, stamp) in enumerate(messages) if stamp == steps[2].stamp_ns and topic == "step_info")
    for topic, data, stamp in messages[:at + 1] + copies + messages[at + 1:]:
        recorder.add(topic, data, log_time_ns=stamp + 1)
    [path] = recorder.close()
    assert recorder.stats.repeated == len(copies) == 4 and recorder.stats.late == 0
    [episode] = read_episodes(path)
    assert_same_steps(episode.steps, steps)


def test_recorder_core_can_record_camera_images_as_jpeg(tmp_path, cartpole):
    steps, actions = cartpole
    recorder = EpisodeRecorder(tmp_path, num_views=2, prefix="j-", image_codec="jpeg", jpeg_quality=90)
    for topic, data, stamp in raw_messages(steps, actions):
        recorder.add(topic, data, log_time_ns=stamp + 1)
    [path] = recorder.close()
    assert recorder.stats.missing == {} and recorder.stats.steps == len(steps)
    types = channel_types(path)
    assert types["/camera_0/image_raw/compressed"] == COMPRESSED_IMAGE_TYPE and "/camera_0/image_raw" not in types
    [episode] = read_episodes(path)
    assert [s.step_index for s in episode.steps] == list(range(len(steps)))
    for read, written in zip(episode.steps, steps):
        assert all(psnr(a, b) >= 30.0 for a, b in zip(read.images, written.images))
    with pytest.raises(ValueError, match="image codec must be one of jpeg, png"):
        EpisodeRecorder(tmp_path, num_views=2, image_codec="webp")


def test_recorder_core_records_each_cameras_camera_info_beside_its_images(tmp_path, cartpole):
    """camera_<k>/camera_info goes to its own channel as it came (sensor-data QoS, as the images);
    once a camera has sent one, a step without it counts it missing; reading episodes skips it."""
    from sensor_msgs.msg import CameraInfo

    from vibr_interface import CAMERA_INFO_TYPE

    def info(stamp_ns: int, k: int) -> bytes:
        msg = CameraInfo(height=84, width=84, distortion_model="plumb_bob", k=[101.4, 0, 41.5, 0, 101.4, 41.5, 0, 0, 1])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        msg.header.frame_id = f"camera_{k}"
        return serialize_message(msg)

    steps, actions = cartpole
    recorder = EpisodeRecorder(tmp_path, num_views=2, namespace="sim0", seed=4, chunk_size=16 * 1024)
    for topic, data, stamp in raw_messages(steps, actions):
        recorder.add(topic, data, log_time_ns=stamp + 1)
        if topic.endswith("image_raw") and not (topic == "camera_1/image_raw" and stamp == steps[5].stamp_ns):
            recorder.add(topic.replace("image_raw", "camera_info"), info(stamp, int(topic[7])), stamp + 1)
    [path] = recorder.close()
    assert recorder.stats.missing == {"camera_1/camera_info": 1}
    types = channel_types(path)
    assert types["/sim0/camera_0/camera_info"] == types["/sim0/camera_1/camera_info"] == CAMERA_INFO_TYPE
    decode = DecoderFactory().decoder_for
    with open(path, "rb") as f:
        reader = make_reader(f)
        stamps = {}
        for schema, channel, message in reader.iter_messages(topics=["/sim0/camera_0/camera_info"]):
            msg = decode("cdr", schema)(message.data)
            stamps[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = (msg.header.frame_id, list(msg.k))
            assert "best_effort" in channel.metadata["offered_qos_profiles"]
    assert sorted(stamps) == [s.stamp_ns for s in steps]
    assert all(v == ("camera_0", [101.4, 0, 41.5, 0, 101.4, 41.5, 0, 0, 1]) for v in stamps.values())
    [episode] = read_episodes(path)
    assert_same_steps(episode.steps, steps)


def test_fill_replay_adds_transitions_and_restarts_after_a_gap(tmp_path, cartpole):
    steps, actions = cartpole
    path = write_episode(tmp_path / "ep", steps, actions)
    [episode] = read_episodes(path)
    replay = MultiViewReplay(capacity=100, num_views=2, frame_shape=(64, 64, 3), action_dim=1, frame_stack=3)
    assert fill_replay([episode], replay) == len(steps) - 1 == len(replay)
    batch = replay.sample(8)
    assert tuple(batch["obs"].shape) == (8, 2, 9, 64, 64)
    # The same episode with a step lost in the middle: no transition jumps over it.
    del episode.steps[10]
    replay2 = MultiViewReplay(capacity=100, num_views=2, frame_shape=(84, 84, 3), action_dim=1, frame_stack=3)
    assert fill_replay([episode], replay2) == len(steps) - 3 == len(replay2)


def test_bad_writer_arguments(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        EpisodeWriter(tmp_path / "x", compression="bz2")
    recorder = EpisodeRecorder(tmp_path, num_views=1)
    with pytest.raises(ValueError, match="not one of the simulator's topics"):
        recorder.add("camera/compressed", b"\x00\x01\x00\x00" + bytes(8), 0)
    assert recorder.close() == []
    assert not list(tmp_path.glob("x.mcap*"))
