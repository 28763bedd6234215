"""Shallow-layer protection: freeze the vision encoder and the lower LLM layers for pre-training.

The frozen part is the vision tower (`freeze_vision_encoder`) and, with `freeze_llm_layers`,
LLM layers [0, n) plus (unless `freeze_embeddings` is false) the token embeddings below them;
in Qwen3-VL-2B/4B those are tied to `lm_head`, so the caption loss then trains the upper layers
against the original output head. Frozen
parameters get `requires_grad=False`, stay out of the optimizer and stay in eval mode. When the
whole bottom (vision tower, embeddings and the lower layers) is frozen, no tensor below the
first trainable layer requires grad, so autograd keeps none of their activations.
"""

from __future__ import annotations

from torch import nn


def frozen_layer_count(value: float, num_layers: int) -> int:
    """`freeze_llm_layers` as a count: a fraction in [0, 1) of `num_layers`, or an integer >= 1."""
    if value < 0 or (value >= 1 and value != int(value)):
        raise ValueError(
            f"--policy.freeze_llm_layers: expected a fraction in [0, 1) or a whole layer count, found {value}"
        )
    count = int(value) if value >= 1 else int(round(value * num_layers))
    if count > num_layers:
        raise ValueError(
            f"--policy.freeze_llm_layers: expected at most the model's {num_layers} layers, found {count}"
        )
    return count


def freeze_backbone(
    vlm: nn.Module, freeze_vision: bool, freeze_llm_layers: float, freeze_embeddings: bool = True
) -> list[nn.Module]:
    """Freeze in place; returns the frozen modules (the policy keeps them in eval mode)."""
    language = vlm.model.language_model
    count = frozen_layer_count(freeze_llm_layers, len(language.layers))
    frozen: list[nn.Module] = []
    if freeze_vision:
        frozen.append(vlm.model.visual)
    if count and freeze_embeddings:
        frozen.append(language.embed_tokens)
    frozen.extend(language.layers[:count])
    for module in frozen:
        module.requires_grad_(False)
        module.eval()
    return frozen
