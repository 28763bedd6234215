"""Loading a policy checkpoint: strict by default, backbone-only when the heads are reset.

Nothing is dropped or left uninitialised silently: a mismatch is an error naming the keys, and
with `reset_heads` the report lists every checkpoint key dropped and every parameter that was
freshly initialised instead. A training run whose head set differs from the checkpoint's starts
with fresh heads (the paper's fine-tuning protocol), and says so; so does one that leaves the
checkpoint's action space, layout or native (`stage_policy` sets `reset_heads` then). Loading for
evaluation never drops a head: a head of another shape is an error. Weights are checked finite
before a checkpoint is written.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from torch import nn

from .heads.registry import HEADS

HEADS_PREFIX = "heads."
logger = logging.getLogger(__name__)


def _tied_aliases(model: nn.Module) -> dict[str, set[str]]:
    """For each state-dict key, the keys sharing its storage (Qwen3-VL ties embeddings and lm_head)."""
    by_ptr: dict[int, set[str]] = {}
    state = model.state_dict()
    for key, tensor in state.items():
        by_ptr.setdefault(tensor.data_ptr(), set()).add(key)
    return {key: by_ptr[tensor.data_ptr()] for key, tensor in state.items()}


def _open_weights(model_file: str, device: str):
    """`safe_open`, with errors that name the file and say what is wrong with it."""
    if not Path(model_file).is_file():
        raise FileNotFoundError(f"{model_file}: expected the policy's weights file, found no such file")
    try:
        return safe_open(model_file, framework="pt", device=device)
    except SafetensorError as error:
        raise ValueError(
            f"{model_file}: expected a complete safetensors file, found {Path(model_file).stat().st_size} bytes "
            f"that do not parse ({error}); the file is truncated or corrupt, copy or download it again"
        ) from error


def head_hint(key: str, saved: tuple, wanted: tuple) -> str | None:
    """The owning head's advice for a mismatched `heads.<name>.<tensor>` key (see
    `ActionHead.shape_mismatch_hint`); None for a head the registry does not know."""
    name, tensor = key[len(HEADS_PREFIX):].split(".", 1)
    spec = HEADS.get(name)
    return spec.head_class.shape_mismatch_hint(tensor, saved, wanted) if spec else None


def _head_names(keys) -> set[str]:
    return {k[len(HEADS_PREFIX):].split(".", 1)[0] for k in keys if k.startswith(HEADS_PREFIX)}


def load_policy_weights(model: nn.Module, model_file: str, device: str, reset_heads: bool,
                        fresh_on_new_head_set: bool = False) -> dict:
    """Fill `model` from `model_file`; returns {"loaded", "dropped", "initialised"} key lists."""
    state = model.state_dict()
    with _open_weights(model_file, device) as f:
        saved_keys = list(f.keys())
        saved_heads, wanted_heads = _head_names(saved_keys), _head_names(state)
        if fresh_on_new_head_set and not reset_heads and saved_heads and saved_heads != wanted_heads:
            logger.info("the checkpoint's heads %s differ from this run's %s: starting with fresh heads",
                        sorted(saved_heads), sorted(wanted_heads))
            reset_heads = True
        dropped = sorted(k for k in saved_keys if reset_heads and k.startswith(HEADS_PREFIX))
        to_load = [k for k in saved_keys if k not in dropped]
        unexpected = sorted(k for k in to_load if k not in state)
        shapes = {k: tuple(f.get_slice(k).get_shape()) for k in to_load if k in state}
        mismatched = [f"{k}: checkpoint {shape}, policy {tuple(state[k].shape)}"
                      for k, shape in shapes.items() if shape != tuple(state[k].shape)]
        if mismatched:
            hint = " (a new head or action space: pass --policy.reset_heads=true)" if any(
                m.startswith(HEADS_PREFIX) for m in mismatched
            ) else ""
            hints = [head_hint(k, shape, tuple(state[k].shape)) for k, shape in shapes.items()
                     if shape != tuple(state[k].shape) and k.startswith(HEADS_PREFIX)]
            hint = next((f" ({h})" for h in hints if h), hint)
            raise RuntimeError(f"{model_file}: shapes differ from the policy{hint}: {mismatched[:10]}")
        tensors = {k: f.get_tensor(k) for k in to_load if k in state}

    aliases = _tied_aliases(model)
    covered = {alias for k in tensors for alias in aliases[k]}
    initialised = sorted(k for k in state if reset_heads and k.startswith(HEADS_PREFIX))
    missing = sorted(k for k in state if k not in covered and k not in initialised)
    if missing or unexpected:
        in_heads = all(k.startswith(HEADS_PREFIX) for k in missing + unexpected)
        hint = (" (a head built otherwise than the checkpoint's, e.g. another --policy.oft_image_readout: pass "
                "--policy.reset_heads=true for fresh heads)") if in_heads else ""
        raise RuntimeError(
            f"{model_file}: checkpoint does not match the policy; missing {len(missing)} keys "
            f"{missing[:10]}, unexpected {len(unexpected)} keys {unexpected[:10]}{hint}"
        )
    model.load_state_dict(tensors, strict=False)
    report = {"loaded": sorted(tensors), "dropped": dropped, "initialised": initialised}
    logger.info("VLAct weights from %s: loaded %d tensors", model_file, len(report["loaded"]))
    if reset_heads:
        logger.info("reset_heads: dropped %d checkpoint tensors: %s", len(dropped), dropped)
        logger.info("reset_heads: freshly initialised %d tensors: %s", len(initialised), initialised)
    return report


def check_finite_weights(state: dict, where) -> None:
    """Refuse to write a checkpoint whose weights hold NaN/inf (one device read at save time)."""
    names = [k for k, v in state.items() if v.is_floating_point()]
    if not names:
        return
    finite = torch.stack([torch.isfinite(state[k]).all() for k in names]).tolist()
    bad = [k for k, ok in zip(names, finite) if not ok]
    if bad:
        raise FloatingPointError(f"{where}: not written, {len(bad)} of {len(names)} weight tensors hold NaN/inf "
                                 f"(e.g. {bad[:5]}); the run diverged before this checkpoint")
