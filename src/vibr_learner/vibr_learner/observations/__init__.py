"""Observations: what a simulator or a camera publishes, as the arrays the learner reads.

Enters: ``sensor_msgs/Image`` and ``CompressedImage`` payloads, joint states and step infos
(live from ROS topics or decoded from a file). Leaves: ``H x W x 3`` RGB frames fitted to the
policy's input (``images``), the K views, joints and step info of one step joined by stamp into a
``SyncedStep`` (``sync``), and frame stacks ``[V, 3*F, H, W]`` (``frames``). ROS-free.
Next: ``episodes`` records and reads them back, ``training`` learns from them, ``serving`` acts on
them. Imports no other room.
"""
