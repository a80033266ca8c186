"""A second ROS process for the late-joiner test: a client written from the interface alone.

It subscribes to ``camera_0/image_raw`` and ``step_info`` under NAMESPACE and answers every
step_info it receives with an ActionCommand of zeros (ACTION_DIM entries) carrying that step's
stamp, episode and step index. It never calls ``reset`` and never waits for anything: it
only reacts. Prints "up" once its node exists, then "answered <episode> <step>" for every answer.

Usage: late_answerer.py NAMESPACE ACTION_DIM
"""

import sys

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import Image
from vibr_msgs.msg import ActionCommand, StepInfo


class Answerer(Node):
    def __init__(self, namespace: str, action_dim: int) -> None:
        super().__init__("late_answerer", namespace=namespace)
        self.action_dim = action_dim
        self.pub = self.create_publisher(ActionCommand, "action", QoSProfile(depth=10))
        self.create_subscription(Image, "camera_0/image_raw", lambda msg: None, qos_profile_sensor_data)
        self.create_subscription(StepInfo, "step_info", self.on_step_info, QoSProfile(depth=10))

    def on_step_info(self, info: StepInfo) -> None:
        self.pub.publish(ActionCommand(header=info.header, episode_index=info.episode_index,
                                       step_index=info.step_index, data=[0.0] * self.action_dim))
        print(f"answered {info.episode_index} {info.step_index}", flush=True)


def main() -> None:
    rclpy.init()
    node = Answerer(sys.argv[1], int(sys.argv[2]))
    print("up", flush=True)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
