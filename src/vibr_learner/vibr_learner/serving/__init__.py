"""Serving: an exported policy acting on camera frames, as the policy node runs it, without ROS.

Enters: the exported policy (``training.export``), the node's parameters (``parameters``) and
each image and step mark as it arrives. ``server`` turns images into the policy's input, joins
the views of one stamp, paces them to the trained control period, keeps the frame stack,
guards the action and orders it for a controller, and has a watchdog for a silent camera;
``latency`` keeps the statistics. Leaves: the action to publish (or the safe action) and what
the node reports. Next: ``nodes.policy`` maps topics, parameters and lifecycle transitions onto
it. Imports ``observations`` and ``training.export``.
"""
