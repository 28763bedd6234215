#!/usr/bin/env bash
# The one prepared GPU benchmark: VLAct at Qwen3-VL-4B dimensions (random weights built offline,
# nothing downloaded), bf16, about 5 minutes on one H100; prints one table for docs/benchmarks.md.
#   bash bench/gpu.sh                 # on a CUDA machine
#   bash bench/gpu.sh --size tiny     # the same rows on CPU at the tiny size, to check the script
# Extra arguments go to bench/gpu_suite.py (--train-batch, --repeats, --budget-s). On 2 or more GPUs
# bench/fsdp_gpu.py (the FSDP check) runs first.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || command -v python3 )}
if command -v nvidia-smi >/dev/null; then
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
fi
export HF_HUB_OFFLINE=1 TOKENIZERS_PARALLELISM=false PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
# FSDP with configs/accelerate/fsdp_4b.yaml first (docs/multi_gpu.md, "Not run"): it needs 2 or more GPUs
# (at world size 1 torch turns FULL_SHARD into NO_SHARD, which LeRobot's checkpoint gather refuses)
GPUS=$(command -v nvidia-smi >/dev/null && nvidia-smi -L | wc -l || echo 0)
if [ "$GPUS" -ge 2 ]; then
  "$PY" bench/fsdp_gpu.py --out docs/results/fsdp_gpu.json || echo "bench/fsdp_gpu.py: a check FAILED (above)"
else
  echo "FSDP check skipped: bench/fsdp_gpu.py needs 2 or more GPUs, found $GPUS"
fi
exec "$PY" bench/gpu_suite.py "$@"
