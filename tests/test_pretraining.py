"""Representation-preserving pre-training: frozen shallow layers, learning-rate groups, caption co-training."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import adamw, make_batch, make_config, make_policy
from PIL import Image

from lerobot_vlact import VLActPolicy
from lerobot_vlact.data.captions.sources import open_caption_source
from lerobot_vlact.data.captions.stream import CaptionDataset, ShardedShuffle


def build(tiny_vlm, seed=0, **overrides):
    policy, pre, _ = make_policy(tiny_vlm, seed, **overrides)
    return policy, pre


def write_llava(folder, n=4, with_images=True) -> str:
    rows = []
    captions = ["a red bowl on a wooden table", "a robot arm opens the drawer",
                "the black bowl is next to the plate", "a stove with a pot on top"]
    for i in range(n):
        row = {"conversations": [{"from": "human", "value": "<image>\nDescribe the image."},
                                 {"from": "gpt", "value": captions[i % len(captions)]}]}
        if with_images:
            pixels = np.random.default_rng(i).integers(0, 255, (40, 56, 3), dtype=np.uint8)
            Image.fromarray(pixels).save(folder / f"img{i}.png")
            row["image"] = f"img{i}.png"
        else:
            row["conversations"][0]["value"] = "Describe a kitchen."
        rows.append(row)
    path = folder / "captions.json"
    path.write_text(json.dumps(rows))
    return str(path)


def train_steps(policy, batch, steps, lr=1e-3):
    optimizer = adamw(policy, lr)
    history = []
    policy.train()
    for _ in range(steps):
        loss, info = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        history.append(info)
    return history


# ---- shallow-layer protection ---------------------------------------------------------------
def test_frozen_parameters_stay_bit_identical_and_trainable_ones_change(tiny_vlm):
    policy, pre = build(tiny_vlm, freeze_vision_encoder=True, freeze_llm_layers=0.5, freeze_embeddings=True)
    before = {k: v.clone() for k, v in policy.named_parameters()}
    train_steps(policy, pre(make_batch()), 3)
    language = policy.backbone.vlm.model.language_model
    frozen_prefixes = ("backbone.vlm.model.visual.", "backbone.vlm.model.language_model.embed_tokens.",
                       "backbone.vlm.model.language_model.layers.0.")
    n_frozen = 0
    for name, param in policy.named_parameters():
        if name.startswith(frozen_prefixes):
            n_frozen += 1
            assert not param.requires_grad and torch.equal(param, before[name]), name
        else:
            assert param.requires_grad and not torch.equal(param, before[name]), name
    assert n_frozen > 0 and len(language.layers) == 2


def test_frozen_modules_stay_in_eval_mode_and_out_of_the_optimizer(tiny_vlm):
    policy, _ = build(tiny_vlm, freeze_vision_encoder=True, freeze_llm_layers=1)
    policy.train()
    assert not policy.backbone.vlm.model.visual.training
    assert not policy.backbone.vlm.model.language_model.layers[0].training
    assert policy.backbone.vlm.model.language_model.layers[1].training
    groups = policy.get_optim_params()
    assert [g["lr"] for g in groups] == [1e-5, 1e-4]
    in_optimizer = {id(p) for g in groups for p in g["params"]}
    assert all(id(p) not in in_optimizer for p in policy.parameters() if not p.requires_grad)
    assert all(id(p) in in_optimizer for p in policy.parameters() if p.requires_grad)


def test_frozen_bottom_keeps_no_activations_for_backward(tiny_vlm):
    policy, pre = build(tiny_vlm, freeze_vision_encoder=True, freeze_llm_layers=1, freeze_embeddings=True)
    layers = policy.backbone.vlm.model.language_model.layers
    outputs = {}
    for index in (0, 1):
        layers[index].register_forward_hook(
            lambda module, args, out, index=index: outputs.__setitem__(index, out[0] if isinstance(out, tuple) else out)
        )
    policy.train()
    policy.forward(pre(make_batch()))
    assert outputs[0].grad_fn is None and not outputs[0].requires_grad  # no graph below the first trainable layer
    assert outputs[1].requires_grad


def test_training_the_embeddings_keeps_the_graph_through_frozen_layers(tiny_vlm):
    policy, pre = build(tiny_vlm, freeze_vision_encoder=True, freeze_llm_layers=1, freeze_embeddings=False)
    embed = policy.backbone.vlm.model.language_model.embed_tokens
    assert embed.weight.requires_grad
    loss, _ = policy.forward(pre(make_batch()))
    loss.backward()
    assert embed.weight.grad is not None and embed.weight.grad.abs().sum() > 0


def test_oft_queries_train_while_the_embedding_table_stays_frozen(tiny_vlm):
    policy, pre = build(tiny_vlm, freeze_vision_encoder=True, freeze_llm_layers=1, freeze_embeddings=True)
    table = policy.backbone.vlm.get_input_embeddings().weight.clone()
    queries = policy.heads["oft"].query_embeddings.detach().clone()
    assert not policy.backbone.vlm.get_input_embeddings().weight.requires_grad
    train_steps(policy, pre(make_batch()), 3)
    assert torch.equal(policy.backbone.vlm.get_input_embeddings().weight, table)
    trained = policy.heads["oft"].query_embeddings.detach()
    assert not torch.allclose(trained, queries)
    assert torch.cdist(trained, trained).add(torch.eye(len(trained)) * 1e3).min() > 1e-3  # K distinct queries


def test_queries_reach_the_query_positions_also_under_gradient_checkpointing(tiny_vlm):
    results = []
    for checkpointing in (False, True):
        policy, pre = build(tiny_vlm, seed=3, freeze_llm_layers=1, gradient_checkpointing=checkpointing)
        policy.train()
        batch = pre(make_batch())
        torch.manual_seed(0)
        loss, _ = policy.forward(batch)
        loss.backward()
        results.append((loss.detach(), policy.heads["oft"].query_embeddings.grad.clone()))
        z_before = policy._encode(batch)[0][:, -4:].detach()
        with torch.no_grad():
            policy.heads["oft"].query_embeddings.add_(1.0)
        assert not torch.allclose(policy._encode(batch)[0][:, -4:], z_before)  # z at the queries follows them
    torch.testing.assert_close(results[0][0], results[1][0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(results[0][1], results[1][1], rtol=1e-4, atol=1e-6)
    assert results[0][1].abs().sum() > 0


def test_freeze_llm_layers_errors(tiny_vlm):
    with pytest.raises(ValueError, match=r"--policy.freeze_llm_layers: expected at most the model's 2 layers, found 3"):
        VLActPolicy(make_config(tiny_vlm, freeze_llm_layers=3))
    with pytest.raises(ValueError, match=r"--policy.freeze_llm_layers: expected a fraction in \[0, 1\) or a whole layer count, found 1.5"):
        VLActPolicy(make_config(tiny_vlm, freeze_llm_layers=1.5))


# ---- caption co-training ---------------------------------------------------------------------
@pytest.mark.slow
def test_caption_loss_falls_by_half_in_100_steps(tiny_vlm, tmp_path):
    data = write_llava(tmp_path)
    # Vision frozen; the 2-layer tiny LLM stays trainable (with half of it and the tied lm_head
    # frozen, one 64-wide layer has too little capacity to fit the captions).
    policy, pre = build(tiny_vlm, caption_data=data, caption_batch_size=2, caption_num_workers=2,
                        freeze_vision_encoder=True)
    history = train_steps(policy, pre(make_batch()), 100)
    first = sum(h["loss_caption"] for h in history[:5]) / 5
    last = sum(h["loss_caption"] for h in history[-5:]) / 5
    assert last < 0.5 * first, (first, last)


def test_caption_loss_enters_with_its_weight_and_reaches_the_llm(tiny_vlm, tmp_path):
    data = write_llava(tmp_path)
    batch = None
    grads = {}
    for weight in (0.0, 0.5):
        policy, pre = build(tiny_vlm, seed=7, caption_data=data, caption_loss_weight=weight, caption_num_workers=0)
        batch = pre(make_batch())
        policy.train()
        loss, info = policy.forward(batch)
        if weight == 0:
            assert "loss_caption" not in info and policy._caption_stream is None  # no stream is even built
        else:
            assert loss.item() == pytest.approx(info["loss_oft"] + weight * info["loss_caption"], rel=1e-6)
        loss.backward()
        grads[weight] = policy.backbone.vlm.model.language_model.layers[-1].mlp.down_proj.weight.grad.clone()
    assert not torch.allclose(grads[0.0], grads[0.5])  # the caption cross-entropy trains the LLM


def test_labels_cover_assistant_tokens_only(tiny_vlm, tmp_path):
    policy, _ = build(tiny_vlm)
    path = write_llava(tmp_path, n=1)
    rows = json.loads((tmp_path / "captions.json").read_text())
    rows[0]["conversations"] += [{"from": "human", "value": "And the colour?"}, {"from": "gpt", "value": "red"}]
    (tmp_path / "captions.json").write_text(json.dumps(rows))
    sample = CaptionDataset(open_caption_source(path, None, "unused"), policy.backbone.tokenizer, 4, (64, 64), 512)[0]
    supervised = sample["labels"][sample["labels"] != -100]
    text = policy.backbone.tokenizer.decode(supervised)
    assert text == "a red bowl on a wooden table<|im_end|>red<|im_end|>"
    assert int((sample["input_ids"] == policy.backbone.vlm.config.image_token_id).sum()) == 4
    assert sample["images"].shape == (1, 3, 64, 64)


def test_text_only_and_hf_datasets_sources(tiny_vlm, tmp_path):
    import datasets

    text_only = open_caption_source(write_llava(tmp_path, n=2, with_images=False), None, "unused")
    assert text_only.record(0)["images"] == []
    image = Image.fromarray(np.zeros((32, 32, 3), dtype=np.uint8))
    table = datasets.Dataset.from_dict({"image": [image, image], "caption": ["a cup", "a plate"]},
                                       features=datasets.Features({"image": datasets.Image(), "caption": datasets.Value("string")}))
    table.save_to_disk(str(tmp_path / "hf"))
    table.to_parquet(str(tmp_path / "captions.parquet"))
    policy, _ = build(tiny_vlm)
    for source in (tmp_path / "hf", tmp_path / "captions.parquet"):
        opened = open_caption_source(str(source), None, "Describe the image.")
        assert [opened.record(i)["turns"][1][1] for i in range(len(opened))] == ["a cup", "a plate"]
        assert opened.record(0)["turns"][0] == ("user", "Describe the image.")
        sample = CaptionDataset(opened, policy.backbone.tokenizer, 4, (64, 64), 512)[1]
        assert sample["images"].shape == (1, 3, 64, 64)


def test_ranks_draw_disjoint_caption_shards():
    shards = [ShardedShuffle(10, seed=3, rank=r, world_size=2).epoch_order(0).tolist() for r in (0, 1)]
    assert not set(shards[0]) & set(shards[1]) and sorted(shards[0] + shards[1]) == list(range(10))
    assert ShardedShuffle(10, seed=3, rank=0, world_size=2).epoch_order(1).tolist() != shards[0]  # a new order each epoch


def test_caption_input_errors(tiny_vlm, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"--policy.caption_data: .*missing.json does not exist"):
        open_caption_source(str(tmp_path / "missing.json"), None, "")
    (tmp_path / "data.csv").write_text("a,b")
    with pytest.raises(ValueError, match=r"data.csv: unknown format; expected LLaVA-style"):
        open_caption_source(str(tmp_path / "data.csv"), None, "")
    path = write_llava(tmp_path, n=2)
    (tmp_path / "img1.png").unlink()
    policy, _ = build(tiny_vlm)
    dataset = CaptionDataset(open_caption_source(path, None, ""), policy.backbone.tokenizer, 4, (64, 64), 512)
    assert dataset[0]["images"].shape == (1, 3, 64, 64)  # missing images are found when drawn
    with pytest.raises(FileNotFoundError, match=r"captions.json sample 1 \(byte \d+\): image .*img1.png does not exist"):
        dataset[1]
    rows = json.loads((tmp_path / "captions.json").read_text())
    rows[1] = {"image": "img0.png", "conversations": [{"from": "human", "value": "<image>\nHi"}]}
    (tmp_path / "captions.json").write_text(json.dumps(rows))
    with pytest.raises(ValueError, match=r"captions.json sample 1 \(byte \d+\): expected at least one non-empty assistant turn"):
        open_caption_source(path, None, "").record(1)
