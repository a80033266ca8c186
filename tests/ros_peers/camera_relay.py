"""A second ROS process for the learner test: a camera that stops publishing.

Forwards ``sensor_msgs/Image`` from IN to OUT (sensor-data QoS both ways) for the first AFTER
images, then forwards nothing for GAP seconds (``inf``: never again; 0: drops just the next
image), then forwards again. Prints "paused" and "resumed" when it does.

Usage: camera_relay.py IN OUT AFTER GAP
"""

import math
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image


class Relay(Node):
    def __init__(self, source: str, target: str, after: int, gap_s: float) -> None:
        super().__init__("camera_relay")
        self.after, self.gap_s = after, gap_s
        self.forwarded = 0
        self.paused_at: float | None = None
        self.pub = self.create_publisher(Image, target, qos_profile_sensor_data)
        self.create_subscription(Image, source, self.on_image, qos_profile_sensor_data)

    def on_image(self, msg: Image) -> None:
        if self.paused_at is not None:
            if time.monotonic() - self.paused_at < self.gap_s:
                return
            self.paused_at = None
            self.after = math.inf
            print("resumed", flush=True)
        if self.forwarded >= self.after:
            self.paused_at = time.monotonic()
            print("paused", flush=True)
            return
        self.pub.publish(msg)
        self.forwarded += 1


def main() -> None:
    source, target, after, gap = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    rclpy.init()
    node = Relay(source, target, after, gap)
    print("ready", flush=True)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()


if __name__ == "__main__":
    main()
