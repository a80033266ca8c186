"""The rclpy side of ``vibr_interface``: QoS profiles, ``builtin_interfaces/Time`` stamps,
``vibr_msgs/StepInfo`` messages made from the twin, the wait for a simulator's topics and
service to match, a service call that survives a dropped response, and an executor spun in
the background.
Kept apart so that importing the names needs no ROS."""

from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable, Sequence

from builtin_interfaces.msg import Time
from rclpy.client import Client
from rclpy.executors import Executor, ExternalShutdownException, ShutdownException
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.subscription import Subscription
from vibr_msgs.msg import StepInfo as StepInfoMsg

from vibr_interface import IMAGE_QOS, STATE_QOS, Qos, StepInfo, stamp_fields


def qos_profile(qos: Qos, depth: int | None = None) -> QoSProfile:
    """The rclpy profile of ``qos`` (with another history ``depth`` if given): best effort is
    ROS's sensor-data profile, reliable the default profile."""
    depth = qos.depth if depth is None else depth
    if qos.best_effort:
        return QoSProfile(history=qos_profile_sensor_data.history, depth=depth,
                          reliability=qos_profile_sensor_data.reliability,
                          durability=qos_profile_sensor_data.durability)
    return QoSProfile(depth=depth)


IMAGE_PROFILE = qos_profile(IMAGE_QOS)  # camera_<k>/image_raw[/compressed]
STATE_PROFILE = qos_profile(STATE_QOS)  # joint_states, step_info, action


def to_stamp(ns: int) -> Time:
    """A ``builtin_interfaces/Time`` at ``ns`` nanoseconds."""
    return Time(**stamp_fields(ns))


def fill_step_info(msg: StepInfoMsg, source: Any = None, **values: Any) -> StepInfoMsg:
    """Sets every StepInfo field of ``msg`` (a reused message keeps its header) as
    ``StepInfo.of(source, **values)`` has it: from a ``WorldStep`` and what the world adds."""
    for name, value in StepInfo.of(source, **values).info_fields().items():
        setattr(msg, name, value)
    return msg


def wait_for_simulator(name: str, reset_client: Client, action_pub: Publisher, subscriptions: Sequence[Subscription],
                       timeout_s: float, alive: Callable[[], bool] = lambda: True) -> None:
    """Waits until a simulator's ``reset`` service is up and each of its topics is matched both
    ways: our subscriptions see its publishers and its ``action`` subscription sees ours. Raises
    ``RuntimeError`` at once when ``alive`` says its process exited, and at the deadline with what
    is still missing, so that a wrong namespace or domain id reads as such."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not alive():
            raise RuntimeError(f"the simulator {name} exited while starting")
        if (reset_client.service_is_ready() and action_pub.get_subscription_count() > 0
                and all(s.get_publisher_count() > 0 for s in subscriptions)):
            time.sleep(0.3)  # the publishers' side of each match may land a moment after ours
            return
        time.sleep(0.05)
    missing = [s.topic_name for s in subscriptions if s.get_publisher_count() == 0]
    if not reset_client.service_is_ready():
        missing.append(f"{reset_client.srv_name} (service)")
    if action_pub.get_subscription_count() == 0:
        missing.append(f"{action_pub.topic_name} (no subscriber)")
    raise RuntimeError(f"no simulator found under {name} within {timeout_s:.0f} s; "
                       f"missing: {', '.join(missing)} (check the namespace and ROS_DOMAIN_ID)")


SERVICE_RESEND_AFTER_S = 3.0


ALIVE_POLL_S = 0.1  # how often a wait asks whether the server's process is still there


def call_service(client: Client, request: Any, timeout_s: float,
                 resend_after_s: float = SERVICE_RESEND_AFTER_S,
                 alive: Callable[[], bool] | None = None) -> Any | None:
    """The answer to ``request``, or None after ``timeout_s``; the client's node must be spun
    elsewhere (``BackgroundSpin``).

    Fast DDS drops a response whose caller the server has not matched 100 ms after the request
    came ("client will not receive response"): on a loaded machine that befalls the first call
    after discovery, and a caller that only waits never hears back. So a request unanswered for
    ``resend_after_s`` is sent again (pass ``math.inf`` for one that must not be served twice),
    and the answer returned is the last request's: a server that was only slow serves them all in
    order, and the last answer is its latest state. Once an earlier answer has come (the server
    is slow, not deaf) nothing more is sent. ``alive``, asked every ALIVE_POLL_S, ends the wait
    (None) as soon as it says the server's process is gone."""
    wake = threading.Condition()
    futures = []

    def send() -> None:
        future = client.call_async(request)
        future.add_done_callback(lambda _: _notify(wake))
        futures.append(future)

    now = time.monotonic()
    deadline, resend_at = now + timeout_s, now + resend_after_s
    try:
        with wake:
            send()
            while not futures[-1].done():
                now = time.monotonic()
                if now >= deadline or (alive is not None and not alive()):
                    return None
                if any(f.done() for f in futures[:-1]):
                    resend_at = math.inf
                elif now >= resend_at:
                    send()
                    resend_at = now + resend_after_s
                wake.wait(min(deadline, resend_at, now + ALIVE_POLL_S if alive else math.inf) - now)
            return futures[-1].result()
    finally:
        for future in futures:
            if not future.done():
                client.remove_pending_request(future)


def _notify(condition: threading.Condition) -> None:
    with condition:
        condition.notify_all()


class BackgroundSpin:
    """Spins ``executor`` in a daemon thread until ``stop``, which returns once the spin has.

    rclpy's ``Executor.shutdown`` destroys the executor's guard condition without waiting for a
    spin in another thread, which then raises ``InvalidHandle`` (or aborts the process) while the
    node goes away. This spin checks a flag between short waits, so ``stop`` can end it first
    and only then shut the executor down."""

    def __init__(self, executor: Executor, name: str = "ros-spin", poll_s: float = 0.05) -> None:
        self.executor = executor
        self._poll_s = poll_s
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=name, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        executor = self.executor
        try:
            while not self._stopping.is_set() and executor.context.ok():
                executor.spin_once(timeout_sec=self._poll_s)
        except (ExternalShutdownException, ShutdownException):
            pass  # the context was shut down (a signal): nothing more to spin
        except Exception:
            # A shutdown between the ``ok()`` check and the wait makes rcl refuse the wait set
            # (``RCLError``: the context is not valid); that is the same ending, not an error.
            if executor.context.ok():
                raise

    def stop(self, timeout_s: float = 10.0) -> bool:
        """Ends the spin, then shuts the executor down, after which its nodes can be destroyed;
        False (and the executor left alone) when a callback still ran after ``timeout_s``."""
        self._stopping.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            return False
        self.executor.shutdown()
        return True
