"""Worked examples a user can copy (docs/own_robot.md)."""
