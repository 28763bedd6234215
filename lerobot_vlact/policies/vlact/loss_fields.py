"""`LossFields`: the loss-arithmetic fields of `VLActConfig` (`--policy.<field>`), one field group.

    wrap_loss: wrap-aware loss on absolute-joint dims (false for the ablation).
    wrap_loss_weight, wrap_blend: weight of the term and blend * |wrapped| + (1 - blend) * |raw|
        (recipe fields: authors 0.5 and 0.5, paper 1 and 1).
    wrap_min_t: the flow time from which the flow heads get the term (0.2, the authors').
    native_joint_dims: the native action dims that are absolute joints, trained in radians with
        the wrap term (filled by a native training run from its embodiment, see native_joints.py;
        leave unset). None: a native run has no wrap term.
    wrap_form: how the wrap term meets each head's loss (a recipe field). "authors" (their
        released code): on OFT's joint elements the blended residual replaces the L1
        (wrap_loss_weight unused there); the flow heads add wrap_loss_weight x the blended term of
        their clean-action estimate. "added" (the paper's): every head adds wrap_loss_weight x
        the blended term; with weight 1 and blend 1 that is L_total = L_action + |delta_wrap|.
    loss_normalization: a head's batch loss. "batch_elements" (the authors' code): the sum over
        the batch of sample weight x supervised element loss over the batch's count of supervised
        elements (a 14-dim sample weighs twice a 7-dim one of the same weight). "per_sample": the
        weighted mean over samples of each one's mean over its own elements. Either way the
        per-sample losses of forward(reduction="none") average to the loss.
    supervise_padded_steps: chunk steps past an episode's end (`action_is_pad`) are trained on what
        LeRobot puts there, the repeat of the episode's last action (true: the authors' loader
        supervises its padded steps); false leaves them out of the loss.
The paper states neither a normalisation nor what padded steps get, so those two are not recipe
fields: both recipes take the authors' values.
"""

from __future__ import annotations

from dataclasses import dataclass

LOSS_NORMALIZATIONS = ("batch_elements", "per_sample")
WRAP_FORMS = ("authors", "added")


@dataclass
class LossFields:
    wrap_loss: bool = True
    wrap_loss_weight: float | None = None
    wrap_blend: float | None = None
    wrap_min_t: float = 0.2
    wrap_form: str | None = None
    native_joint_dims: list[int] | None = None
    loss_normalization: str = "batch_elements"
    supervise_padded_steps: bool = True

    def check_loss_arithmetic(self) -> None:
        """Raise ValueError naming the `--policy.<field>` whose value is not one it takes."""
        for flag, allowed in (("wrap_form", (None, *WRAP_FORMS)), ("loss_normalization", LOSS_NORMALIZATIONS),
                              ("supervise_padded_steps", (True, False))):
            value = getattr(self, flag)
            if value not in allowed or (value is not None and type(value) is not type(allowed[-1])):
                raise ValueError(f"--policy.{flag}: expected one of {tuple(a for a in allowed if a is not None)}, "
                                 f"found {value!r}")
