"""`VLActPolicy`: cameras + prompt -> Qwen3-VL once -> z -> every head's per-sample loss -> weighted mean.

Training: the action layout turns the batch into targets (actions, validity, per-sample weights);
one backbone pass gives z; each head reduces its element losses (+ the wrap-aware term on
joints) to per-sample losses whose mean is its batch loss (`--policy.loss_normalization`: over
the batch's supervised elements, or each sample's own); the per-sample total is weighted by the
sample's mixture and embodiment weights, and the batch loss is its mean over the batch
(+ w * L_caption).
Inference: the same single backbone pass, then the inference head (flow heads integrate their
velocity field over `flow_steps`, reusing z and the keys/values derived from it).
"""

import builtins
import dataclasses
import logging
import math
from collections import deque
from pathlib import Path
from typing import TypeVar

import torch
import torch.nn.functional as F
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_STATE
from lerobot.utils.device_utils import resolve_safetensors_device
from torch import Tensor, nn

from lerobot_vlact.data.captions.checkpoint import restore_caption_state, save_caption_state
from lerobot_vlact.data.captions.stream import CaptionStream, build_caption_stream
from lerobot_vlact.processors.prompt import CAMERAS_PRESENT_KEY, PROMPT_KEY
from lerobot_vlact.processors.raw_state import RAW_STATE_KEY
from lerobot_vlact.prompt_text import format_prompt

from .action_layout import ActionLayout, ActionTargets
from .backbone import QwenVLBackbone
from .base_flags import warn_unhonoured_flags
from .camera_sets import CameraSets
from .backbone_files import save_backbone_files
from .compile import compile_policy
from .configuration_vlact import VLActConfig
from .freezing import freeze_backbone
from .heads.base import HeadInputs
from .held_out import HeldOutMetrics
from .image_states import image_token_states
from .heads.checkpointing import enable_head_checkpointing
from .heads.queries import assign_query_positions, query_embeddings, query_placement
from .heads.registry import FLOW_HEADS, HEADS
from .hub_access import check_push_access
from .hub_publishing import HubPublishing
from .peft_targets import default_peft_targets
from .rtc import prefix_guidance, rtc_processor_for
from .recipes import recipe_lines
from .stage_policy import report_inherited
from .training_start import adopt_dataset, log_changes
from .stored_config import adopt_stored_head_fields
from .vocabulary_extension import extend_vocabulary
from .weights_loading import check_finite_weights, load_policy_weights

logger = logging.getLogger(__name__)
T = TypeVar("T", bound="VLActPolicy")


class VLActPolicy(HubPublishing, PreTrainedPolicy):
    config_class = VLActConfig
    name = "vlact"

    def __init__(self, config: VLActConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        warn_unhonoured_flags(config)
        self.starts_training_run = dataset_meta is not None
        if self.starts_training_run:
            check_push_access(config)  # before any work: LeRobot pushes only after the last step
            adopted = adopt_dataset(config, dataset_meta)  # first: it settles the action space reported on
            changes = report_inherited(config) + adopted
            log_changes(changes, config.pretrained_path or "scratch")
            logger.info("VLAct recipe settings: %s", "; ".join(recipe_lines(config)))
        self.layout = ActionLayout(config)
        mixture = config.action_mode == "mixture"
        self.camera_sets = CameraSets(config.camera_keys, self.layout.names, config.mixture_cameras if mixture else None,
                                      config.mixture_flag_cameras if mixture else None)
        # LeRobot's `--eval_steps` on a held-out split: per-head metrics beside its eval_loss.
        self.held_out = HeldOutMetrics(config, dataset_stats, self.layout) if self.starts_training_run else None
        self.backbone = QwenVLBackbone(config)
        self.frozen_modules = freeze_backbone(self.backbone.vlm, config.freeze_vision_encoder,
                                              config.freeze_llm_layers, config.setting("freeze_embeddings"))
        state = config.input_features.get(OBS_STATE)
        state_dim = state.shape[0] if state is not None else 0
        self.heads = nn.ModuleDict({
            name: HEADS[name].build(config, self.backbone.hidden_size, state_dim, self.layout.num_embodiments)
            for name in config.heads
        })
        # Every query-owning head's block of action-query tokens ends the prompt, whichever head reads.
        self.n_queries = assign_query_positions(self.heads)
        for name, head in self.heads.items():  # a token-emitting head's tokens are new ids of the backbone's vocabulary
            if head.emits_tokens:
                head.first_token_id = extend_vocabulary(self.backbone.vlm, self.heads, name)
        self.query_mode = query_placement(self.heads)
        self.reads_image_tokens = any(head.reads_image_tokens for head in self.heads.values())
        self.head_init_report: dict[str, dict] = {}
        if config.pretrained_path is None:  # a new policy: every head is fresh (else see _load_as_safetensor)
            self._init_fresh_heads(list(self.heads))
        self._caption_stream: CaptionStream | None = None
        self._training_steps = 0
        self._acting_head_said = False
        enable_head_checkpointing(self.heads, config.gradient_checkpointing)
        self.init_rtc_processor()
        if config.compile_model:
            compile_policy(self, config.compile_mode)
        self.reset()

    # ---- loading -------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls: builtins.type[T], pretrained_name_or_path: str | Path, *, config=None, **kwargs) -> T:
        """Marks the config as restored, so the backbone is built from the stored HF config, and
        rebuilds the heads it was trained with where its config.json predates a head field."""
        hub_keys = ("force_download", "proxies", "token", "cache_dir", "local_files_only")
        hub_kwargs = {k: kwargs[k] for k in hub_keys if k in kwargs}
        if config is None:
            config = PreTrainedConfig.from_pretrained(pretrained_name_or_path, revision=kwargs.get("revision"),
                                                      **hub_kwargs)
        # The checkpoint being restored (not a stale path from its config.json): its backbone files.
        config.pretrained_path, config.pretrained_revision = Path(pretrained_name_or_path), kwargs.get("revision")
        adopt_stored_head_fields(config, pretrained_name_or_path, kwargs.get("revision"), **hub_kwargs)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model: T, model_file: str, map_location: str, strict: bool) -> T:
        """Strict load, or backbone-only with `reset_heads` or, when a training run changes the head
        set, automatically (see `weights_loading`). Under a PEFT adapter (`use_peft`) this is the base
        checkpoint: its backbone is kept, the heads come from the adapter (among its `modules_to_save`)."""
        device = resolve_safetensors_device(map_location)
        backbone_only = model.config.reset_heads or model.config.use_peft
        model.load_report = load_policy_weights(
            model, model_file, device, backbone_only, fresh_on_new_head_set=model.starts_training_run
        )
        model.config.reset_heads = False  # applied; this run's checkpoints reload their own heads
        for name, head in model.heads.items():
            restored = not any(k.startswith(f"heads.{name}.") for k in model.load_report["initialised"])
            if head.emits_tokens and head.tokenizer_given and restored:
                raise ValueError(f"--policy.fast_tokenizer_path: the checkpoint's '{name}' head was trained with the "
                                 "tokenizer saved in the checkpoint, found another one given for it; leave the flag "
                                 "unset to keep the checkpoint's, or pass --policy.reset_heads=true for a fresh head")
        if not model.config.use_peft:  # under an adapter the heads come from the adapter
            model._init_fresh_heads(sorted({k.split(".")[1] for k in model.load_report["initialised"]}))
        return model

    def _init_fresh_heads(self, names: list[str]) -> None:
        """Each named (freshly built) head's pretrained parts, reported in `head_init_report`."""
        for name in names:
            report = self.heads[name].init_from_pretrained()
            if report is not None:
                self.head_init_report[name] = report

    def _save_pretrained(self, save_directory: Path, state_dict: dict | None = None) -> None:
        """LeRobot's config.json + model.safetensors (never with non-finite weights), the tokenizer
        and image processor (see `backbone_files`) and the caption stream's position (for `--resume`)."""
        check_finite_weights(state_dict if state_dict is not None else self.state_dict(), save_directory)
        super()._save_pretrained(save_directory, state_dict=state_dict)
        save_backbone_files(self.backbone.tokenizer, self.backbone.image_processor, save_directory)
        for head in self.heads.values():
            head.save_files(save_directory)
        save_caption_state(self._caption_stream, save_directory)

    # ---- training ------------------------------------------------------------------------
    def get_optim_params(self) -> list[dict]:
        """Parameter groups: the trainable backbone at `optimizer_lr_backbone`, the heads at
        `optimizer_lr`. Frozen parameters are in neither."""
        backbone = [p for p in self.backbone.parameters() if p.requires_grad]
        heads = [p for p in self.heads.parameters() if p.requires_grad]
        groups = [{"params": backbone, "lr": self.config.optimizer_lr_backbone}] if backbone else []
        return groups + [{"params": heads, "lr": self.config.optimizer_lr}]

    def train(self, mode: bool = True) -> "VLActPolicy":
        """Frozen modules stay in eval mode (no dropout) whatever LeRobot asks. Back in training mode,
        the held-out metrics of the evaluation that just ended are logged (see `held_out`)."""
        super().train(mode)
        if mode and self.held_out is not None:
            self.held_out.log_and_reset()
        for module in self.frozen_modules:
            module.eval()
        return self

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)

    def _cameras(self, batch: dict, keys: list[str]) -> list[Tensor]:
        """The images of the cameras `keys`, (B, 3, H, W) each; a missing one is named with what is there."""
        missing = [key for key in keys if key not in batch]
        if missing:
            found = sorted(k for k in batch if k.startswith("observation.image"))
            raise KeyError(
                f"camera '{missing[0]}': expected in the observation, found only {found}; "
                "map your camera names with --rename_map"
            )
        return [batch[key] if batch[key].ndim == 4 else batch[key].unsqueeze(0) for key in keys]

    def _warn_unused_cameras(self, batch: dict) -> None:
        """Names the cameras of a training batch that the policy does not read (LeRobot keeps a
        checkpoint's cameras under --policy.path, and a camera mapped onto a new name is then unused)."""
        unused = sorted(k for k in batch if k.startswith("observation.image") and not k.endswith("_is_pad")
                        and k not in self.config.camera_keys)
        if unused:
            logger.warning("cameras %s of the training batch are not inputs of this policy, which reads %s (the "
                           "cameras it was built or pre-trained with); they are ignored. Map your cameras onto "
                           "those names with --rename_map to train on them.", unused, list(self.config.camera_keys))

    def _encode(self, batch: dict, appended: list[list[int]] | None = None, continuation: bool = False):
        """One backbone pass: z (B, L, D) and its mask (B, L) (L + S with `appended`; + a `Continuation`)."""
        return self._backbone_pass(batch, appended, continuation)[0]

    def _encode_inputs(self, batch: dict, inputs: HeadInputs, appended: list[list[int]] | None = None):
        """(z, z_mask, inputs) of `_encode`, `inputs` given the image-token states when a head reads them."""
        (z, z_mask, *index), keys = self._backbone_pass(batch, appended, image_index=self.reads_image_tokens)
        if index:
            states = image_token_states(z, index[0], keys, self.config.camera_keys)
            inputs = dataclasses.replace(inputs, image_states=states)
        return z, z_mask, inputs

    def _backbone_pass(self, batch: dict, appended: list[list[int]] | None = None, continuation: bool = False,
                       image_index: bool = False) -> tuple[tuple, list[str]]:
        """The backbone's output (see `QwenVLBackbone.forward`) and the cameras it read. Each sample's
        prompt holds the images of the cameras its frame has (`camera_sets`), chosen on the host."""
        if PROMPT_KEY not in batch:
            raise KeyError(f"'{PROMPT_KEY}': expected from VLAct's preprocessor, found keys {sorted(batch)}")
        instructions = list(batch[PROMPT_KEY])
        embodiments = self.layout.sample_embodiments(batch, len(instructions))
        keys, per_sample = self.camera_sets.for_samples(embodiments, batch.get(CAMERAS_PRESENT_KEY))
        size = tuple(self.config.image_size)
        images = [
            image if tuple(image.shape[-2:]) == size
            else F.interpolate(image, size=size, mode="bilinear", antialias=True, align_corners=False)
            for image in self._cameras(batch, keys)
        ]
        prompts = [format_prompt(self.layout.names[e], text) for e, text in zip(embodiments, instructions)]
        out = self.backbone(images, prompts, self.n_queries, query_embeddings(self.heads), per_sample,
                            self.query_mode, appended, continuation, image_index)
        return out, keys

    def _head_inputs(self, batch: dict, embodiment_id: Tensor) -> HeadInputs:
        return HeadInputs(state=batch.get(OBS_STATE), embodiment_id=embodiment_id)

    def _emitting_head(self):
        """The head whose tokens the backbone predicts (FAST), or None."""
        return next((head for head in self.heads.values() if head.emits_tokens), None)

    def _encode_for_training(self, batch: dict, targets: ActionTargets, inputs: HeadInputs):
        """(z, z_mask, inputs) of the batch's one backbone pass. With a token-emitting head its target
        tokens follow the prompt and the queries in that pass; z and z_mask stop before them (causal
        attention: every other head reads what it reads without them), and the head's states and
        targets go into `inputs`."""
        emitting = self._emitting_head()
        if emitting is None:
            return self._encode_inputs(batch, inputs)
        appended = emitting.token_ids(targets)
        z, z_mask, inputs = self._encode_inputs(batch, inputs, appended)
        prompt_length = z.shape[1] - max(len(row) for row in appended)
        inputs = dataclasses.replace(inputs, token_states=z[:, prompt_length - 1:],
                                     token_targets=emitting.token_targets(appended, z.device))
        return z[:, :prompt_length], z_mask[:, :prompt_length], inputs

    def _sample(self, head, batch: dict, z: Tensor, z_mask: Tensor, inputs: HeadInputs, **kwargs) -> Tensor:
        """A head's chunk; a token-emitting head decodes through the KV cache of its own prompt pass."""
        if head.emits_tokens:
            z, z_mask, continuation = self._encode(batch, continuation=True)
            inputs = dataclasses.replace(inputs, decode=continuation.step)
        return head.sample(z, z_mask, inputs, **kwargs)

    def forward(self, batch: dict, reduction: str = "mean") -> tuple[Tensor, dict]:
        """Loss and per-head losses (python floats): `loss_<head>` and, for a head with a wrap-aware
        term this step, `wrap_<head>`, that term's part of it. `reduction="none"` gives the (B,) per-sample
        losses, already weighted, whose mean is the scalar loss (LeRobot's `--sample_weighting`)."""
        if reduction not in ("mean", "none"):
            raise ValueError(f"reduction: expected 'mean' or 'none', found {reduction!r}")
        if self.training and self._training_steps == 0:
            self._warn_unused_cameras(batch)
        targets: ActionTargets = self.layout.targets(batch, self.config.chunk_size)
        z, z_mask, inputs = self._encode_for_training(batch, targets, self._head_inputs(batch, targets.embodiment_id))
        per_head = {name: head.loss(z, z_mask, targets, inputs) for name, head in self.heads.items()}
        if not self.training and self.held_out is not None:
            chunks = {name: self._sample(head, batch, z, z_mask, inputs).float() for name, head in self.heads.items()}
            self.held_out.add(batch, targets, per_head, chunks, batch.get(RAW_STATE_KEY))
        per_sample = sum(self.config.head_weight(name) * loss for name, loss in per_head.items())
        weighted = per_sample * targets.weight
        logged = {f"loss_{name}": (loss * targets.weight).mean() for name, loss in per_head.items()}
        logged.update({f"wrap_{name}": (head.last_wrap * targets.weight).mean() for name, head in self.heads.items()
                       if head.last_wrap is not None})  # the wrap-aware part of each head's loss
        caption = None
        caption_weight = self.config.setting("caption_loss_weight")
        if self.training and self.config.caption_data and caption_weight > 0:
            caption = self._caption_loss(z.device)
            logged["loss_caption"] = caption
        total = weighted + caption_weight * caption if caption is not None else weighted
        values = torch.stack([v.detach().float() for v in logged.values()]).tolist()  # the one host read
        info = dict(zip(logged, values))
        self._training_steps += int(self.training)
        if not all(math.isfinite(v) for v in values):
            raise FloatingPointError(
                f"non-finite loss at training step {self._training_steps} of this process: {info}; "
                f"batch frames {batch['index'].tolist() if 'index' in batch else 'unknown'} "
                "(check the data of these frames, the learning rate and --policy.dtype)"
            )
        return (total if reduction == "none" else total.mean()), info

    def _caption_loss(self, device: torch.device) -> Tensor:
        """The VLM's cross-entropy on this step's caption batch (the stream starts on first use)."""
        if self._caption_stream is None:
            self._caption_stream = build_caption_stream(
                self.config, self.backbone.tokenizer, self.backbone.n_image_tokens, device
            )
            restore_caption_state(self._caption_stream, self.config.pretrained_path)
        batch = self._caption_stream.next()
        return self.backbone.caption_loss(batch["input_ids"], batch["attention_mask"], batch["labels"], batch["images"])

    # ---- inference -----------------------------------------------------------------------
    def _autocast(self, device: torch.device):
        dtype = getattr(torch, self.config.dtype)
        return torch.autocast(device_type=device.type, dtype=dtype, enabled=dtype != torch.float32)

    @torch.no_grad()
    def predict_action_chunk(
        self,
        batch: dict,
        noise: Tensor | None = None,
        inference_delay: int | None = None,
        prev_chunk_left_over: Tensor | None = None,
        execution_horizon: int | None = None,
    ) -> Tensor:
        """(B, chunk_size, native action dims) normalised actions from the inference head (in layout
        mode mapped back from the 20 slots to the acting embodiment, each joint the equivalent angle
        nearest the raw state the preprocessor kept, else the training data's range: see
        `ActionLayout.to_native`); one backbone pass, and no host sync between it and the returned chunk
        (a token-emitting head reads each decoded token to stop at its end token).

        Real-time chunking (flow heads, with `rtc_config`): `prev_chunk_left_over` (T, A) or
        (B, T, A), the previous chunk's unexecuted actions as this method returned them, steers
        the Euler steps so that the first `inference_delay` actions follow it (see `rtc`).
        """
        acting_cameras, _ = self.camera_sets.for_samples([self.layout.acting_index or 0])
        camera = self._cameras(batch, acting_cameras)[0]
        device, batch_size = camera.device, camera.shape[0]
        name = self.config.active_inference_head
        head = self.heads[name]
        if not self._acting_head_said:  # once per policy, at its first chunk (tests read it from lerobot-eval)
            logger.info("VLAct acts with its '%s' head (--policy.inference_head)", name)
            self._acting_head_said = True
        guidance = None
        if prev_chunk_left_over is not None:
            guidance = prefix_guidance(self.config, self.rtc_processor, prev_chunk_left_over.to(device),
                                       inference_delay, execution_horizon, batch_size, self.layout.to_layout)
        inputs = self._head_inputs(batch, self.layout.inference_ids(batch_size, device))
        with self._autocast(device):
            z, z_mask, inputs = (None, None, inputs) if head.emits_tokens else self._encode_inputs(batch, inputs)
            sample_kwargs = {"guidance": guidance} if guidance is not None else {}
            chunk = self._sample(head, batch, z, z_mask, inputs, noise=noise, **sample_kwargs).float()
        return self.layout.to_native(chunk, batch.get(RAW_STATE_KEY))

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> Tensor:
        """One action (B, action_dim); a new chunk is predicted when the queue is empty."""
        if not self._action_queue:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()

    # ---- deployment: real-time chunking, LoRA -------------------------------------------
    def supports_rtc(self) -> bool:
        """True when the inference head integrates a velocity field (PI, GR00T)."""
        return self.config.active_inference_head in FLOW_HEADS

    def init_rtc_processor(self) -> None:
        """(Re)build LeRobot's RTC processor from `config.rtc_config` (lerobot-rollout calls this
        after setting it); an error naming rtc_config when the inference head is OFT."""
        self.rtc_processor = rtc_processor_for(self.config)

    def wrap_with_peft(self, peft_config=None, peft_cli_overrides: dict | None = None):
        """LeRobot's PEFT wrapping; the wrapper's checkpoints then carry VLAct's card: PEFT's
        `save_pretrained` (each `lerobot-train` checkpoint) writes its README.md through
        `create_or_update_model_card`, an empty template otherwise."""
        model = super().wrap_with_peft(peft_config=peft_config, peft_cli_overrides=peft_cli_overrides)
        model.create_or_update_model_card = self._save_adapter_card
        return model

    def _save_adapter_card(self, output_dir) -> None:
        self.generate_model_card(None, self.name, self.config.license, self.config.tags).save(
            str(Path(output_dir) / "README.md"))

    def _get_default_peft_targets(self) -> dict:
        """LoRA on the trainable LLM layers' attention and MLP projections (and the vision tower's
        with `peft_vision_tower`); every head is trained in full and saved with the adapter."""
        return default_peft_targets(self.config, self.backbone.vlm, list(self.heads))
