"""Thin rclpy nodes over the ROS-free rooms: each maps declared parameters, topics, services (and
the policy node's lifecycle transitions) onto a room and holds no algorithm of its own.

``learner`` (executable ``train``) runs ``training``; ``policy`` serves ``serving``; ``recorder``
(``record``) writes ``episodes``. Enters: ROS messages. Leaves: ROS messages and what the rooms
write. The last room: nothing imports it.
"""
