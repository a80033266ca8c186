"""Training: environments stepped, transitions replayed into the agent, the run kept on disk.

Enters: environments with the ``World`` shape (an in-process ``World``, or a simulator node over
ROS: ``ros_environment``, ``own_simulators``), recorded episodes (``episodes``), the settings
(``config``, ``presets``). The loop (``loop.Trainer``) acts for all environments at once
(``collection``, ``rollout``), fills ``replay`` and updates the ``agent``. Leaves: the run
directory (``run_dir``: config, metrics, checkpoints, curve), checkpoints (``checkpoint``), and
the exported single-view policy (``export``). Next: ``serving`` and ``evaluation`` load that
policy. Imports ``agent``, ``observations``, ``episodes``; ROS only in ``ros_environment``.
"""
