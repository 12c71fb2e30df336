#!/usr/bin/env bash
# Set up .venv, then run the main job: the end-to-end demo on the built-in simulated flexible hand
# (data under six grasped objects, training, PB map, online recognition, contact detection, grasp keeping).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
dpmpb demo -o "${1:-runs/demo}"
