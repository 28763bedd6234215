# accelerate config for the 4B backbone with FSDP (one node, 8 GPUs). Not run in this project's
# CI (no GPUs there): check the first steps of a run before committing GPU time.
#   accelerate launch --config_file configs/accelerate/fsdp_4b.yaml $(which lerobot-train) \
#     --config_path=configs/pretrain_qwen3vl4b.yaml
compute_environment: LOCAL_MACHINE
distributed_type: FSDP
mixed_precision: bf16
num_machines: 1
num_processes: 8
fsdp_config:
  fsdp_version: 2
  fsdp_auto_wrap_policy: TRANSFORMER_BASED_WRAP
  # one FSDP unit per LLM decoder layer and per vision block; frozen and trainable layers
  # then never share a unit (shallow-layer protection freezes whole layers)
  fsdp_transformer_layer_cls_to_wrap: Qwen3VLTextDecoderLayer,Qwen3VLVisionBlock
  fsdp_state_dict_type: FULL_STATE_DICT
  fsdp_reshard_after_forward: true
  fsdp_cpu_ram_efficient_loading: false
