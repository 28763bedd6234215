# VLAct continued pre-training (paper section 3; numbers from the paper and the authors' public
# training code). Build the mixture first (vlact-build-mixture configs/mixtures/example.yaml), then:
#   accelerate launch --multi_gpu --num_processes 8 $(which lerobot-train) --config_path=configs/pretrain_qwen3vl4b.yaml
# The result is a backbone for fine-tuning (fresh head), not a policy for one robot.
dataset:
  repo_id: local/vlact_mixture
  root: outputs/mixture
policy:
  type: vlact
  vlm_name_or_path: Qwen/Qwen3-VL-4B-Instruct
  dtype: bfloat16                      # paper: bf16
  gradient_checkpointing: true
  image_size: [224, 224]               # paper: every camera at 224 x 224
  heads: [oft, pi, gr00t]              # L_action = L_OFT + L_PI + L_GR00T (section 3.3)
  pi_expert_name_or_path: Qwen/Qwen3-0.6B   # authors: the PI expert starts from Qwen3-0.6B's decoder layers
  chunk_size: 50                       # authors' code: chunk 50 in pre-training
  n_action_steps: 50
  freeze_vision_encoder: true          # shallow-layer protection (section 3.2)
  freeze_llm_layers: 0.5               # layers 0-17 of 36
  # freeze_embeddings: unset, the recipe's (authors: the embeddings train; paper: frozen)
  caption_data: data/llava_recap_cc3m.json   # caption co-training data (appendix "VLM Co-training")
  caption_image_root: data/cc3m
  # caption_loss_weight: unset, the recipe's (policy.recipe: authors 0.2, paper 0.5)
  caption_batch_size: 2                # authors: --datasets.vlm_data.per_device_batch_size 2 against 16 robot samples (pretrain_qwen3_single_node.sh)
                                       # (examples/MolmoAct/train_files/starvla_cotrain_droid_molmoact_50.yaml, 44bbd16)
  embodiment_loss_weights: {franka: 8.0, agilex: 1.0}   # authors: single-arm 8x, dual-arm 1x
  wrap_loss: true                      # wrap-aware loss, 0.5 |wrapped| + 0.5 |raw|, weight 0.5
  optimizer_lr: 1.0e-4                 # heads
  optimizer_lr_backbone: 1.0e-5        # trainable backbone
  optimizer_betas: [0.9, 0.95]
  optimizer_grad_clip_norm: 1.0
  scheduler_warmup_steps: 5000         # cosine with 5k warm-up to 5e-7
  scheduler_decay_steps: 100000
  scheduler_decay_lr: 5.0e-7
  push_to_hub: false
steps: 100000
batch_size: 16                         # per GPU
save_freq: 5000
log_freq: 100
num_workers: 8
