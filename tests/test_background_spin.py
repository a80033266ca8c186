"""An executor spun in a background thread ends before its node is destroyed: closing a busy node
(a timer feeding eight of its own subscriptions every half millisecond) never raises in the spin
thread. With threads switching every microsecond, rclpy's plain ``Executor.spin`` in a thread,
shut down and then destroyed, raised ``InvalidHandle`` there in 33 of 100 such rounds."""

from __future__ import annotations

import sys
import threading
import time

import rclpy  # noqa: E402 - a missing rclpy fails the DDS tier loudly, never skips it
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import UInt32  # noqa: E402
from vibr_interface.ros import BackgroundSpin  # noqa: E402

ROUNDS = 100


def _busy_node_spinning():
    """A context, a busy node in it, what the node received so far, and its BackgroundSpin."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("busy", context=context)
    received = []
    for k in range(8):
        node.create_subscription(UInt32, f"busy_{k}", received.append, 100)
    pubs = [node.create_publisher(UInt32, f"busy_{k}", 100) for k in range(8)]
    node.create_timer(0.0005, lambda: [pub.publish(UInt32(data=1)) for pub in pubs])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return context, node, received, BackgroundSpin(executor)


def test_stopping_a_background_spin_of_a_busy_node_raises_nothing_in_its_thread(ros_env):
    errors: list[BaseException] = []
    previous, interval = threading.excepthook, sys.getswitchinterval()
    threading.excepthook = lambda args: errors.append(args.exc_value)
    sys.setswitchinterval(1e-6)  # threads interleave at every chance: the race shows if it is there
    try:
        for _ in range(ROUNDS):
            context, node, received, spin = _busy_node_spinning()
            deadline = time.monotonic() + 10
            while len(received) < 50 and time.monotonic() < deadline:  # callbacks are running
                time.sleep(0.001)
            assert len(received) >= 50
            assert spin.stop()
            node.destroy_node()
            rclpy.shutdown(context=context)
    finally:
        threading.excepthook = previous
        sys.setswitchinterval(interval)
    assert errors == []


def test_a_context_shut_down_under_the_spin_ends_it_quietly(ros_env):
    """A shutdown can land between the spin's ``ok()`` check and its wait, where rcl refuses
    the wait set: that too is the end of the spin, not an error in its thread."""
    errors: list[BaseException] = []
    previous, interval = threading.excepthook, sys.getswitchinterval()
    threading.excepthook = lambda args: errors.append(args.exc_value)
    sys.setswitchinterval(1e-6)
    try:
        for _ in range(ROUNDS):
            context, node, received, spin = _busy_node_spinning()
            deadline = time.monotonic() + 10
            while not received and time.monotonic() < deadline:  # the spin is waiting, busy
                time.sleep(0.001)
            rclpy.shutdown(context=context)  # as a signal handler does
            assert spin.stop()
            node.destroy_node()
    finally:
        threading.excepthook = previous
        sys.setswitchinterval(interval)
    assert errors == []
