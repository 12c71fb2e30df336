#!/usr/bin/env bash
# Set up .venv, then run the linters and the whole test suite (what CI runs).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
# apt_install WHAT PACKAGES...: install Debian packages the tests need (as root, or with sudo); warn if it fails.
apt_install() {
  local what=$1
  shift
  local sudo
  sudo=$([ "$(id -u)" = 0 ] && echo "" || echo "sudo")
  echo "installing $* for $what"
  $sudo apt-get update -qq && $sudo apt-get install -y -qq "$@" \
    || echo "warning: could not install $*; $what will not be tested" >&2
}
# Headless offscreen rendering of the simulated robots needs EGL (Debian libegl1 libegl-mesa0).
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL\.so\.1'; then
  apt_install "headless rendering" libegl1 libegl-mesa0
fi
# The controller's native kernels (dpmpb/csrc) are built on first use with g++; without it the controller uses its
# JAX path and the kernels' tests are skipped.
if ! command -v g++ >/dev/null; then
  apt_install "the controller's native kernels" g++
fi
# ROS 1 (rospy, a master, Debian's rosbag) for the live-node tests. Debian builds these packages for its own Python
# 3.11; the venv (Python 3.11 too) sees them through a .pth file that appends Debian's dist-packages to sys.path, so
# the venv's own numpy, yaml, Pillow come first.
ROS_DEBS="python3-rospy python3-rosmaster python3-std-msgs python3-sensor-msgs python3-geometry-msgs python3-rosbag"
if ! /usr/bin/python3 -c 'import rospy, rosmaster, rosbag, sensor_msgs.msg, geometry_msgs.msg' 2>/dev/null; then
  apt_install "the ROS node and bag tests" $ROS_DEBS
fi
site=$(python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
echo /usr/lib/python3/dist-packages > "$site/ros-dist-packages.pth"
if python -c 'import rospy, rosbag, numpy, sys; sys.exit(not numpy.__file__.startswith(sys.prefix))' 2>/dev/null; then
  export DPMPB_REQUIRE_ROS=1  # installed: the ROS tests must run, a failed import fails them instead of skipping
else
  echo "warning: ROS 1 Python packages unusable from .venv; the ROS tests will be skipped" >&2
fi
ruff check .
ruff format --check .
# The tests run in parallel, one worker per core (at most 4: each worker trains its own session models), a test file
# to a worker so that a module's fixtures are built once; DPMPB_TEST_WORKERS=0 runs them in this process.
workers=${DPMPB_TEST_WORKERS:-$(python -c 'import os; print(min(4, len(os.sched_getaffinity(0))))')}
python -m pytest -q -n "$workers" --dist loadfile --durations=25 "$@"
