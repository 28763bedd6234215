# Fine-tuning a VLAct backbone on LIBERO-style single-arm tasks (paper section 3.1: discard the
# pre-training heads and caption stream, attach a fresh head, unfreeze everything). As the authors
# fine-tune: one fresh OFT head on the robot's native action dims (LIBERO: 7), normalised with
# LeRobot's normaliser from the dataset's statistics (ACTION: MEAN_STD, the class default), and
# their budget. Point `policy.pretrained_path` at the pre-trained checkpoint:
#   lerobot-train --config_path=configs/finetune_libero_oft.yaml \
#     --policy.pretrained_path=outputs/pretrain/checkpoints/last/pretrained_model --dataset.repo_id=<libero data>
# Numbers: the authors' LIBERO fine-tuning file, starVLA/VLAct
# examples/LIBERO/train_files/starvla_cotrain_libero_embodiment_prompt.yaml (commit 2df995c):
# action_horizon 8 (line 27), per_device_batch_size 16 (line 72), max_train_steps 100000 (line 80),
# num_warmup_steps 5000 (line 81), learning rates base 2.5e-5 / qwen_vl_interface 1e-5 /
# action_model 1e-4 (lines 85-87), cosine_with_min_lr to 1e-6 (lines 88-90). Their "base" group holds
# the parameters in neither of the two others; every VLAct parameter is in the backbone or a head.
dataset:
  repo_id: HuggingFaceVLA/libero
policy:
  type: vlact
  vlm_name_or_path: Qwen/Qwen3-VL-4B-Instruct   # tokenizer source; weights come from pretrained_path
  dtype: bfloat16
  heads: [oft]
  reset_heads: true                    # keep the backbone, fresh head
  embodiment: franka_libero            # the prompt's robot name (LIBERO: OSC_POSE commands)
  # action_layout: true                # the layout option: the 20-dim layout of pre-training, in physical
  #                                    # units (IDENTITY action normalisation), embodiment franka_libero
  chunk_size: 8                        # authors: action_horizon 8
  n_action_steps: 8
  freeze_vision_encoder: false
  freeze_llm_layers: 0
  optimizer_lr: 1.0e-4                 # heads (authors: action_model 1e-4)
  optimizer_lr_backbone: 1.0e-5        # backbone (authors: qwen_vl_interface 1e-5)
  scheduler_warmup_steps: 5000         # authors: num_warmup_steps 5000
  scheduler_decay_steps: 100000        # authors: max_train_steps 100000, the cosine's length
  scheduler_decay_lr: 1.0e-6           # authors: min_lr 1e-6
  push_to_hub: false
steps: 100000                          # authors: max_train_steps 100000
batch_size: 16                         # per device (authors: per_device_batch_size 16)
save_freq: 5000                        # authors: save_interval 5000
