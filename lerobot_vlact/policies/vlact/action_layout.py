"""`ActionLayout`: the one owner of the policy's action space, built once in `VLActPolicy.__init__`.

It holds the embodiment table (a mixture's, or the one robot being fine-tuned), the acting
embodiment, the per-embodiment masks and loss weights as device buffers, and turns
- a training batch into `ActionTargets` (actions, validity, per-sample weights, periodic mask,
  embodiment ids) without a host sync;
- a predicted chunk back into the acting embodiment's native actions, each joint the equivalent
  angle nearest its reference: the current raw joint state where the state holds that joint,
  else the centre of the training data's action range (see `joint_references`, docs/layout.md).

Three modes (`VLActConfig.action_mode` decides which; this class reads it):
- native: the heads predict the dataset's own action dims (no layout; a known robot's absolute
  joints in radians with the wrap term, see native_joints.py);
- robot: `action_layout` on a native dataset: its embodiment maps actions into the 20 slots;
- mixture: a `vlact-build-mixture` dataset: actions are already 20-dim, NaN where unsupervised,
  and each frame names its embodiment and mixture weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor, nn

from lerobot_vlact.data.mixture.format import EMBODIMENT_COLUMN, WEIGHT_COLUMN
from lerobot_vlact.embodiments import LAYOUT_DIM, Embodiment, LayoutTransform, find_embodiment
from lerobot_vlact.processors.prompt import EMBODIMENT_INDEX_KEY

from .embodiment_choice import settle_embodiment
from .heads.base import REDUCTIONS


@dataclass
class ActionTargets:
    """What every head's loss reads. B samples, T chunk steps, D predicted dims."""

    actions: Tensor  # (B, T, D) float32, 0 where unsupervised
    valid: Tensor  # (B, T, D) float32: 1 where a target counts (an active slot, finite, and not a
    #                padded step unless --policy.supervise_padded_steps)
    weight: Tensor  # (B,) float32: mixture weight x embodiment loss weight
    periodic: Tensor | None  # (B, D) bool on absolute-joint slots (native: `native_joint_dims`); None when the
    #                          wrap loss cannot apply
    embodiment_id: Tensor  # (B,) long index into the table
    normalization: str = "batch_elements"  # --policy.loss_normalization

    def reduce(self, values: Tensor, mask: Tensor) -> Tensor:
        """(N, ...) element losses and 0/1 mask (N may be B times the flow heads' noise draws) ->
        (N,) per-sample losses whose mean is the batch loss under `normalization`."""
        return REDUCTIONS[self.normalization](values, mask)


def native_periodic_mask(config, native_dim: int) -> Tensor:
    """(native_dim,) True on a native run's absolute joints (`native_joint_dims`, in radians)."""
    mask = torch.zeros(native_dim, dtype=torch.bool)
    dims = config.native_joint_dims or []
    if any(not isinstance(d, int) or not 0 <= d < native_dim for d in dims):
        raise ValueError(f"--policy.native_joint_dims: expected indices into the {native_dim} native action dims, "
                         f"found {dims}")
    mask[dims] = True
    return mask


class ActionLayout(nn.Module):
    def __init__(self, config):
        super().__init__()
        native_dim = config.output_features[ACTION].shape[0]
        self.fps = config.dataset_fps
        self.mode = config.action_mode
        if self.mode == "mixture":
            self.table = [Embodiment.from_spec(s, "mixture_embodiments") for s in config.mixture_embodiments]
        elif self.mode == "robot":
            self.table = [settle_embodiment(config)]  # the checkpoint's own spec, a built-in or a file
        else:
            self.table = []
        self.names = [e.name for e in self.table] or [str(config.embodiment)]
        acting = find_embodiment(self.table, config.embodiment) if self.mode == "mixture" else 0
        self.acting_index = acting
        self.acting = self.table[acting] if self.table and acting is not None else None
        if self.mode != "native":
            if self.acting is not None and self.acting.action_dim != native_dim:
                raise ValueError(f"--policy.embodiment={config.embodiment}: expected {self.acting.action_dim}-dim "
                                 f"actions, the dataset's '{ACTION}' has {native_dim}")
            if self.acting is None and native_dim != LAYOUT_DIM:
                raise ValueError(f"--policy.embodiment: expected one of the checkpoint's embodiments {self.names} "
                                 f"to map {native_dim}-dim native actions, found {config.embodiment!r}")
        self.dim = config.action_dim
        self.input_dim = self.acting.action_dim if self.mode == "robot" else self.dim  # of a batch's actions
        masks = [e.dim_mask for e in self.table] or [torch.ones(native_dim, dtype=torch.bool)]
        periodic = [e.periodic_mask for e in self.table] or [native_periodic_mask(config, native_dim)]
        self.register_buffer("dim_masks", torch.stack(masks), persistent=False)
        self.register_buffer("periodic_masks", torch.stack(periodic), persistent=False)
        self.wrap = bool(config.wrap_loss) and bool(self.periodic_masks.any())
        self.normalization, self.supervise_padded = config.loss_normalization, config.supervise_padded_steps
        self.register_buffer("loss_weights", self._loss_weights(config.embodiment_loss_weights), persistent=False)
        if self.acting is not None:
            if self.fps is None and "eef" in self.acting.kinds:
                raise ValueError(f"--policy.dataset_fps: expected the control rate of the training data for "
                                 f"'{self.acting.name}''s delta end-effector dims (per-second velocities), found None")
            self.transform = LayoutTransform(self.acting, self.fps)  # its buffers follow the policy's device
            self.joint_references(config)

    def joint_references(self, config) -> None:
        """Buffers of the acting embodiment's joint references: `acting_centre` (d,) native values and,
        for joints whose state dim is known, `acting_state_index` (d,) into the raw state."""
        dim, name = self.acting.action_dim, self.acting.name
        centre, index = config.action_range_centre, config.action_state_index
        for flag, values in (("action_range_centre", centre), ("action_state_index", index)):
            if values is not None and len(values) != dim:
                raise ValueError(f"--policy.{flag}: expected {dim} values (one per native action dim of '{name}'), "
                                 f"found {len(values)}")
        state = config.input_features.get(OBS_STATE)
        self.state_dim = state.shape[0] if state is not None else 0
        index = list(index or [-1] * dim)
        if any(not isinstance(i, int) or not -1 <= i < self.state_dim for i in index):
            raise ValueError(f"--policy.action_state_index: expected indices into the {self.state_dim}-dim "
                             f"'{OBS_STATE}' or -1, found {index}")
        self.register_buffer("acting_centre", torch.tensor(centre or [0.0] * dim, dtype=torch.float32), persistent=False)
        from_state = [i >= 0 and kind == "joint" for i, kind in zip(index, self.acting.kinds)]
        self.state_referenced = any(from_state)  # host flag: no state read when no joint has a state dim
        self.register_buffer("acting_state_index", torch.tensor([max(i, 0) for i in index]), persistent=False)
        self.register_buffer("acting_from_state", torch.tensor(from_state), persistent=False)

    def _loss_weights(self, weights: dict[str, float]) -> Tensor:
        """(E,) per-embodiment loss weights; a name that matches no embodiment is an error."""
        values = [1.0] * len(self.names)
        for name, weight in (weights or {}).items():
            index = find_embodiment(self.table, name) if self.table else (0 if str(name).lower() == self.names[0].lower() else None)
            if index is None:
                raise ValueError(f"--policy.embodiment_loss_weights: unknown embodiment {name!r}; expected names among "
                                 f"{self.names} (this run's embodiments)")
            if not weight >= 0:
                raise ValueError(f"--policy.embodiment_loss_weights: expected a weight >= 0 for {name!r}, found {weight}")
            values[index] = float(weight)
        return torch.tensor(values)

    @property
    def num_embodiments(self) -> int:
        return len(self.names)

    # ---- training ------------------------------------------------------------------------------
    def targets(self, batch: dict, chunk_size: int) -> ActionTargets:
        """The targets of a preprocessed training batch (B, chunk_size, native or 20 dims). Padded
        steps hold LeRobot's repeat of the episode's last action; they count unless
        `supervise_padded_steps` is off."""
        actions = batch[ACTION].float()
        if actions.ndim != 3 or tuple(actions.shape[1:]) != (chunk_size, self.input_dim):
            raise ValueError(f"'{ACTION}': expected (B, {chunk_size}, {self.input_dim}), found {tuple(actions.shape)}")
        if self.mode == "mixture":
            for key in (EMBODIMENT_COLUMN, WEIGHT_COLUMN):
                if key not in batch:
                    raise KeyError(f"'{key}': expected in a VLAct mixture batch, found keys {sorted(batch)}")
            ids = batch[EMBODIMENT_COLUMN].reshape(-1).long()
            weight = batch[WEIGHT_COLUMN].reshape(-1).float() * self.loss_weights[ids]
        else:
            ids = torch.full((actions.shape[0],), self.acting_index or 0, dtype=torch.long, device=actions.device)
            weight = self.loss_weights[ids]
            if self.mode == "robot":
                actions = self.to_layout(actions)
        valid = torch.isfinite(actions) & self.dim_masks[ids][:, None, :]
        if f"{ACTION}_is_pad" in batch and not self.supervise_padded:
            valid = valid & ~batch[f"{ACTION}_is_pad"][..., None]
        periodic = self.periodic_masks[ids] if self.wrap else None
        return ActionTargets(torch.where(valid, actions, 0.0), valid.float(), weight, periodic, ids,
                             self.normalization)

    def to_layout(self, native: Tensor) -> Tensor:
        """(..., native dims) of the acting embodiment -> (..., 20) (native mode: as is)."""
        if self.mode == "native" or self.acting is None:
            return native
        return self.transform.to_layout(native)

    # ---- inference -----------------------------------------------------------------------------
    def inference_ids(self, batch_size: int, device) -> Tensor:
        return torch.full((batch_size,), self.acting_index or 0, dtype=torch.long, device=device)

    def to_native(self, chunk: Tensor, raw_state: Tensor | None = None) -> Tensor:
        """(B, T, D) predictions -> (B, T, native dims) of the acting embodiment (native mode: as is).
        Each joint is the equivalent angle nearest the sample's raw state of that joint ((B, S), when
        given, finite and mapped by `action_state_index`), else nearest `action_range_centre`."""
        if self.mode == "native" or self.acting is None:
            return chunk
        reference = self.acting_centre
        if raw_state is not None and self.state_referenced:
            state = torch.as_tensor(raw_state, device=chunk.device, dtype=chunk.dtype)
            if tuple(state.shape) != (chunk.shape[0], self.state_dim):
                raise ValueError(f"raw '{OBS_STATE}': expected ({chunk.shape[0]}, {self.state_dim}) (batch, the "
                                 f"policy's state width), found {tuple(state.shape)}")
            current = state.index_select(-1, self.acting_state_index)
            reference = torch.where(self.acting_from_state & torch.isfinite(current), current, reference)[:, None, :]
        return self.transform.to_native(chunk, reference)

    def sample_embodiments(self, batch: dict, batch_size: int) -> list[int]:
        """Each sample's index into the table, as host ints: a mixture frame's from the prompt step's
        list (no device sync; a batch without it reads the column), else the acting embodiment."""
        if self.mode == "mixture" and EMBODIMENT_INDEX_KEY in batch:
            return [int(i) for i in batch[EMBODIMENT_INDEX_KEY]]
        if self.mode == "mixture" and EMBODIMENT_COLUMN in batch:
            return [int(i) for i in batch[EMBODIMENT_COLUMN].reshape(-1).tolist()]
        return [self.acting_index or 0] * batch_size

