#!/usr/bin/env bash
# Enters ROS 2 Jazzy and the VIBR workspace, then runs the command (default: training).
set -e
source /opt/ros/jazzy/setup.bash
source /opt/vibr/ws/install/setup.bash
# Discovery stays on this host unless the caller chose otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
exec "$@"
