# accelerate config for the 4B backbone with FSDP (one node, 8 GPUs); see docs/multi_gpu.md.
#   accelerate launch --config_file configs/accelerate/fsdp_4b.yaml $(which lerobot-train) \
#     --config_path=configs/pretrain_qwen3vl4b.yaml
# tests/test_fsdp.py runs this file with num_processes 2, mixed_precision "no" and
# fsdp_sync_module_states false (torch refuses it on CPU) on two gloo CPU processes. Not run on GPUs yet.
compute_environment: LOCAL_MACHINE
distributed_type: FSDP
mixed_precision: bf16
num_machines: 1
num_processes: 8
fsdp_config:
  # FSDP1: LeRobot 0.6.1 gathers and reloads FSDP checkpoints with FSDP1's state-dict API
  # (lerobot/common/train_utils.py) and calls policy.forward() itself, past FSDP2's root hooks
  fsdp_version: 1
  fsdp_sharding_strategy: FULL_SHARD
  fsdp_auto_wrap_policy: TRANSFORMER_BASED_WRAP
  # one unit per LLM decoder layer and per vision block, and the vision tower as a unit, so that
  # no unit mixes frozen and trainable parameters (shallow-layer protection freezes whole layers
  # and the whole tower); the heads stay in the root unit (they are called through .loss())
  fsdp_transformer_layer_cls_to_wrap: Qwen3VLTextDecoderLayer,Qwen3VLVisionBlock,Qwen3VLVisionModel
  fsdp_use_orig_params: true  # LeRobot builds the optimizer before accelerator.prepare()
  fsdp_state_dict_type: FULL_STATE_DICT
  fsdp_sync_module_states: true
  fsdp_cpu_ram_efficient_loading: false
