#!/usr/bin/env bash
# Creates .venv, installs the pinned requirements and builds the colcon workspace.
# Where a ROS 2 Jazzy install is already sourced (ROS_DISTRO=jazzy and its rclpy imports),
# the venv sees the system site-packages and the ros-jazzy-* wheels are not installed, so
# the sourced rclpy is the one used.
set -euo pipefail
cd "$(dirname "$0")/.."
top=$(pwd)
python=${PYTHON:-python3}
req=requirements.txt
venv_flags=()
if [ "${ROS_DISTRO:-}" = "jazzy" ] && "$python" -c 'import rclpy' 2>/dev/null; then
  echo "setup: using the sourced ROS 2 Jazzy rclpy ($("$python" -c 'import rclpy, os; print(os.path.dirname(rclpy.__file__))'))"
  venv_flags+=(--system-site-packages)
  req=$(mktemp)
  grep -v '^ros-jazzy-' requirements.txt > "$req"
fi
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$python" -m venv "${venv_flags[@]}" .venv
fi
echo "setup: installing the pinned requirements"
.venv/bin/python -m pip install --disable-pip-version-check -q -r "$req" 2> >(grep -v "^WARNING: Location" >&2)
# The environment hook that makes `source install/setup.bash` enough: it puts this venv's
# interpreter and the `rwbike` command on PATH.
mkdir -p src/rwbike_bringup/hook
cat > src/rwbike_bringup/hook/rwbike_env.dsv <<DSV
prepend-non-duplicate;PATH;$top/.venv/bin
prepend-non-duplicate;PATH;lib/rwbike_bringup
DSV
echo "setup: colcon build"
source .venv/bin/activate
mkdir -p log
colcon build --symlink-install --event-handlers console_direct- summary- status- \
  > log/colcon-build.txt 2>&1 || { mkdir -p log; tail -n 40 log/colcon-build.txt; exit 1; }
echo "setup: done (source install/setup.bash to use the workspace)"
