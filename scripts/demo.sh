#!/usr/bin/env bash
# The main job at toy scale, offline: tiny random Qwen3-VL -> LIBERO demo recorded with a scripted
# controller -> stock lerobot-train --policy.type=vlact -> stock lerobot-eval in LIBERO.
# Everything lands in outputs/demo/ (override with DEMO_DIR=...). About 5 minutes on 2 CPU cores (plus the first setup).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 MUJOCO_GL="${MUJOCO_GL:-egl}" TOKENIZERS_PARALLELISM=false
out="${DEMO_DIR:-outputs/demo}"
steps="${DEMO_STEPS:-400}"
size=128
bin=.venv/bin
rm -rf "$out/train" "$out/eval" "$out/libero_demo"
mkdir -p "$out"

echo "== 1/4 tiny backbone"
$bin/vlact-make-tiny-backbone "$out/tiny_qwen3_vl"
echo "== 2/4 LIBERO demo data (scripted pick controller, 2 cameras, state, language task)"
$bin/vlact-record-libero-demo "$out/libero_demo" --suite libero_object --task-ids 0 \
  --episodes 4 --max-steps 50 --height $size --width $size
echo "== 3/4 lerobot-train --policy.type=vlact ($steps steps)"
$bin/lerobot-train --policy.type=vlact --policy.vlm_name_or_path="$out/tiny_qwen3_vl" \
  --policy.dtype=float32 --policy.device=cpu --policy.push_to_hub=false \
  --policy.chunk_size=10 --policy.n_action_steps=10 --policy.oft_hidden_dim=128 \
  --policy.optimizer_lr=1e-3 --policy.scheduler_warmup_steps=10 --policy.scheduler_decay_steps="$steps" \
  --dataset.repo_id=local/libero_demo --dataset.root="$out/libero_demo" \
  --output_dir="$out/train" --steps="$steps" --batch_size=8 --num_workers=1 \
  --save_freq="$steps" --log_freq=10 --wandb.enable=false
ckpt="$out/train/checkpoints/last/pretrained_model"
echo "== 4/4 lerobot-eval in LIBERO (libero_object task 0)"
$bin/lerobot-eval --policy.path="$ckpt" --policy.device=cpu \
  --env.type=libero --env.task=libero_object --env.task_ids='[0]' \
  --env.observation_height=$size --env.observation_width=$size --env.episode_length=100 \
  --eval.n_episodes=2 --eval.batch_size=1 --output_dir="$out/eval"
echo
echo "checkpoint:   $(realpath "$ckpt")"
echo "eval results: $(realpath "$out/eval/eval_info.json")"
.venv/bin/python -c "import json,sys; print('overall:', json.load(open(sys.argv[1]))['overall'])" "$out/eval/eval_info.json"
