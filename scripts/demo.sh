#!/usr/bin/env bash
# Set up .venv, then run the main job: the end-to-end demo on a built-in simulated robot.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
out=${1:-runs/demo}
mkdir -p "$out"
dpmpb synthetic "$out/data" --config "$out/config.yaml"
dpmpb train "$out/config.yaml" "$out/data" -o "$out/model.safetensors" --plot "$out/pb.png"
dpmpb simulate "$out/model.safetensors" "$out/data/m1/ep00.csv" -o "$out/simulation.csv"
echo "results in $out/ (model.safetensors, pb.png, simulation.csv, simulation.png)"
