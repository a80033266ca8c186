"""The recorder node (executable ``record``): a simulator's topics -> one MCAP file per episode.

Thin by design: it subscribes to the K camera topics and their ``camera_info`` (sensor-data
QoS), ``joint_states``, ``step_info`` and ``action`` with ``raw=True``, so the CDR bytes go to the file as they came
off the wire (no deserialize/serialize), and hands them to ``vibr_learner.episodes.
EpisodeRecorder``, which routes them to per-episode files and counts what is missing. The
file layout is in docs/data.md.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import CameraInfo, Image, JointState
from vibr_msgs.msg import ActionCommand, StepInfo

from vibr_interface import (ACTION_TOPIC, IMAGE_QOS, JOINT_STATES_TOPIC, STATE_QOS, STEP_INFO_TOPIC, camera_info_topic,
                            camera_topic)
from vibr_interface.ros import qos_profile
from vibr_learner.episodes import IMAGE_CODECS, EpisodeRecorder
import vibr_params
from vibr_params import param

@dataclass
class RecordParameters:
    """The node's parameters: defaults and descriptions; config/record.yaml is written from them."""

    YAML_HEADER: ClassVar[str] = (
        "Defaults of the recorder node (vibr_learner record), written from\n"
        "vibr_learner.nodes.recorder.RecordParameters by python -m vibr_params\n"
        "vibr_learner.nodes.recorder:RecordParameters src/vibr_learner/config/record.yaml\n"
        "(tests/test_parameters.py checks it); see docs/data.md. Override any of them with --ros-args\n"
        "-p name:=value or --params-file. Topic names are relative, so a namespace (-r __ns:=/sim0)\n"
        "applies to them.")

    output: str = param("episodes", "folder the MCAP files are written to, one file per episode (created if "
                        "missing)")
    cameras: int = param(2, "number of camera topics K: camera_0/image_raw .. camera_<K-1>/image_raw, each with "
                         "its camera_<k>/camera_info")
    compression: str = param("none", "camera images as recorded: none (sensor_msgs/Image as sent), jpeg or png "
                             "(sensor_msgs/CompressedImage on camera_<k>/image_raw/compressed, as image_transport "
                             "sends them)")
    jpeg_quality: int = param(90, "JPEG quality 1..100 when compression is jpeg")
    record_action: bool = param(True, "also record the action topic (vibr_msgs/ActionCommand); needed to train "
                                "from the files")
    seed: int = param(-1, "seed of the simulator, written to each file's metadata record; -1 when unknown")
    prefix: str = param("", "file name prefix; empty for rec-<UTC start time>-")
    chunk_size: int = param(1_048_576, "bytes of messages per zstd-compressed chunk; a crash loses at most the "
                            "open chunk")
    queue_depth: int = param(100, "depth of every subscription's queue (images keep sensor-data QoS: best effort)")
    max_buffered_stamps: int = param(64, "stamps whose messages wait for their step_info before being written "
                                     "anyway")
    linger_s: float = param(1.0, "an episode's file is finished this long (s) after its last step arrived (or "
                            "when the next episode starts), so messages still on their way get in")
    stats_period_s: float = param(5.0, "period (s) of the log line with what was written and what is missing; "
                                  "0 disables")

    def validate(self) -> None:
        """ValueError naming the first bad parameter (the recorder checks the others)."""
        if self.cameras < 1:
            raise ValueError(f"parameter 'cameras' must be at least 1, got {self.cameras}")
        if self.compression not in ("none", *IMAGE_CODECS):
            raise ValueError(f"parameter 'compression' must be one of none, {', '.join(IMAGE_CODECS)}, "
                             f"got {self.compression!r}")


class RecorderNode(Node):
    """Subscribes raw to one simulator's topics and feeds an :class:`EpisodeRecorder`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("recorder", **kwargs)
        p = vibr_params.declare(self, RecordParameters())
        p.validate()
        cameras, compression = p.cameras, p.compression
        self.recorder = EpisodeRecorder(
            Path(p.output).expanduser(), num_views=cameras, namespace=self.get_namespace(),
            seed=None if p.seed < 0 else p.seed, prefix=p.prefix or None, chunk_size=p.chunk_size,
            max_buffered_stamps=p.max_buffered_stamps, linger_s=p.linger_s, record_action=p.record_action,
            image_codec=None if compression == "none" else compression, jpeg_quality=p.jpeg_quality)
        self.rejected = 0
        self._files_reported = 0
        depth = p.queue_depth
        images_qos, state_qos = qos_profile(IMAGE_QOS, depth), qos_profile(STATE_QOS, depth)
        topics: list[tuple[str, type, QoSProfile]] = [(camera_topic(k), Image, images_qos) for k in range(cameras)]
        topics += [(camera_info_topic(k), CameraInfo, images_qos) for k in range(cameras)]
        topics += [(JOINT_STATES_TOPIC, JointState, state_qos), (STEP_INFO_TOPIC, StepInfo, state_qos)]
        if p.record_action:
            topics.append((ACTION_TOPIC, ActionCommand, state_qos))
        for relative, msg_type, qos in topics:
            self.create_subscription(msg_type, relative, lambda data, info, r=relative: self._on_message(r, data, info),
                                     qos, raw=True)
        self.create_timer(0.1, self._poll)
        period = p.stats_period_s
        if period > 0:
            self.create_timer(period, self._log_stats)
        saved = {"none": "raw", "jpeg": f"as JPEG (quality {self.recorder.jpeg_quality})", "png": "as PNG"}
        self.get_logger().info(
            f"recording {', '.join(self.resolve_topic_name(t) for t, _, _ in topics)} "
            f"to {self.recorder.output_dir}; camera images saved {saved[compression]}"
            + (f" on {', '.join(self.resolve_topic_name(camera_topic(k, True)) for k in range(cameras))}"
               if compression != "none" else ""))

    def _on_message(self, relative: str, data: bytes, info: dict[str, int]) -> None:
        received = info.get("received_timestamp") or time.time_ns()
        try:
            self.recorder.add(relative, data, log_time_ns=received,
                              publish_time_ns=info.get("source_timestamp") or received)
        except ValueError as err:  # a malformed message: skipped, the recording goes on
            self.rejected += 1
            self.get_logger().error(f"skipping a message on {self.resolve_topic_name(relative)}: {err}",
                                    throttle_duration_sec=5.0)
        self._report_files()

    def _poll(self) -> None:
        self.recorder.poll(time.time_ns())
        self._report_files()

    def _report_files(self) -> None:
        for path in self.recorder.files[self._files_reported:]:
            self.get_logger().info(f"finished {path}")
        self._files_reported = len(self.recorder.files)

    def _log_stats(self) -> None:
        self.get_logger().info(f"recorded {self.recorder.stats.as_dict()}, rejected {self.rejected}")

    def close(self) -> list[Path]:
        """Closes the open episode file; returns every file written."""
        files = self.recorder.close()
        self._report_files()
        self.get_logger().info(
            f"wrote {len(files)} file(s); {self.recorder.stats.as_dict()}; rejected {self.rejected}")
        return files


def main(args: list[str] | None = None) -> int:
    # SIGINT and SIGTERM only raise a flag: an exception in the middle of a write could leave a
    # chunk half-built, so the node stops between callbacks and finishes the open file.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        node = RecorderNode()
    except (ValueError, OSError) as err:
        print(f"record: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        node.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
