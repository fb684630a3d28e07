#!/usr/bin/env bash
# Runs a command inside the built workspace: the venv and install/setup.bash, with DDS
# discovery kept on this machine.
cd "$(dirname "$0")/.."
# shellcheck disable=SC1091
source install/setup.bash
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
exec "$@"
