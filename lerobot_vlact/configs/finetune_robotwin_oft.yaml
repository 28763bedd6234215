# Fine-tuning a VLAct backbone on RoboTwin-style bimanual (AgileX) tasks: one fresh OFT head on the
# robot's native action dims (AgileX: 14 absolute joints and grippers), normalised with LeRobot's
# normaliser from the dataset's statistics (ACTION: MEAN_STD, the class default), everything unfrozen.
#   lerobot-train --config_path=configs/finetune_robotwin_oft.yaml \
#     --policy.pretrained_path=outputs/pretrain/checkpoints/last/pretrained_model --dataset.repo_id=<robotwin data>
# Numbers: the authors' RoboTwin files, starVLA/VLAct examples/Robotwin/train_files/
# starvla_cotrain_robotwin.yaml (commit 44bbd16): per_device_batch_size 16 (line 67),
# num_warmup_steps 5000 (line 76), learning rates base 1e-5 / qwen_vl_interface 1e-5 /
# action_model 1e-4 (lines 80-82), cosine_with_min_lr to 5e-7 (lines 83-85); the same values in
# starvla_cotrain_robotwin_abs_embodiment_prompt.yaml (commit 2df995c, Qwen3-VL-4B, lines 70-88).
# Both set max_train_steps 1000000 (their loop's stop and the cosine's length): a cap, not the
# budget of the paper's runs (issue 18 reads them as 50k-100k steps); here 100k. Chunk 32: the
# authors' AgilexData32Config (starVLA/dataloader/gr00t_lerobot/data_config.py, commit 44bbd16);
# their files use 16 (44bbd16, line 26) or 50 (2df995c, line 26).
dataset:
  repo_id: local/robotwin
policy:
  type: vlact
  vlm_name_or_path: Qwen/Qwen3-VL-4B-Instruct
  dtype: bfloat16
  heads: [oft]
  reset_heads: true
  embodiment: agilex                   # the prompt's robot name
  # action_layout: true                # the layout option: absolute joints in the 20-dim layout with the
  #                                    # wrap-aware loss, in radians (IDENTITY action normalisation)
  chunk_size: 32
  n_action_steps: 32
  freeze_vision_encoder: false
  freeze_llm_layers: 0
  optimizer_lr: 1.0e-4                 # heads (authors: action_model 1e-4)
  optimizer_lr_backbone: 1.0e-5        # backbone (authors: qwen_vl_interface 1e-5)
  scheduler_warmup_steps: 5000         # authors: num_warmup_steps 5000
  scheduler_decay_steps: 100000
  scheduler_decay_lr: 5.0e-7           # authors: min_lr 5e-7
  push_to_hub: false
steps: 100000
batch_size: 16                         # per device (authors: per_device_batch_size 16)
save_freq: 5000                        # authors: save_interval 5000
