"""A second ROS process for the interface test: echoes every vibr_msgs type back.

StepInfo on ``step_info_in`` comes back on ``step_info_out``; ActionCommand likewise on
``action_in``/``action_out``; the ``reset`` service answers with the request's content
folded into the response, so the caller can check each field crossed the wire.
"""

import rclpy
from rclpy.node import Node
from vibr_msgs.msg import ActionCommand, StepInfo
from vibr_msgs.srv import ResetEpisode


class Echo(Node):
    def __init__(self) -> None:
        super().__init__("msgs_echo")
        self._step_out = self.create_publisher(StepInfo, "step_info_out", 10)
        self._action_out = self.create_publisher(ActionCommand, "action_out", 10)
        self.create_subscription(StepInfo, "step_info_in", self._step_out.publish, 10)
        self.create_subscription(ActionCommand, "action_in", self._action_out.publish, 10)
        self.create_service(ResetEpisode, "reset", self._reset)

    def _reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        response.success = request.split in ("train", "eval")
        response.message = f"seed={request.seed} split={request.split}"
        response.episode_index = max(request.seed, 0) + 1
        response.observer_names = [f"{d}-{request.split}" for d in request.domains]
        return response


def main() -> None:
    rclpy.init()
    node = Echo()
    print("ready", flush=True)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
