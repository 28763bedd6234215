"""`VLActConfig`: the `--policy.*` fields of `lerobot-train --policy.type=vlact`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig
from lerobot.policies.rtc.configuration_rtc import RTCConfig
from lerobot.utils.constants import ACTION

from lerobot_vlact.embodiments import LAYOUT_DIM

from .config_errors import cli_visible_errors
from .embodiment_choice import file_turns_layout_on, settle_embodiment
from .heads.registry import FIELD_GROUPS, FLOW_HEADS, HEAD_NAMES, HEADS, check_field_names
from .loss_fields import LossFields
from .recipes import check_recipe
from .recipes import setting as recipe_setting
from .stage_policy import checkpoint_config

DEFAULT_VLM = "Qwen/Qwen3-VL-4B-Instruct"
DTYPES = ("float32", "bfloat16", "float16")
NAN_ACTIONS = ("error", "mask")
ATTN_IMPLEMENTATIONS = (None, "eager", "sdpa", "flash_attention_2")
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")


@PreTrainedConfig.register_subclass("vlact")
@dataclass
class VLActConfig(PreTrainedConfig, LossFields, *FIELD_GROUPS):
    """Configuration of the VLAct policy: a Qwen3-VL backbone read by continuous action heads.

    Each head's own fields (oft_*, pi_*, gr00t_*, the flow heads' flow_*, a plugin head's) come
    from its field group (`heads/<head>.py`, listed by `heads/registry.py`); they are fields of
    this class like the ones below.

    Args:
        recipe: "authors" (the authors' released code) or "paper" (the paper's text) for the fields
            where the two differ (see recipes.py and docs/claims.md). Those fields default to None,
            the recipe's value; read them with `setting(name)`. A value set for a field wins.
        vlm_name_or_path: Qwen3-VL checkpoint, a hub id or a local folder. Its weights are loaded
            only when training starts from scratch; a restored checkpoint carries its own weights.
        vlm_revision: hub revision of `vlm_name_or_path` (tokenizer and weights come from it).
        vlm_config: the backbone's Hugging Face config, filled in when the backbone is first
            loaded. A restored policy builds the backbone from it, so it never downloads the
            base weights again. Leave it unset.
        vlm_image_mean, vlm_image_std: the backbone's pixel normalisation, read from its image
            processor at first load (Qwen3-VL: 0.5, 0.5).
        dtype: compute dtype of the backbone (drives accelerate's autocast in lerobot-train and
            the autocast of `predict_action_chunk`). Parameters stay float32.
        attn_implementation: attention kernel of the backbone (None = transformers' default).
        gradient_checkpointing: recompute backbone activations, and those of the PI layers and
            GR00T blocks, in backward to save memory.
        freeze_vision_encoder: freeze the vision tower (pre-training recipe: true).
        freeze_llm_layers: freeze the token embeddings and this many lower LLM layers: a
            fraction in [0, 1) of the layers (pre-training recipe: 0.5, layers 0-17 of 36) or
            a whole count. Fine-tuning unfreezes everything (0).
        freeze_embeddings: with freeze_llm_layers > 0, freeze the token embeddings too (tied to
            lm_head in Qwen3-VL-2B/4B). False trains them at the backbone learning rate, at the
            cost of keeping the frozen layers' activations for the backward pass into the
            embeddings (a recipe field: authors false, paper true).
        image_size: every camera image is resized to (height, width) before the backbone
            (the paper: 224 x 224); each a multiple of the backbone's patch x merge (Qwen3-VL:
            16 x 2 = 32), checked against its config when the backbone is loaded.
        embodiment: robot name written into the prompt; None takes the dataset's `robot_type`.
            With `action_layout`, the embodiment whose native actions map into the 20-dim layout
            and back: a name or alias of the checkpoint's own table (`embodiment_spec`, or a
            mixture checkpoint's `mixture_embodiments`), else a built-in one, else a YAML/JSON
            file (see docs/layout.md). A file turns `action_layout` on (it only has meaning for
            the layout) and is replaced by its embodiment's name, which the prompt holds; a
            built-in name without the layout stays a native-mode prompt name; a native run from a
            mixture checkpoint writes a robot its table names (by name or alias) as the table does.
        action_layout: predict in the paper's 20-dim partially unified layout (native actions are
            mapped in for training and back for the environment). Mixture datasets from
            `vlact-build-mixture` always use it. A run fine-tuning a mixture checkpoint on one robot
            predicts that robot's native action dims unless it is set (see stage_policy).
        mixture_embodiments: the embodiment table of a mixture dataset (filled from its metadata
            by every training run, see data/mixture/format.py; leave unset).
        mixture_sources: the mixture's sources as {"name", "embodiment", "weight"} (its mixture
            weights; filled with the table, for the model card; leave unset).
        mixture_cameras, mixture_flag_cameras: per entry of `mixture_embodiments`, the cameras that
            embodiment has (None: every camera), and the cameras a frame's camera-present flag names
            (None: no flag); filled with the table, leave unset. A training sample's prompt holds the
            images its flag marks present, else its embodiment's; a policy acting as a robot reads that
            robot's cameras.
        dataset_fps: control rate of the training data (filled from the dataset): the layout's
            delta end-effector slots are per-second velocities.
        embodiment_loss_weights: per-embodiment loss weight by name or alias (authors: single-arm 8,
            dual-arm 1); a sample's weight multiplies its mixture weight.
        nan_actions: a training dataset whose actions or state hold NaN/inf is refused before
            training ("error"), or its non-finite action steps get no loss ("mask").
        trained_with: the pre-training settings of the run that wrote a checkpoint (the fields in
            stage_policy.FINE_TUNING_DEFAULTS, and its action space: layout or not, the ACTION
            normalisation, the action width); a run started from it with `--policy.path` logs
            what it changes.
        wrap_loss, wrap_loss_weight, wrap_blend, wrap_min_t, wrap_form, loss_normalization,
            supervise_padded_steps: the loss arithmetic (see loss_fields.py).
        chunk_size: number of future actions predicted per chunk (the paper pre-trains with 50).
        n_action_steps: actions executed from each chunk before predicting the next one
            (unset: chunk_size).
        heads: action heads trained on the one backbone pass (any non-empty subset of the
            registry's heads: oft, pi, gr00t and installed plugins; the paper pre-trains all three
            built-ins: L_action = L_OFT + L_PI + L_GR00T).
        head_loss_weights: per-head loss weight (missing heads weigh 1).
        inference_head: the head `select_action` uses (default: the first of `heads`).
        reset_heads: when loading weights from a checkpoint, keep only its backbone and
            initialise the heads afresh (fine-tuning with a new head or a new action space). A
            training run whose head set or action space (layout or native) differs from the
            checkpoint's sets it itself, and says so. Applied once: the run's own checkpoints
            store it as false.
        caption_data: image-caption (or other VLM) data co-trained at every step with the VLM's
            own cross-entropy on assistant tokens: LLaVA-style .json/.jsonl, a `datasets` folder
            or parquet (see `lerobot_vlact/data/captions/records.py`). None: no caption stream.
        caption_image_root: folder the LLaVA image paths are relative to (default: the file's).
        caption_loss_weight: w in L = L_action + w * L_caption (a recipe field: authors' run 0.2,
            paper 0.5).
        caption_batch_size, caption_num_workers: the stream's per-rank batch and loader workers.
        caption_max_length: longest caption sample in tokens (longer ones are an error).
        caption_prompt: user turn for datasets that only have a caption column.
        optimizer_lr: learning rate of the heads (the paper: 1e-4).
        optimizer_lr_backbone: learning rate of the trainable backbone (the paper: 1e-5).
        optimizer_*, scheduler_*: AdamW and cosine-with-warmup presets (the paper's recipe); the
            schedule scales both groups alike.
        rtc_config: LeRobot's real-time chunking settings (None: off); `lerobot-rollout
            --inference.type=rtc` fills it. RTC steers the Euler steps of a flow inference head
            (pi, gr00t) towards the previous chunk's unexecuted actions; OFT has no steps to steer.
        compile_model, compile_mode: torch.compile the backbone's decoder layers and vision MLPs
            and each head's velocity field (flow heads) or MLP (OFT), in this torch.compile mode
            (see policies/vlact/compile.py).
        peft_vision_tower: with `lerobot-train --peft.*`, the default LoRA targets also cover the
            vision tower's attention and MLP projections (default: the LLM's only).
        action_range_centre: per native action dim, the centre of the training data's action
            (min + max) / 2, in native units (filled by a layout training run on a robot's dataset;
            leave unset). A predicted joint comes back as the equivalent angle nearest it when the
            state gives no reference (docs/layout.md).
        action_state_index: per native action dim, the index of the same joint in
            `observation.state` (matching feature names; without names, the same index when
            state and action have the same width), -1 where none (filled like
            action_range_centre). The current joint state is then the reference.
        embodiment_spec: the full spec of a single-robot layout run's embodiment (filled when the
            embodiment is resolved; leave unset): the checkpoint needs no embodiment file.
    """

    recipe: str = "authors"

    # Backbone.
    vlm_name_or_path: str = DEFAULT_VLM
    vlm_revision: str | None = None
    vlm_config: dict | None = None
    vlm_image_mean: list[float] | None = None
    vlm_image_std: list[float] | None = None
    dtype: str = "bfloat16"
    attn_implementation: str | None = None
    gradient_checkpointing: bool = False
    freeze_vision_encoder: bool = False
    freeze_llm_layers: float = 0.0
    freeze_embeddings: bool | None = None

    # Inputs.
    image_size: tuple[int, int] = (224, 224)
    embodiment: str | None = None
    action_layout: bool = False
    mixture_embodiments: list[dict] | None = None
    mixture_sources: list[dict] | None = None
    mixture_cameras: list[list[str]] | None = None
    mixture_flag_cameras: list[str] | None = None
    dataset_fps: float | None = None
    embodiment_loss_weights: dict[str, float] = field(default_factory=dict)
    nan_actions: str = "error"

    # Action chunking.
    n_obs_steps: int = 1
    chunk_size: int = 50
    n_action_steps: int | None = None  # None: chunk_size (resolved in __post_init__)

    # Heads.
    heads: list[str] = field(default_factory=lambda: ["oft"])
    head_loss_weights: dict[str, float] = field(default_factory=dict)
    inference_head: str | None = None
    reset_heads: bool = False

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    # Caption co-training.
    caption_data: str | None = None
    caption_image_root: str | None = None
    caption_loss_weight: float | None = None
    caption_batch_size: int = 4
    caption_num_workers: int = 2
    caption_max_length: int = 1024
    caption_prompt: str = "Describe the image."

    # Optimizer and schedule.
    optimizer_lr: float = 1e-4
    optimizer_lr_backbone: float = 1e-5
    optimizer_betas: tuple[float, float] = (0.9, 0.95)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int = 5_000
    scheduler_decay_steps: int = 100_000
    scheduler_decay_lr: float = 5e-7

    # Deployment: real-time chunking, compilation, LoRA targets.
    rtc_config: RTCConfig | None = None
    compile_model: bool = False
    compile_mode: str = "default"
    peft_vision_tower: bool = False

    # Native joint references: which turn a predicted joint angle comes back in (filled by the
    # training run from its dataset, like dataset_fps; see training_start._adopt_joint_references).
    action_range_centre: list[float] | None = None
    action_state_index: list[int] | None = None

    trained_with: dict | None = None

    # Portable embodiment: the acting robot's spec, held like a mixture's table.
    embodiment_spec: dict | None = None

    @cli_visible_errors
    def __post_init__(self):
        super().__post_init__()
        check_recipe(self)
        if self.n_action_steps is None:
            self.n_action_steps = self.chunk_size
        if self.dtype not in DTYPES:
            raise ValueError(f"--policy.dtype: expected one of {DTYPES}, found {self.dtype!r}")
        if self.attn_implementation not in ATTN_IMPLEMENTATIONS:
            raise ValueError(
                f"--policy.attn_implementation: expected one of {ATTN_IMPLEMENTATIONS}, "
                f"found {self.attn_implementation!r}"
            )
        if self.n_obs_steps != 1:
            raise ValueError(f"--policy.n_obs_steps: VLAct reads one observation, expected 1, found {self.n_obs_steps}")
        if self.chunk_size < 1:
            raise ValueError(f"--policy.chunk_size: expected >= 1, found {self.chunk_size}")
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(
                f"--policy.n_action_steps: expected between 1 and chunk_size={self.chunk_size}, "
                f"found {self.n_action_steps} (leave it unset to follow chunk_size; a checkpoint's "
                "config.json holds its own, set --policy.n_action_steps with a new --policy.chunk_size)"
            )
        self._check_heads()
        self.check_deployment()
        if self.nan_actions not in NAN_ACTIONS:
            raise ValueError(f"--policy.nan_actions: expected one of {NAN_ACTIONS}, found {self.nan_actions!r}")
        self.check_loss_arithmetic()
        self._resolve_embodiment()
        self.use_layout_normalisation()
        if self.setting("caption_loss_weight") < 0 or self.caption_batch_size < 1:
            raise ValueError(
                "--policy.caption_loss_weight / --policy.caption_batch_size: expected >= 0 / >= 1, "
                f"found {self.caption_loss_weight} / {self.caption_batch_size}"
            )
        self.image_size = tuple(self.image_size)
        if len(self.image_size) != 2 or any(not isinstance(s, int) or s < 1 for s in self.image_size):
            raise ValueError(
                "--policy.image_size: expected (height, width), two positive whole numbers of pixels, "
                f"found {self.image_size} (each must also be a multiple of the backbone's patch x merge, "
                "checked when the backbone is loaded)"
            )

    def _check_heads(self) -> None:
        known = HEAD_NAMES
        if not self.heads or len(set(self.heads)) != len(self.heads) or set(self.heads) - set(known):
            raise ValueError(f"--policy.heads: expected a non-empty subset of {list(known)}, found {self.heads}")
        if set(self.head_loss_weights) - set(self.heads):
            raise ValueError(
                f"--policy.head_loss_weights: expected keys among heads {self.heads}, "
                f"found {sorted(self.head_loss_weights)}"
            )
        if self.inference_head is not None and self.inference_head not in self.heads:
            raise ValueError(f"--policy.inference_head: expected one of {self.heads}, found {self.inference_head!r}")
        for group in FIELD_GROUPS:
            group.check(self)

    def check_deployment(self) -> None:
        """RTC needs a flow inference head; compile_mode must be one torch.compile knows."""
        if self.rtc_config is not None and self.rtc_config.enabled and self.active_inference_head not in FLOW_HEADS:
            raise ValueError(
                f"--policy.rtc_config: real-time chunking steers a flow head's Euler steps; expected the "
                f"inference head to be one of {list(FLOW_HEADS)}, found {self.active_inference_head!r} "
                "(set --policy.inference_head, or leave rtc_config unset)"
            )
        if self.compile_mode not in COMPILE_MODES:
            raise ValueError(f"--policy.compile_mode: expected one of {COMPILE_MODES}, found {self.compile_mode!r}")

    def setting(self, name: str):
        """A recipe field's value: its own if set, else `recipe`'s (see recipes.py)."""
        return recipe_setting(self, name)

    @property
    def active_inference_head(self) -> str:
        return self.inference_head or self.heads[0]

    def head_weight(self, head: str) -> float:
        return float(self.head_loss_weights.get(head, 1.0))

    def validate_features(self) -> None:
        """Check that the dataset/env gives what VLAct reads: cameras and one action vector."""
        if not self.image_features:
            raise ValueError(
                "VLAct needs at least one camera: no input feature of type VISUAL "
                f"(input features: {sorted(self.input_features)})"
            )
        if ACTION not in self.output_features:
            raise ValueError(f"VLAct needs an output feature '{ACTION}', found {sorted(self.output_features)}")
        for key, feature in self.image_features.items():
            if len(feature.shape) != 3 or feature.shape[0] != 3:
                raise ValueError(f"{key}: expected an RGB image feature of shape (3, H, W), found {feature.shape}")

    def _save_pretrained(self, save_directory: Path) -> None:
        """config.json describes the checkpoint as a starting point for fine-tuning (see `stage_policy`)."""
        super(VLActConfig, checkpoint_config(self))._save_pretrained(save_directory)

    def _resolve_embodiment(self) -> None:
        """A file turns the layout on; a single-robot layout run's embodiment is resolved now (its
        spec stored), unless the dataset's robot_type is still to name it (see training_start)."""
        file_turns_layout_on(self)
        if self.action_layout and not self.mixture_embodiments and self.embodiment is not None:
            settle_embodiment(self)

    def use_layout_normalisation(self) -> None:
        """Layout actions are scaled per embodiment by the layout itself (ACTION: IDENTITY; joints stay in
        radians). The mode it replaces is kept and comes back when the run turns out native: a mixture
        checkpoint's config.json holds MEAN_STD for the fine-tuning run that leaves its table behind."""
        current = self.normalization_mapping.get("ACTION")
        if self.uses_layout and current is not NormalizationMode.IDENTITY:
            self.native_action_normalisation = current  # not a field: never written to config.json
            self.normalization_mapping = {**self.normalization_mapping, "ACTION": NormalizationMode.IDENTITY}
        native = getattr(self, "native_action_normalisation", None)
        if not self.uses_layout and native is not None and current is not native:
            self.normalization_mapping = {**self.normalization_mapping, "ACTION": native}

    @property
    def action_mode(self) -> str:
        """The one decision between the action spaces (see `ActionLayout`): "mixture" (a mixture's
        table, actions already 20-dim), "robot" (one robot's native actions mapped into the layout)
        or "native" (the dataset's own action dims, no layout)."""
        if self.mixture_embodiments:
            return "mixture"
        return "robot" if self.action_layout else "native"

    @property
    def uses_layout(self) -> bool:
        return self.action_mode != "native"

    @property
    def camera_keys(self) -> list[str]:
        """Camera keys in the order their images enter the prompt."""
        return [k for k, ft in self.input_features.items() if ft.type is FeatureType.VISUAL]

    @property
    def action_dim(self) -> int:
        """What the heads predict: 20 layout slots, or the native action dims."""
        return LAYOUT_DIM if self.uses_layout else self.output_features[ACTION].shape[0]

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
        )

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None


check_field_names(HEADS, {f.name for f in dataclasses.fields(PreTrainedConfig)} | set(VLActConfig.__annotations__)
                  | {f.name for f in dataclasses.fields(LossFields)})
