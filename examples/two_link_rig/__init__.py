"""A two-link arm reaching a target on a table, seen by a rig of three cameras: the worked
example of docs/own_robot.md. ``examples.two_link_rig.task:make_task`` is its entry point."""
