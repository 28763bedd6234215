"""`--policy.recipe`: the authors' released recipe (the default) or the paper's text, where the two differ.

A field a recipe sets is None in `VLActConfig` until someone sets it: read through
`config.setting(name)`, an unset field takes the chosen recipe's value, and a value given on the
command line or in a config file wins. config.json keeps None for such a field, so a run started
from a checkpoint with another `--policy.recipe` takes that recipe's values, while a value set
for the writing run stays set. Every value names its source (`Setting.source`); a training run
logs the settings it uses (`recipe_lines`), and docs/claims.md lists them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

FLOW_LOSS = "starVLA/VLAct starVLA/model/modules/action_model/flow_matching_loss.py (commit 44bbd16)"
PRETRAIN_SH = "starVLA/VLAct scripts/run_scripts/Pretrain/pretrain_qwen3_single_node.sh (commit 2fe8298)"
AUTHORS_YAML = "starVLA/VLAct examples/MolmoAct/train_files/starvla_cotrain_droid_molmoact_50.yaml (commit 44bbd16)"
PAPER = "VLAct-paper.txt"


@dataclass(frozen=True)
class Setting:
    value: Any
    source: str


RECIPES: dict[str, dict[str, Setting]] = {
    "authors": {
        "caption_loss_weight": Setting(0.2, f"--trainer.loss_scale.vlm 0.2 in {PRETRAIN_SH} (their example YAMLs' "
                                            f"trainer.loss_scale.vlm: 0.1 is overridden there, e.g. {AUTHORS_YAML})"),
        "freeze_embeddings": Setting(False, "the token embeddings and the tied lm_head train with the VLM at its "
                                            "learning rate (learning_rate.qwen_vl_interface: 1.0e-05, "
                                            f"freeze_modules: '' in {AUTHORS_YAML})"),
        "wrap_form": Setting("authors", "on OFT's joint elements the blend replaces the L1 (QwenHybrid_xrobot_padding.py "
                                        "_compute_action_loss with shortest_angular_joint_loss); the flow heads add it "
                                        f"({FLOW_LOSS}, flow_matching_loss_with_endpoint_wrap, lines 160-222)"),
        "wrap_loss_weight": Setting(0.5, f"endpoint_wrap_loss_weight 0.5 in {PRETRAIN_SH}"),
        "wrap_blend": Setting(0.5, f"0.5 |wrapped| + 0.5 |raw| ({FLOW_LOSS}, blend_angular_wrap_abs_error, lines 50-60)"),
    },
    "paper": {
        "caption_loss_weight": Setting(0.5, "the paper's w = 0.5 in L = L_action + w L_caption (DESIGN.md, section 1)"),
        "freeze_embeddings": Setting(True, "shallow-layer protection updates only 'the upper LLM layers and the "
                                           "action heads' (the embeddings stay frozen with the lower half; "
                                           f"{PAPER}, section 'Preserving the VLM's Vision-Language "
                                           "Representation')"),
        "wrap_form": Setting("added", "L_total^(h) = L_action^(h) + L_wrap^(h) for every head h (appendix 'Unified "
                                      "Joint Space and Wrap-Aware Loss', eq. total_wrap_loss)"),
        "wrap_loss_weight": Setting(1.0, "L_wrap enters with weight 1 (eq. total_wrap_loss)"),
        "wrap_blend": Setting(1.0, "L_wrap = |delta_wrap|, the wrapped residual only (eq. wrap_loss)"),
    },
}
RECIPE_NAMES = tuple(RECIPES)
RECIPE_FIELDS = tuple(RECIPES["authors"])


def check_recipe(config) -> None:
    if config.recipe not in RECIPES:
        raise ValueError(f"--policy.recipe: expected one of {list(RECIPE_NAMES)}, found {config.recipe!r}")


def setting(config, name: str) -> Any:
    """The value of recipe field `name`: the config's own if set, else the chosen recipe's."""
    value = getattr(config, name)
    return RECIPES[config.recipe][name].value if value is None else value


def recipe_lines(config) -> list[str]:
    """One line per recipe field: its value and where it comes from."""
    lines = []
    for name in RECIPE_FIELDS:
        own = getattr(config, name)
        chosen = RECIPES[config.recipe][name]
        where = f"set for this run (recipe {config.recipe}: {chosen.value!r})" if own is not None else \
            f"recipe {config.recipe}: {chosen.source}"
        lines.append(f"{name}={setting(config, name)!r} ({where})")
    return lines
