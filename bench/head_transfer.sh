#!/usr/bin/env bash
# The head-transfer benchmark (docs/benchmarks.md, "The head-transfer study"): records its data in
# two simulators, builds the pre-training mixture and runs configs/studies/bench_libero_task0.yaml
# (no pre-training / OFT / OFT + PI + GR00T x a fresh OFT head on LIBERO-Object task 0), all in WORKDIR.
# About 80 minutes on 2 CPU cores (34 of them recording, 44 the study). A rerun skips what exists
# and resumes the study where it stopped.
#   bash bench/head_transfer.sh [WORKDIR]     # default /tmp/head_transfer
set -euo pipefail
REPO=$(cd "$(dirname "$0")/.." && pwd)
BIN=$REPO/.venv/bin
WORK=${1:-/tmp/head_transfer}
DATA=outputs/bench_study
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1
mkdir -p "$WORK/$DATA" && cd "$WORK"
record_libero() {  # OUT TASK_IDS EPISODES
  [ -f "$1/meta/info.json" ] || "$BIN/vlact-record-libero-demo" "$1" --repo-id "local/$(basename "$1")" \
    --suite libero_object --task-ids "$2" --episodes "$3" --height 128 --width 128 --max-steps 280
}
record_libero $DATA/libero_t0 0 20            # the downstream task: 20 demonstrations
record_libero $DATA/libero_t1234 1,2,3,4 12   # pre-training: the suite's next four tasks
[ -f $DATA/aloha4/meta/info.json ] || "$BIN/vlact-record-aloha-demo" $DATA/aloha4 --repo-id local/aloha4 \
  --task transfer_cube --episodes 4
[ -f $DATA/tiny_backbone/config.json ] || "$BIN/vlact-make-tiny-backbone" $DATA/tiny_backbone --size tiny
[ -f $DATA/mixture/meta/info.json ] || "$BIN/vlact-build-mixture" "$REPO/configs/mixtures/bench_study.yaml"
"$BIN/vlact-head-transfer" "$REPO/configs/studies/bench_libero_task0.yaml"
