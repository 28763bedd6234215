"""The authors' launchers, as values of this plugin's fields: what each run of theirs sets.

`PRETRAIN`: their continued pre-training (`scripts/run_scripts/Pretrain/pretrain_qwen3_single_node.sh`,
commit 2fe8298, with its `--config_yaml`
`examples/InternA1/train_files/starvla_cotrain_agilex_franka_50_padding.yaml`, commit 44bbd16:
the script's flags override the YAML). `ROBOTWIN_OFT`: their RoboTwin OFT fine-tuning
(`scripts/run_scripts/RoboTwin/train_robotwin_qwen3oft.sh`, commit 2fe8298). Each value is
`recipes.Setting(value, source)`, read like the plugin's config (`launcher_value`): for a recipe
field, `config.setting(name)`. Only fields that exist as options here are listed; what the
plugin cannot express is in `NOT_EXPRESSIBLE` (and docs/claims.md). tests/test_authors_launcher.py
compares `configs/pretrain_qwen3vl4b.yaml` under `--policy.recipe=authors` with `PRETRAIN` and
the plain default config (`--policy.recipe=authors`, nothing else: a fine-tuning run) with
`ROBOTWIN_OFT`, field by field; where they differ, `DIFFERENCES` says why.
"""

from __future__ import annotations

from .recipes import RECIPE_FIELDS, Setting, setting

SH = "pretrain_qwen3_single_node.sh"
YAML = "starvla_cotrain_agilex_franka_50_padding.yaml"
OFT_SH = "train_robotwin_qwen3oft.sh"
HYBRID = "QwenHybrid_xrobot_padding.py"

PRETRAIN: dict[str, Setting] = {
    "heads": Setting(["oft", "gr00t", "pi"], f"heads=oft,gr00t,pi and --framework.heads in {SH}"),
    "gr00t_network": Setting("authors", "their GR00T head is FlowmatchingActionHead (starVLA/model/modules/action_model/"
                                        "GR00T_ActionHeader.py) with the YAML's DiT-B action_model"),
    "head_loss_weights": Setting({"oft": 1.0, "gr00t": 1.0, "pi": 1.0}, f"head_loss_weights=oft:1,gr00t:1,pi:1 in {SH}"),
    "freeze_vision_encoder": Setting(True, f"freeze_module_list=qwen_vl_interface.model.visual in {SH}"),
    "freeze_llm_layers": Setting(0.5, f"language_model.layers.0-17 (of Qwen3-VL-4B's 36) in freeze_module_list, {SH}"),
    "freeze_embeddings": Setting(False, f"freeze_module_list names the vision tower and layers 0-17 only ({SH})"),
    "caption_loss_weight": Setting(0.2, f"--trainer.loss_scale.vlm 0.2 in {SH}"),
    "caption_batch_size": Setting(2, f"--datasets.vlm_data.per_device_batch_size 2 in {SH}"),
    "embodiment_loss_weights": Setting({"franka": 8.0, "agilex": 1.0},
                                       f"--framework.single_arm_loss_weight 8.0, --framework.dual_arm_loss_weight 1.0 "
                                       f"in {SH} (single-arm franka, dual-arm agilex)"),
    "flow_noise_draws": Setting(2, f"--framework.action_model.repeated_diffusion_steps 2 in {SH}"),
    "flow_beta_alpha": Setting(1.5, f"action_model.noise_beta_alpha: 1.5 in {YAML}"),
    "flow_beta_beta": Setting(1.0, f"action_model.noise_beta_beta: 1.0 in {YAML}"),
    "flow_time_scale": Setting(0.999, f"action_model.noise_s: 0.999 in {YAML}"),
    "flow_steps": Setting(4, f"action_model.num_inference_timesteps: 4 in {YAML}"),
    "pi_expert_name_or_path": Setting("Qwen/Qwen3-0.6B", f"expert_model_path default playground/Pretrained_models/"
                                                         f"Qwen3-0.6B ({HYBRID}, QwenPIActionHead.__init__)"),
    "chunk_size": Setting(50, f"action_model.action_horizon: 50 in {YAML}"),
    "image_size": Setting((224, 224), f"vla_data.image_size: [224, 224] in {YAML}; {HYBRID} resizes to it even with "
                                      f"the script's --datasets.vla_data.image_size_buckets"),
    "wrap_loss": Setting(True, f"--trainer.shortest_angular_joint_loss True in {SH}"),
    "wrap_form": Setting("authors", f"--trainer.shortest_angular_joint_loss_diff True in {SH} (the blend)"),
    "wrap_blend": Setting(0.5, "blend_angular_wrap_abs_error's 0.5 |wrapped| + 0.5 |raw| (flow_matching_loss.py)"),
    "wrap_loss_weight": Setting(0.5, f"--trainer.endpoint_wrap_loss_weight 0.5 in {SH}"),
    "wrap_min_t": Setting(0.2, "min_t = 0.2 in flow_matching_loss_with_endpoint_wrap (flow_matching_loss.py)"),
    "optimizer_lr": Setting(1e-4, f"--trainer.learning_rate.base 1e-04 in {SH}"),
    "optimizer_lr_backbone": Setting(1e-5, f"--trainer.learning_rate.qwen_vl_interface 1e-05 in {SH}"),
    "optimizer_betas": Setting((0.9, 0.95), f"trainer.optimizer.betas: [0.9, 0.95] in {YAML}"),
    "optimizer_eps": Setting(1e-8, f"trainer.optimizer.eps: 1.0e-08 in {YAML}"),
    "optimizer_grad_clip_norm": Setting(1.0, f"trainer.max_grad_norm: 1.0 in {YAML}"),
    "scheduler_warmup_steps": Setting(5000, f"trainer.num_warmup_steps: 5000 in {YAML}"),
    "scheduler_decay_steps": Setting(100_000, f"--trainer.max_train_steps 100000 in {SH} (cosine to its end)"),
    "scheduler_decay_lr": Setting(5e-7, f"trainer.scheduler_specific_kwargs.min_lr: 5.0e-07 in {YAML}"),
    "vlm_name_or_path": Setting("StarVLA/Qwen3-VL-4B-Instruct-Action", f"base_vlm= in {SH}"),
    "dtype": Setting("bfloat16", f"trainer.enable_mixed_precision_training: true in {YAML}"),
    "gradient_checkpointing": Setting(True, f"trainer.enable_gradient_checkpointing: true in {YAML}"),
}

ROBOTWIN_OFT: dict[str, Setting] = {
    "heads": Setting(["oft"], f"Framework_name=QwenOFT in {OFT_SH}"),
    "freeze_vision_encoder": Setting(False, f"freeze_module_list='' in {OFT_SH}"),
    "freeze_llm_layers": Setting(0.0, f"freeze_module_list='' in {OFT_SH}"),
    "freeze_embeddings": Setting(False, f"freeze_module_list='' in {OFT_SH}"),
    "caption_data": Setting(None, f"{OFT_SH} runs starVLA/training/train_starvla.py, which has no caption stream"),
    "wrap_loss": Setting(True, f"--trainer.shortest_angular_joint_loss True in {OFT_SH}"),
    "wrap_form": Setting("authors", "QwenOFT._compute_action_loss: the blend in place of the joints' L1 (QwenOFT.py)"),
    "wrap_blend": Setting(0.5, "blend_angular_wrap_abs_error's 0.5 |wrapped| + 0.5 |raw| (flow_matching_loss.py)"),
    "chunk_size": Setting(32, f"action_chunk_size=32 in {OFT_SH}"),
    "optimizer_lr": Setting(1e-4, f"--trainer.learning_rate.base 1e-4 in {OFT_SH}"),
    "optimizer_lr_backbone": Setting(1e-5, f"--trainer.learning_rate.qwen_vl_interface 1e-5 in {OFT_SH}"),
    "scheduler_decay_steps": Setting(100_000, f"--trainer.max_train_steps 100000 in {OFT_SH}"),
    "vlm_name_or_path": Setting("StarVLA/Qwen3-VL-4B-Instruct-Action", f"base_vlm= in {OFT_SH}"),
}

# Where this plugin's configs differ from a launcher, and why (the tests pin these sets).
DIFFERENCES: dict[str, dict[str, str]] = {
    "pretrain": {
        "heads": "the same three heads in the plugin's order [oft, pi, gr00t]: each owns its query block in that "
                 "order (queries.py), their framework's heads read the same hidden states",
        "gr00t_network": "vlact by default, in configs/pretrain_qwen3vl4b.yaml too; --policy.gr00t_network=authors "
                         "builds their network (heads/gr00t_authors.py, needs diffusers)",
        "vlm_name_or_path": "Qwen/Qwen3-VL-4B-Instruct: theirs is the same model with action special tokens added; "
                            "the plugin adds its own (vocabulary_extension.py)",
    },
    "finetune": {
        "chunk_size": "50 by default (the pre-training chunk); their RoboTwin run predicts 32 steps: "
                      "configs/finetune_robotwin_oft.yaml sets its own",
        "vlm_name_or_path": "Qwen/Qwen3-VL-4B-Instruct (see pretrain)",
    },
}

# What their launchers do that no field here expresses (docs/claims.md lists them as not reproduced).
NOT_EXPRESSIBLE = (
    "OFT block: their MLP_ActionHeader blocks are x + ReLU(Linear(LayerNorm(x))); ours are heads/layers.py's",
    "query placement: their OFT reads the last chunk_len action-token states of the prompt "
    "('Please predict the next K robot actions: <action>...'); ours appends learned queries per head",
    "prompt text: their suffix ' Please predict the next {K} robot actions: <action>{tokens}<action>.' and "
    "--datasets.vla_data.prompt_prefix_embodiment True; ours is prompt_text.py's",
    "image size buckets of fine-tuning ([[320,180],[280,210]] with QwenOFT / QwenPI_v4, which skip the "
    "image_size resize when buckets are set); one image_size per run here",
    "grippers binarised at 0.49 (their data configs); LeRobot's normaliser here",
)


def launcher_value(config, name: str):
    """A field's value as a run of `config` uses it: a recipe field resolved through the recipe,
    `head_loss_weights` as each head's weight (1 where unset)."""
    if name == "head_loss_weights":
        return {head: config.head_weight(head) for head in config.heads}
    return setting(config, name) if name in RECIPE_FIELDS else getattr(config, name)
