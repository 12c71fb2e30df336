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
ruff check .
ruff format --check .
python -m pytest -q "$@"
