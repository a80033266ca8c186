"""A free-running camera for the policy node's rig tests: its own process and its own clock.

Publishes smooth random rgb8 frames of SIZE x SIZE on TOPIC at RATE Hz (sensor-data QoS),
each stamped with this process's clock plus a fixed OFFSET_MS and a uniform jitter of
+-JITTER_MS, as a camera driver with an unsynchronized clock stamps its exposures. With
``--compressed`` it publishes JPEG ``sensor_msgs/CompressedImage`` on TOPIC/compressed.
Prints "ready" once its publisher exists; runs until killed.

Usage: free_camera.py TOPIC RATE OFFSET_MS JITTER_MS SIZE SEED [--compressed]
"""

import sys
import time

import numpy as np
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image

from vibr_learner.observations.images import encode_compressed


def main() -> None:
    topic, rate, offset_ms, jitter_ms, size, seed = (sys.argv[1], float(sys.argv[2]), float(sys.argv[3]),
                                                      float(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6]))
    compressed = "--compressed" in sys.argv[7:]
    rng = np.random.default_rng(seed)
    rclpy.init()
    node = rclpy.create_node(f"free_camera_{seed}")
    msg_type = CompressedImage if compressed else Image
    pub = node.create_publisher(msg_type, topic + "/compressed" if compressed else topic, qos_profile_sensor_data)
    coarse = rng.integers(0, 256, (16, size // 8, size // 8, 3), dtype=np.uint8)
    frames = [np.ascontiguousarray(np.kron(c, np.ones((8, 8, 1), np.uint8))) for c in coarse]
    print("ready", flush=True)
    period = 1.0 / rate
    next_t = time.monotonic()
    i = 0
    try:
        while True:
            stamp = time.time_ns() + round((offset_ms + rng.uniform(-jitter_ms, jitter_ms)) * 1e6)
            frame = frames[i % len(frames)]
            if compressed:
                fmt, data = encode_compressed(frame, "jpeg")
                msg = CompressedImage(format=fmt, data=data)
            else:
                msg = Image(height=size, width=size, encoding="rgb8", step=size * 3, data=frame.tobytes())
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            msg.header.frame_id = f"camera_{seed}_optical"
            pub.publish(msg)
            i += 1
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
