"""`--policy.compile_model`: torch.compile the blocks that do the arithmetic.

Compiled (regional compilation, one graph per kind of block, shared by all its layers): each
LLM decoder layer and each vision block's MLP of the backbone, and what each head names in its
`compile_targets` (flow heads: the velocity field; OFT: its MLP). Not compiled: Qwen3-VL's glue
in transformers (position ids, the vision grid, deepstack merging and the vision attention's
per-image split read tensor values on the host and break the graph; compiling the whole inner
model gave ~40 graphs and a 5x longer compile for the same result), tokenisation, the loss arithmetic, the Euler loop and RTC guidance. Results match
eager up to floating-point reassociation (tests/test_compile.py states the tolerance).
Compilation happens lazily at the first call; a new input shape (training's R noise draws
against inference's batch) compiles once more.
"""

from __future__ import annotations

import types

import torch
from torch import nn


def compile_policy(policy: nn.Module, mode: str) -> None:
    """In place; the parameters and their state-dict names are unchanged."""
    for layer in policy.backbone.vlm.model.language_model.layers:
        layer.compile(mode=mode)
    for block in policy.backbone.vlm.model.visual.blocks:
        block.mlp.compile(mode=mode)
    for head in policy.heads.values():
        for name in head.compile_targets:
            # Bound per instance through MethodType, so that a deep copy (PEFT's modules_to_save)
            # rebinds it to the copy instead of running the original head's parameters.
            setattr(head, name, types.MethodType(torch.compile(getattr(type(head), name), mode=mode), head))
