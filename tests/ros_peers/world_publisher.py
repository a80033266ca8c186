"""A second ROS process for the recorder test: publishes a real vibr_sim World's steps as the
simulator node does (K camera images with sensor-data QoS, joint_states, then step_info, all
with the step's stamp) and the action answering each step, as fast as the World runs.

Usage: world_publisher.py TRUTH.npz EPISODES STEPS [open]
With ``open`` the last step is not flagged last (the episode stays open). It waits until every topic has a subscriber, publishes, writes what it published to TRUTH.npz,
prints "done <steps>" and stays up until ended (so no late message is lost at shutdown).
"""

import sys
import time

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState
from vibr_msgs.msg import ActionCommand, StepInfo

from vibr_sim.world import World


def stamp(msg, ns: int):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg


def main() -> None:
    truth_path, episodes, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    keep_open = len(sys.argv) > 4 and sys.argv[4] == "open"
    rclpy.init()
    node = Node("world_publisher")
    world = World("cartpole_swingup", ["C0", "C2"], image_size=84, seed=3)
    images = [node.create_publisher(Image, f"camera_{k}/image_raw", qos_profile_sensor_data)
              for k in range(world.num_views)]
    joints = node.create_publisher(JointState, "joint_states", 100)
    infos = node.create_publisher(StepInfo, "step_info", 100)
    actions = node.create_publisher(ActionCommand, "action", 100)
    publishers = [*images, joints, infos, actions]
    deadline = time.monotonic() + 30
    while any(p.get_subscription_count() == 0 for p in publishers):
        if time.monotonic() > deadline:
            raise SystemExit("the recorder did not subscribe to every topic")
        time.sleep(0.05)
    time.sleep(0.3)
    rng = np.random.default_rng(0)
    truth = {"pixels": [], "rewards": [], "actions": [], "stamps": [], "episode": [], "step": []}
    started = time.perf_counter()
    for _ in range(episodes):
        step = world.reset()
        for t in range(steps):
            now = time.time_ns()
            last = t == steps - 1 and not keep_open
            for k, rgb in enumerate(step.images):
                img = stamp(Image(), now)
                img.height, img.width, img.encoding, img.step = rgb.shape[0], rgb.shape[1], "rgb8", 3 * rgb.shape[1]
                img.data = rgb.tobytes()
                images[k].publish(img)
            js = stamp(JointState(), now)
            js.name = list(step.joint_names)
            js.position, js.velocity = step.joint_positions.tolist(), step.joint_velocities.tolist()
            joints.publish(js)
            info = stamp(StepInfo(), now)
            info.episode_index, info.step_index = step.episode_index, step.step_index
            info.reward, info.discount, info.first, info.last = step.reward, step.discount, step.first, last
            info.task, info.action_repeat, info.observer_names = world.task, world.action_repeat, world.observer_names
            infos.publish(info)
            action = rng.uniform(world.action_low, world.action_high)
            truth["pixels"].append(np.stack(step.images))
            truth["rewards"].append(step.reward)
            truth["stamps"].append(now)
            truth["episode"].append(step.episode_index)
            truth["step"].append(step.step_index)
            truth["actions"].append(action if t < steps - 1 else np.full(world.action_dim, np.nan))
            if t < steps - 1:
                cmd = stamp(ActionCommand(), now)
                cmd.episode_index, cmd.step_index, cmd.data = step.episode_index, step.step_index, action.tolist()
                actions.publish(cmd)
                step = world.step(action)
    elapsed = time.perf_counter() - started
    np.savez(truth_path, **{k: np.asarray(v) for k, v in truth.items()}, elapsed=elapsed)
    print(f"done {episodes * steps} {elapsed:.3f}", flush=True)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        world.close()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
