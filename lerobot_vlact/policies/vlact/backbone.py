"""The Qwen3-VL backbone: camera images + prompt -> latent sequence z (last hidden states).

Loading rules:
- training from scratch loads `vlm_name_or_path` (weights, tokenizer, image statistics) and
  records the Hugging Face config in `VLActConfig.vlm_config`;
- a restored policy (`config.pretrained_path` set) builds the network from that stored config
  without initialising or downloading weights: the policy checkpoint carries them, and its
  tokenizer and image processor (see `backbone_files`);
- either way `--policy.image_size` is checked against the backbone's own patch geometry (patch x
  spatial merge, from its vision config) before any weight is read.

The forward never computes `lm_head` logits: it runs the inner `Qwen3VLModel` only.

Action queries: the prompt ends with `<|action_query|>` placeholders, which pass through every
LLM layer. At the input of the first trainable layer (layer 0 when nothing is frozen) the learned
vectors of the query-owning heads (the OFT head's `query_embeddings`) are added to the
placeholders' states ("observed": by then each has attended to the images and the instruction),
or replace them ("injected", older checkpoints). They travel as keyword arguments of the layer
call, so gradient checkpointing recomputes the same placement. Below that layer nothing requires
grad, so frozen layers keep no activations; causal attention means no earlier position reads
the query positions.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import Tensor, nn
from transformers import AutoImageProcessor, AutoTokenizer, DynamicCache, Qwen3VLConfig, Qwen3VLForConditionalGeneration
from transformers.initialization import no_init_weights

from lerobot_vlact.prompt_text import ACTION_QUERY_TOKEN, action_prompt

from .backbone_files import backbone_source
from .backbone_files import check_vlm_source as _check_vlm_source
from .configuration_vlact import VLActConfig
from .freezing import frozen_layer_count
from .patch_projection import use_matmul_patch_projection
from .vision_attention import use_batched_vision_attention
from .vision_positions import use_cached_position_tables
from .pixels import check_image_size, images_to_patches, tokens_per_image
from .stored_config import stored_config_json

PROMPT_CACHE_SIZE = 1024
QUERY_KWARG = "vlact_action_queries"
QUERY_MODE_KWARG = "vlact_query_mode"
QUERY_END_KWARG = "vlact_appended_tokens"


def to_device(tensor: Tensor, device: torch.device) -> Tensor:
    """A host tensor onto `device` without making the host wait (pinned, non-blocking on CUDA)."""
    if device.type == "cuda":
        return tensor.pin_memory().to(device, non_blocking=True)
    return tensor.to(device)


def _place_queries(layer: nn.Module, args: tuple, kwargs: dict):
    """Forward pre-hook of the query layer: the learned queries (K, D) are added to ("observed") or
    replace ("injected") the K positions that end the prompt, before the `QUERY_END_KWARG` appended
    token positions (0: the last K)."""
    queries = kwargs.get(QUERY_KWARG)
    if queries is None:
        return None
    hidden = args[0]
    end = hidden.shape[1] - kwargs.get(QUERY_END_KWARG, 0)
    start = end - queries.shape[0]
    queries = queries.to(hidden.dtype)
    if kwargs.get(QUERY_MODE_KWARG, "observed") == "observed":
        queries = hidden[:, start:end] + queries
    placed = torch.cat([hidden[:, :start], queries.expand(hidden.shape[0], -1, -1), hidden[:, end:]], dim=1)
    return (placed, *args[1:]), kwargs


class Continuation:
    """The decoding steps after a backbone pass: `step(ids)` (B, 1) -> (B, 1, D) last hidden states of
    those tokens, which attend to the pass's cached keys and values and to the earlier steps. Each
    step's rotary position is the row's next text position (all three axes alike, as Qwen3-VL places
    text after images), so a decoded token sits where the same token appended in training sat."""

    def __init__(self, model: nn.Module, cache: DynamicCache, mask: Tensor, next_positions: Tensor):
        self.model, self.cache, self.mask, self.next_positions = model, cache, mask, next_positions

    def step(self, ids: Tensor) -> Tensor:
        self.mask = torch.cat([self.mask, torch.ones_like(self.mask[:, :1])], dim=1)
        positions = self.next_positions[None, :, None].expand(3, -1, 1)
        self.next_positions = self.next_positions + 1
        out = self.model(input_ids=ids, attention_mask=self.mask, position_ids=positions, past_key_values=self.cache,
                         use_cache=True)
        return out.last_hidden_state


def load_tokenizer(source: dict):
    """The backbone's tokenizer (`source`: from `backbone_source`) plus VLAct's action-query token."""
    tokenizer = AutoTokenizer.from_pretrained(**source)
    tokenizer.add_tokens([ACTION_QUERY_TOKEN], special_tokens=True)
    return tokenizer


def _stored_backbone_config(config: VLActConfig) -> None:
    """A recipe file naming `pretrained_path` has no `vlm_config`: take it from that checkpoint."""
    saved = stored_config_json(config.pretrained_path, config.pretrained_revision)
    for key in ("vlm_config", "vlm_image_mean", "vlm_image_std"):
        if getattr(config, key) is None and saved.get(key) is not None:
            setattr(config, key, saved[key])


def _load_vlm(config: VLActConfig) -> Qwen3VLForConditionalGeneration:
    attn = {"attn_implementation": config.attn_implementation} if config.attn_implementation else {}
    if config.pretrained_path is not None and config.vlm_config is None:
        _stored_backbone_config(config)
    if config.pretrained_path is not None and config.vlm_config is not None:
        hf_config = Qwen3VLConfig(**config.vlm_config)
        check_image_size(config.image_size, hf_config.vision_config)
        with no_init_weights():  # the policy checkpoint fills every weight
            model = Qwen3VLForConditionalGeneration._from_config(hf_config, dtype=torch.float32, **attn)
        model.tie_weights()  # skipped with the weight init; Qwen3-VL ties embeddings and lm_head
        return model
    if config.pretrained_path is not None:
        raise ValueError(
            f"checkpoint {config.pretrained_path}: expected `vlm_config` in its config.json, found none; "
            "it was not written by VLAct"
        )
    _check_vlm_source(config.vlm_name_or_path)
    hf_config = Qwen3VLConfig.from_pretrained(config.vlm_name_or_path, revision=config.vlm_revision)
    check_image_size(config.image_size, hf_config.vision_config)  # before the weights are read
    return Qwen3VLForConditionalGeneration.from_pretrained(
        config.vlm_name_or_path, revision=config.vlm_revision, dtype=torch.float32, **attn
    )


class QwenVLBackbone(nn.Module):
    """Wraps Qwen3-VL; `forward(images, prompts, n_queries)` -> (z, mask).

    images: list over cameras of (B, 3, H, W) float tensors in [0, 1] at `config.image_size`
    (with `sample_cameras`, each sample's prompt holds only its own cameras' images).
    prompts: B strings (embodiment + instruction, from the prompt processor step).
    n_queries: action-query tokens appended after the prompt (0 for heads that read all of z).
    Returns z (B, L, D) and its attention mask (B, L), left-padded: the queries are z[:, -n_queries:].
    """

    def __init__(self, config: VLActConfig):
        super().__init__()
        self.vlm = _load_vlm(config)
        use_matmul_patch_projection(self.vlm)
        use_cached_position_tables(self.vlm)
        use_batched_vision_attention(self.vlm)
        source = backbone_source(config)
        self.tokenizer = load_tokenizer(source)
        self.image_processor = AutoImageProcessor.from_pretrained(**source)  # saved with each checkpoint
        if config.vlm_image_mean is None or config.vlm_image_std is None:
            config.vlm_image_mean = [float(v) for v in self.image_processor.image_mean]
            config.vlm_image_std = [float(v) for v in self.image_processor.image_std]
        self.action_query_id = self.tokenizer.convert_tokens_to_ids(ACTION_QUERY_TOKEN)
        if self.action_query_id >= self.vlm.get_input_embeddings().num_embeddings:
            self.vlm.resize_token_embeddings(len(self.tokenizer))
        config.vlm_config = self.vlm.config.to_dict()
        layers = self.vlm.model.language_model.layers
        self.query_layer = min(frozen_layer_count(config.freeze_llm_layers, len(layers)), len(layers) - 1)
        layers[self.query_layer].register_forward_pre_hook(_place_queries, with_kwargs=True)
        if config.gradient_checkpointing:
            self.vlm.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
        vision = self.vlm.config.vision_config
        self.patch_size = vision.patch_size
        self.temporal_patch_size = vision.temporal_patch_size
        self.merge_size = vision.spatial_merge_size
        self.image_size = tuple(config.image_size)
        self.n_image_tokens = tokens_per_image(self.image_size, self.patch_size, self.merge_size)
        self.register_buffer("pixel_mean", torch.tensor(config.vlm_image_mean), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(config.vlm_image_std), persistent=False)
        self._prompt_ids: OrderedDict[tuple[str, int, int], list[int]] = OrderedDict()

    @property
    def hidden_size(self) -> int:
        return self.vlm.config.text_config.hidden_size

    def _token_ids(self, prompt: str, n_cameras: int, n_queries: int) -> list[int]:
        """Qwen chat format: user turn with the images then the prompt, assistant turn opened."""
        key = (prompt, n_cameras, n_queries)
        if key in self._prompt_ids:
            self._prompt_ids.move_to_end(key)
            return self._prompt_ids[key]
        text = action_prompt(prompt, n_cameras, self.n_image_tokens, n_queries)
        ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
        self._prompt_ids[key] = ids
        if len(self._prompt_ids) > PROMPT_CACHE_SIZE:
            self._prompt_ids.popitem(last=False)
        return ids

    def tokenize(self, prompts: list[str], n_cameras: int | list[int], n_queries: int,
                 appended: list[list[int]] | None = None) -> tuple[Tensor, Tensor]:
        """Input ids and attention mask, (B, L + S) each, on the host: the prompts left-padded to L;
        `n_cameras`: the image runs of every prompt, or per prompt; `appended`: per prompt, token ids
        after it (a token-emitting head's), right-padded to S (S = 0 without)."""
        counts = [n_cameras] * len(prompts) if isinstance(n_cameras, int) else list(n_cameras)
        rows = [self._token_ids(p, n, n_queries) for p, n in zip(prompts, counts, strict=True)]
        tails = appended or [[] for _ in rows]
        length, tail = max(len(r) for r in rows), max(len(t) for t in tails)
        pad_id = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else 0
        input_ids = torch.full((len(rows), length + tail), pad_id, dtype=torch.long)
        mask = torch.zeros((len(rows), length + tail), dtype=torch.long)
        for i, (row, after) in enumerate(zip(rows, tails, strict=True)):
            input_ids[i, length - len(row) : length + len(after)] = torch.tensor(row + list(after))
            mask[i, length - len(row) : length + len(after)] = 1
        return input_ids, mask

    def rope_positions(self, input_ids: Tensor, mask: Tensor, n_images: int) -> Tensor:
        """(3, B, L) multimodal rotary positions, by the model's own `get_rope_index`, on host tensors:
        left to the model, it walks the device tensors sample by sample and reads them back."""
        height, width = self.image_size
        grid = torch.tensor([[1, height // self.patch_size, width // self.patch_size]]).expand(n_images, 3)
        token_types = (input_ids == self.vlm.config.image_token_id).to(torch.int32)
        positions, _ = self.vlm.model.get_rope_index(input_ids, token_types, grid, attention_mask=mask)
        return positions

    def image_token_index(self, input_ids: Tensor, n_cameras: int, sample_cameras: list[tuple[int, ...]] | None
                          ) -> Tensor:
        """(B, n_cameras, T) positions in the row of each camera's T image tokens, on the host; -1 where
        the sample's prompt lacks that camera. `sample_cameras` as in `forward`."""
        index = torch.full((input_ids.shape[0], n_cameras, self.n_image_tokens), -1, dtype=torch.long)
        for row, ids in enumerate(input_ids):
            cameras = range(n_cameras) if sample_cameras is None else sample_cameras[row]
            positions = (ids == self.vlm.config.image_token_id).nonzero().view(len(cameras), self.n_image_tokens)
            index[row, list(cameras)] = positions
        return index

    def run(self, input_ids: Tensor, mask: Tensor, images: Tensor | None, queries: Tensor | None = None,
            position_ids: Tensor | None = None, query_mode: str = "observed", n_appended: int = 0,
            cache: DynamicCache | None = None) -> Tensor:
        """Last hidden states (B, L, D) of the inner model; images (N, 3, H, W) in [0, 1] fill the
        <|image_pad|> runs in order of appearance (None for text-only); queries (K, D) are added to
        ("observed") or replace ("injected") the K positions before the last `n_appended` at the query
        layer; position_ids: precomputed (3, B, L) or None; `cache`: filled with the pass's keys and
        values (for `Continuation`)."""
        kwargs = {} if queries is None else {QUERY_KWARG: queries, QUERY_MODE_KWARG: query_mode,
                                             QUERY_END_KWARG: n_appended}
        if position_ids is not None:
            kwargs["position_ids"] = position_ids
        if images is not None and images.shape[0] > 0:
            pixel_values, grid_thw = images_to_patches(
                images, self.pixel_mean, self.pixel_std, self.patch_size, self.temporal_patch_size, self.merge_size
            )
            mm_token_type_ids = (input_ids == self.vlm.config.image_token_id).to(torch.int32)
            kwargs.update(
                pixel_values=pixel_values.to(self.vlm.dtype), image_grid_thw=grid_thw, mm_token_type_ids=mm_token_type_ids
            )
        out = self.vlm.model(input_ids=input_ids, attention_mask=mask, use_cache=cache is not None,
                             past_key_values=cache, **kwargs)
        return out.last_hidden_state

    def forward(self, images: list[Tensor], prompts: list[str], n_queries: int, queries: Tensor | None = None,
                sample_cameras: list[tuple[int, ...]] | None = None,
                query_mode: str = "observed", appended: list[list[int]] | None = None,
                continuation: bool = False, image_index: bool = False,
                ) -> tuple[Tensor, Tensor] | tuple[Tensor, Tensor, Continuation | Tensor]:
        """queries: (n_queries, D) learned vectors of the query positions, or None (placeholders
        only); query_mode: how they meet the placeholders' states (see `run`).
        sample_cameras: per sample, the indices into `images` of the cameras its prompt holds (a
        mixture of robots with different cameras), or None: every sample holds every camera.
        appended: per sample, token ids after the queries (see `tokenize`): z and the mask are then
        (B, L + S); `continuation`: also return a `Continuation` of this pass (its KV cache);
        `image_index` (not with it): also return `image_token_index` on the device.
        Token ids, mask and rotary positions are made on the host and copied once, asynchronously."""
        if image_index and continuation:
            raise ValueError("backbone pass: image_index and continuation cannot both be asked for")
        counts = [len(images)] * len(prompts) if sample_cameras is None else [len(c) for c in sample_cameras]
        input_ids, mask = self.tokenize(prompts, counts, n_queries, appended)
        positions = self.rope_positions(input_ids, mask, sum(counts))
        index = self.image_token_index(input_ids, len(images), sample_cameras) if image_index else None
        n_appended = max((len(t) for t in appended), default=0) if appended else 0
        device = images[0].device
        input_ids, mask, positions = (to_device(t, device) for t in (input_ids, mask, positions))
        # one image per (sample, camera it holds), in prompt order: (B * cams, 3, H, W) when all hold all
        if sample_cameras is None:
            stacked = torch.stack(images, dim=1).flatten(0, 1)
        else:
            stacked = torch.stack([images[c][b] for b, cameras in enumerate(sample_cameras) for c in cameras])
        cache = DynamicCache(config=self.vlm.config.text_config) if continuation else None
        z = self.run(input_ids, mask, stacked, queries, positions, query_mode, n_appended, cache)
        if continuation:
            next_positions = positions.amax(dim=(0, 2)) + 1  # where each row's next text token goes
            return z, mask, Continuation(self.vlm.model, cache, mask, next_positions)
        return (z, mask) if index is None else (z, mask, to_device(index, device))

    def caption_loss(self, input_ids: Tensor, mask: Tensor, labels: Tensor, images: Tensor | None) -> Tensor:
        """The VLM's own next-token cross-entropy; `lm_head` runs only at supervised positions."""
        hidden = self.run(input_ids, mask, images)
        targets = labels[:, 1:]
        supervised = targets != -100
        logits = self.vlm.lm_head(hidden[:, :-1][supervised])
        return torch.nn.functional.cross_entropy(logits.float(), targets[supervised])
