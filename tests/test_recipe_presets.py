"""`--policy.recipe`: the authors' released values by default, the paper's on request, a set field wins,
and a checkpoint hands its unset fields to the next run's recipe."""

from __future__ import annotations

import dataclasses
import json

import pytest
from factories import make_batch, make_config, make_policy
from lerobot.configs.policies import PreTrainedConfig
from test_pretraining import write_llava

from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from lerobot_vlact.policies.vlact.configuration_vlact import VLActConfig
from lerobot_vlact.policies.vlact.recipes import RECIPE_FIELDS, RECIPES, recipe_lines


def test_every_recipe_sets_the_same_fields_each_with_a_source():
    defaults = {f.name: f.default for f in dataclasses.fields(VLActConfig)}
    assert set(RECIPES) == {"authors", "paper"}
    for name, settings in RECIPES.items():
        assert tuple(settings) == RECIPE_FIELDS, name
        assert all(setting.source.strip() for setting in settings.values()), name
    assert all(defaults[field] is None for field in RECIPE_FIELDS)  # unset until a recipe or a user sets it


@pytest.mark.parametrize(("recipe", "weight"), [("authors", 0.2), ("paper", 0.5)])
def test_the_recipe_gives_the_value_and_a_set_field_wins(tiny_vlm, recipe, weight):
    assert make_config(tiny_vlm, recipe=recipe).setting("caption_loss_weight") == weight
    assert make_config(tiny_vlm, recipe=recipe, caption_loss_weight=0.7).setting("caption_loss_weight") == 0.7


def test_an_unknown_recipe_names_the_field(tiny_vlm):
    with pytest.raises(VLActConfigError, match=r"--policy.recipe: expected one of \['authors', 'paper'\], found 'mine'"):
        make_config(tiny_vlm, recipe="mine")


def test_the_caption_loss_enters_with_the_recipes_weight(tiny_vlm, tmp_path):
    data = write_llava(tmp_path)
    for recipe, weight in (("authors", 0.2), ("paper", 0.5)):
        policy, pre, _ = make_policy(tiny_vlm, seed=7, recipe=recipe, caption_data=data, caption_num_workers=0)
        policy.train()
        loss, info = policy.forward(pre(make_batch()))
        assert loss.item() == pytest.approx(info["loss_oft"] + weight * info["loss_caption"], rel=1e-6)


def test_a_checkpoint_keeps_unset_fields_unset_for_the_next_runs_recipe(tiny_vlm, tmp_path):
    for name, own in (("unset", None), ("set", 0.7)):
        policy, _, _ = make_policy(tiny_vlm, caption_loss_weight=own)
        folder = tmp_path / name
        policy.save_pretrained(folder)
        stored = json.loads((folder / "config.json").read_text())
        assert stored["recipe"] == "authors" and stored["caption_loss_weight"] == own
        again = PreTrainedConfig.from_pretrained(folder)
        paper = PreTrainedConfig.from_pretrained(folder, cli_overrides=["--recipe=paper"])
        assert again.setting("caption_loss_weight") == (0.2 if own is None else own)
        assert paper.setting("caption_loss_weight") == (0.5 if own is None else own)


def test_the_run_says_where_each_value_comes_from(tiny_vlm):
    lines = recipe_lines(make_config(tiny_vlm, recipe="paper"))
    assert lines[RECIPE_FIELDS.index("caption_loss_weight")].startswith("caption_loss_weight=0.5 (recipe paper: the paper's")
    lines = recipe_lines(make_config(tiny_vlm, caption_loss_weight=0.3))
    assert lines[RECIPE_FIELDS.index("caption_loss_weight")] == \
        "caption_loss_weight=0.3 (set for this run (recipe authors: 0.2))"


@pytest.mark.parametrize(("recipe", "trains"), [("authors", True), ("paper", False)])
def test_the_embeddings_train_under_the_authors_recipe_and_stay_frozen_under_the_papers(tiny_vlm, recipe, trains):
    policy, pre, _ = make_policy(tiny_vlm, recipe=recipe, freeze_vision_encoder=True, freeze_llm_layers=1)
    embed = policy.backbone.vlm.get_input_embeddings().weight
    assert embed.requires_grad is trains
    in_backbone_group = any(p is embed for p in policy.get_optim_params()[0]["params"])
    assert in_backbone_group is trains and policy.get_optim_params()[0]["lr"] == 1e-5
    policy.train()
    loss, _ = policy.forward(pre(make_batch()))
    loss.backward()
    assert (embed.grad is not None and bool(embed.grad.abs().sum() > 0)) is trains
