#!/usr/bin/env bash
# The test suite, offline on CPU: sets up .venv/ if needed, then runs pytest on tests/ in
# VLACT_TEST_WORKERS processes (default 2; each test file stays in one, for its shared fixtures).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 MUJOCO_GL="${MUJOCO_GL:-egl}" TOKENIZERS_PARALLELISM=false
# One compute thread per test process (and per command a test runs): the workers already fill the
# cores, and torch's default of a thread per core oversubscribes them (a 20 s test of tests/test_heads.py
# ran past its 900 s timeout with a benchmark on the same 2 cores).
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
exec .venv/bin/python -m pytest -p no:cacheprovider -n "${VLACT_TEST_WORKERS:-2}" --dist loadfile "$@"
