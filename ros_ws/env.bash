# Sourced by ros_ws/run and ros_ws/test (and by users who want a shell in the workspace):
# bootstraps if needed, then enters the venv and the colcon install with headless
# rendering and, unless the user set their own ROS_* discovery variables, loopback-only DDS.
VIBR_WS="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
if ! VIBR_SETUP_QUIET=1 "$VIBR_WS/setup"; then
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
source "$VIBR_WS/.venv/bin/activate"
if [ -z "${AMENT_PREFIX_PATH:-}" ] || [ -z "${ROS_DISTRO:-}" ]; then
  export AMENT_PREFIX_PATH="$VIBR_WS/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
fi
# colcon's scripts read unset variables; relax nounset while they run.
case $- in *u*) _vibr_u=1; set +u;; *) _vibr_u=0;; esac
# shellcheck disable=SC1091
source "$VIBR_WS/install/setup.bash"
[ "$_vibr_u" = 1 ] && set -u
unset _vibr_u
export MUJOCO_GL="${MUJOCO_GL:-egl}"
if [ -z "${ROS_AUTOMATIC_DISCOVERY_RANGE:-}" ] && [ -z "${ROS_STATIC_PEERS:-}" ] && [ -z "${ROS_LOCALHOST_ONLY:-}" ]; then
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
fi
