#!/usr/bin/env bash
# Creates .venv/ in the repository root (Python 3.12) with the plugin, LeRobot 0.6.1, LIBERO and
# the test tools at the versions of constraints.txt, then makes LIBERO usable offline. Safe to
# re-run: an existing .venv is reused.
set -euo pipefail
cd "$(dirname "$0")/.."

find_python312() {
  for candidate in python3.12 "$(command -v pyenv >/dev/null && pyenv root)/versions/"3.12*/bin/python3.12; do
    if [ -n "$candidate" ] && "$candidate" -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
      echo "$candidate"; return 0
    fi
  done
  PYENV_VERSION=$(pyenv versions --bare 2>/dev/null | grep '^3\.12' | tail -n 1) python3.12 -c '' 2>/dev/null \
    && { echo "env PYENV_VERSION=$(pyenv versions --bare | grep '^3\.12' | tail -n 1) python3.12"; return 0; }
  echo "setup: Python 3.12 is required (lerobot==0.6.1) and none was found" >&2
  return 1
}

if [ ! -x .venv/bin/python ]; then
  py=$(find_python312)
  echo "setup: creating .venv with $py"
  $py -m venv .venv
fi
# The locked set (constraints.txt, written by scripts/lock_dependencies.py) within pyproject.toml's ranges.
.venv/bin/python -m pip install --quiet -c constraints.txt -e ".[test]"
.venv/bin/vlact-setup-libero --quiet
echo "setup: .venv ready ($(.venv/bin/python --version), lerobot $(.venv/bin/python -c 'import lerobot; print(lerobot.__version__)'))"
