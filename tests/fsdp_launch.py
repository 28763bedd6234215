"""Stock `lerobot-train` (lerobot.scripts.lerobot_train.main) for the launcher of tests/test_fsdp.py, with two
additions for CPU processes and one record.

1. accelerate (1.16, state.py) enters FSDP mode only on accelerator devices: a gloo process on the CPU stays
   MULTI_CPU and silently ignores the FSDP configuration it was launched with. Here an Accelerator that
   accelerate launched with FSDP (ACCELERATE_USE_FSDP=true) on CPU processes takes FSDP mode with the plugin
   accelerate builds from that configuration, on device "cpu" (FSDP1 refuses accelerate's "cpu:0" as
   device_id: "Inconsistent compute device and `device_id`").
2. LeRobot gathers the full state dicts with offload_to_cpu=True (common/train_utils.py), as does accelerate's
   get_state_dict at the end of training. On a CPU compute device torch FSDP1's offload frees the only copy of
   an unsharded parameter (FlatParamHandle.to_cpu: segfault) and returns the optimizer moments as views of one
   gather buffer (_optim_utils._unflatten_orig_param_states: exp_avg and exp_avg_sq alias). The tensors already
   live on the CPU, so the state dict configs are built with offload_to_cpu=False here.

With VLACT_TRAIN_RECORD=DIR every process writes DIR/rank{R}.json: per step the loss, grad norm, the policy's
logged terms, the batch's sample indices, the head blocks recomputed, and at the optimizer step the local numel
of the gradients and sums of the AdamW moments the step finds; after the first step what the rank holds (local
numel of its trainable and frozen parameters and of AdamW's exp_avg tensors).
Both additions act only on CPU processes launched with FSDP (on GPUs accelerate's own FSDP mode and LeRobot's
offload stay as they are); the record works alike in every run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import accelerate
import torch
from accelerate.utils import DistributedType, FullyShardedDataParallelPlugin
from torch.distributed.fsdp import FullOptimStateDictConfig, FullStateDictConfig

import lerobot.scripts.lerobot_train as lerobot_train


class CpuFsdpAccelerator(accelerate.Accelerator):
    """accelerate's Accelerator; on CPU processes launched with FSDP, in FSDP mode."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        state = self.state
        if state.distributed_type == DistributedType.MULTI_CPU and os.environ.get("ACCELERATE_USE_FSDP") == "true":
            for config in (FullStateDictConfig, FullOptimStateDictConfig):  # before the plugin builds its own
                _without_offload(config)
            shared = accelerate.state.PartialState._shared_state
            state.fsdp_plugin = FullyShardedDataParallelPlugin()  # from the launch's FSDP_* variables
            state.distributed_type = shared["distributed_type"] = DistributedType.FSDP
            state.device = shared["device"] = torch.device("cpu")


def _without_offload(cls) -> None:
    init = cls.__init__

    def no_offload(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.offload_to_cpu = False  # the compute device is the CPU: nothing to offload (see 2. above)

    cls.__init__ = no_offload


class Record:
    """What one rank saw, written to DIR/rank{R}.json after every step."""

    def __init__(self, folder: Path):
        self.path = folder / f"rank{int(os.environ.get('RANK', 0))}.json"
        self.data = {"steps": [], "held": None}
        self.at_step: dict = {}
        self.recomputed: list[str] = []

    def before_step(self, optimizer, args, kwargs) -> None:
        """Optimizer pre-step hook: the rank's gradients, and its AdamW moments as the step finds them."""
        params = [p for group in optimizer.param_groups for p in group["params"]]
        moments = [s for s in optimizer.state.values() if "exp_avg" in s]
        self.at_step = {
            "grads": sum(p.grad.numel() for p in params if p.grad is not None),
            "exp_avg_abs_sum": sum(s["exp_avg"].abs().sum().item() for s in moments),
            "exp_avg_sq_sum": sum(s["exp_avg_sq"].sum().item() for s in moments),
        }

    def step(self, train_metrics, policy, batch, optimizer, output: dict | None) -> None:
        index = batch.get("index")
        self.data["steps"].append({
            "loss": train_metrics.loss.val, "grad_norm": train_metrics.grad_norm.val,
            "terms": {k: float(v) for k, v in (output or {}).items() if isinstance(v, (int, float))},
            "index": index.tolist() if torch.is_tensor(index) else None,
            "recomputed": sorted(set(self.recomputed)), "recomputations": len(self.recomputed), **self.at_step,
        })
        self.recomputed.clear()
        if self.data["held"] is None:
            params = list(policy.parameters())
            self.data["held"] = {
                "distributed_type": accelerate.state.PartialState().distributed_type.value,
                "trainable": sum(p.numel() for p in params if p.requires_grad),
                "frozen": sum(p.numel() for p in params if not p.requires_grad),
                "exp_avg": sum(s["exp_avg"].numel() for s in optimizer.state.values() if "exp_avg" in s),
                "exp_avg_tensors": sum("exp_avg" in s for s in optimizer.state.values()),
            }
        self.path.write_text(json.dumps(self.data))


def record_updates(folder: Path) -> None:
    """Wrap lerobot-train's update_policy so that each step is recorded, with the head blocks that
    `--policy.gradient_checkpointing` recomputed in it (heads/checkpointing.py's checkpoint calls)."""
    from lerobot_vlact.policies.vlact.heads import checkpointing

    record = Record(folder)
    update = lerobot_train.update_policy
    checkpoint = checkpointing.checkpoint

    def counted(block, *args, **kwargs):
        record.recomputed.append(type(block).__name__)
        return checkpoint(block, *args, **kwargs)

    def recorded(train_metrics, policy, batch, optimizer, *args, **kwargs):
        adamw = getattr(optimizer, "optimizer", optimizer)  # accelerate's AcceleratedOptimizer wraps it
        if not record.data["steps"]:
            adamw.register_step_pre_hook(record.before_step)
        train_metrics, output = update(train_metrics, policy, batch, optimizer, *args, **kwargs)
        record.step(train_metrics, policy, batch, adamw, output)
        return train_metrics, output

    checkpointing.checkpoint = counted
    lerobot_train.update_policy = recorded


if __name__ == "__main__":
    accelerate.Accelerator = CpuFsdpAccelerator  # lerobot-train imports it from accelerate when it starts
    if os.environ.get("VLACT_TRAIN_RECORD"):
        record_updates(Path(os.environ["VLACT_TRAIN_RECORD"]))
    lerobot_train.main()
