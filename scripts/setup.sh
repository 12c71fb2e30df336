#!/usr/bin/env bash
# Make .venv (Python 3.11 to 3.13) with dpmpb, its test tools and the extras they test installed; sourced by demo.sh and test.sh.
# Installs only when .venv is new or pyproject.toml or its Python changed (a stamp in .venv records what was
# installed), so that once set up, the scripts run offline and never call pip.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
supported='import sys; sys.exit(not (3, 11) <= sys.version_info[:2] <= (3, 13))'
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for candidate in python3.11 python3.12 python3.13 python3 python; do
    if command -v "$candidate" >/dev/null && "$candidate" -c "$supported"; then
      PY=$candidate
      break
    fi
  done
fi
if [ -z "$PY" ]; then
  echo "dpmpb needs Python 3.11, 3.12 or 3.13 (set PYTHON=/path/to/python3.13)" >&2
  exit 1
fi
if [ ! -x .venv/bin/python ]; then
  echo "creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
stamp=.venv/.dpmpb-installed
want=$(.venv/bin/python -c 'import hashlib, sys
print(hashlib.sha256(open("pyproject.toml", "rb").read() + sys.version.encode()).hexdigest())')
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "installing dpmpb and its test tools into .venv ($(.venv/bin/python --version))"
  .venv/bin/python -m pip install --quiet --upgrade pip
  # The optional extras the tests exercise too: rosbags (bag import/export) and rerun-sdk (the live view).
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -e '.[test,ros,view]'
  echo "$want" >"$stamp"
fi
export PATH="$PWD/.venv/bin:$PATH"
export MPLBACKEND=Agg
