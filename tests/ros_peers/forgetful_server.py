"""A second ROS process for the service-call test: a ``reset`` server that loses or delays
answers as Fast DDS or a busy server can.

``drop``: the first request is taken and never answered, as when Fast DDS drops a response
whose caller the server has not matched yet; the rest are answered at once. ``slow SECONDS``:
each request is answered SECONDS after it is taken, one at a time, in order. The n-th request
gets episode_index n. Prints "ready", then "request <n>" as each comes.

Usage: forgetful_server.py drop | slow SECONDS
"""

import sys
import time

import rclpy
from vibr_msgs.srv import ResetEpisode


def main() -> None:
    mode, delay = sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 0.0
    rclpy.init()
    node = rclpy.create_node("forgetful_server")
    service = node.create_service(ResetEpisode, "reset", lambda request, response: response)
    print("ready", flush=True)
    served = 0
    try:
        while rclpy.ok():  # no executor: requests are taken by hand, so one can go unanswered
            with service.handle:
                request, header = service.handle.service_take_request(ResetEpisode.Request)
            if header is None:
                time.sleep(0.005)
                continue
            served += 1
            print(f"request {served}", flush=True)
            if served == 1 and mode == "drop":
                continue
            if mode == "slow":
                time.sleep(delay)
            service.send_response(ResetEpisode.Response(success=True, episode_index=served), header)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
