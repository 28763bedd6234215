# Fine-tuning a VLAct backbone on RoboTwin-style bimanual (AgileX) tasks: fresh OFT head with
# chunk 32, absolute joints in the 20-dim layout with the wrap-aware loss, everything unfrozen.
#   lerobot-train --config_path=configs/finetune_robotwin_oft.yaml \
#     --policy.pretrained_path=outputs/pretrain/checkpoints/last/pretrained_model --dataset.repo_id=<robotwin data>
dataset:
  repo_id: local/robotwin
policy:
  type: vlact
  vlm_name_or_path: Qwen/Qwen3-VL-4B-Instruct
  dtype: bfloat16
  heads: [oft]
  reset_heads: true
  action_layout: true
  embodiment: agilex
  chunk_size: 32
  n_action_steps: 32
  freeze_vision_encoder: false
  freeze_llm_layers: 0
  optimizer_lr: 1.0e-4
  optimizer_lr_backbone: 1.0e-5
  scheduler_warmup_steps: 1000
  scheduler_decay_steps: 30000
  push_to_hub: false
steps: 30000
batch_size: 16
save_freq: 5000
