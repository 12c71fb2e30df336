#!/usr/bin/env bash
# Set up .venv, then run the linters and the whole test suite (what CI runs).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
ruff check .
ruff format --check .
python -m pytest -q "$@"
