#!/usr/bin/env bash
# Set up .venv, then run the linters and the whole test suite (what CI runs).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
# Headless offscreen rendering of the simulated robots needs EGL (Debian libegl1 libegl-mesa0).
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL\.so\.1'; then
  SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo "sudo")
  echo "installing libegl1 libegl-mesa0 for headless rendering"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq libegl1 libegl-mesa0 \
    || echo "warning: could not install EGL; the rendering tests will be skipped" >&2
fi
# The controller's native kernels (dpmpb/csrc) are built on first use with g++; the tests check them.
if ! command -v g++ >/dev/null; then
  SUDO=$([ "$(id -u)" = 0 ] && echo "" || echo "sudo")
  echo "installing g++ for the controller's native kernels"
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq g++ \
    || echo "warning: could not install g++; the controller will use its JAX path and the native tests will be skipped" >&2
fi
ruff check .
ruff format --check .
python -m pytest -q "$@"
