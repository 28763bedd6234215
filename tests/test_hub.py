"""Hub round trip offline: stock lerobot-train pushes; only the network calls are replaced."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from factories import grant_hub_access, make_batch
from test_pretraining import write_llava
import huggingface_hub
from huggingface_hub import HfApi
from huggingface_hub.errors import EntryNotFoundError
from huggingface_hub.utils import filter_repo_objects

from lerobot_vlact import VLActPolicy


class CapturedHub:
    """Stands in for the Hub: create_repo answers, upload_folder copies what would be uploaded."""

    def __init__(self, root: Path):
        self.root = root

    def create_repo(self, api, repo_id, **kwargs):
        return SimpleNamespace(repo_id=repo_id)

    def upload_folder(self, api, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kwargs):
        folder = Path(folder_path)
        files = [p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()]
        for name in filter_repo_objects(files, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns):
            (self.root / repo_id / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(folder / name, self.root / repo_id / name)
        return SimpleNamespace(repo_url=SimpleNamespace(url=f"https://hub.invalid/{repo_id}"), oid="0")

    def hf_hub_download(self, repo_id, filename, revision=None, **kwargs):
        """A download: the uploaded file's local path, or the Hub's error for a file the repo lacks."""
        path = self.root / repo_id / filename
        if not path.is_file():
            raise EntryNotFoundError(f"{repo_id}/{filename}: no such file")
        return str(path)


def train_in_process(args: list[str], monkeypatch) -> None:
    from lerobot.scripts.lerobot_train import train

    monkeypatch.setattr(sys, "argv", ["lerobot-train", *args])
    train()


@pytest.mark.subprocess
@pytest.mark.libero
def test_push_to_hub_round_trip(tiny_vlm, libero_demo, tmp_path, monkeypatch):
    from lerobot.policies.factory import make_pre_post_processors

    hub = CapturedHub(tmp_path / "hub")
    grant_hub_access(monkeypatch)
    monkeypatch.setattr(HfApi, "create_repo", lambda api, repo_id, **kw: hub.create_repo(api, repo_id, **kw))
    monkeypatch.setattr(HfApi, "upload_folder", lambda api, **kw: hub.upload_folder(api, **kw))
    out = tmp_path / "run"
    train_in_process([
        "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}", "--policy.dtype=float32",
        "--policy.device=cpu", "--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.oft_hidden_dim=64",
        "--policy.image_size=[64,64]", "--policy.heads=[oft,pi]", "--policy.pi_width=32", "--policy.pi_depth=2",
        "--policy.pi_heads=4", "--policy.pi_mlp_dim=64", "--policy.pi_kv_heads=2", "--policy.inference_head=pi",
        "--policy.push_to_hub=true", "--policy.repo_id=someone/vlact-libero-tiny",
        f"--policy.caption_data={write_llava(tmp_path)}", "--policy.caption_batch_size=2", "--policy.caption_num_workers=0",
        "--dataset.repo_id=local/libero_demo", f"--dataset.root={libero_demo}", f"--output_dir={out}",
        "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2", "--wandb.enable=false",
    ], monkeypatch)
    pushed = tmp_path / "hub" / "someone" / "vlact-libero-tiny"
    names = sorted(p.relative_to(pushed).as_posix() for p in pushed.rglob("*") if p.is_file())
    assert {"config.json", "model.safetensors", "README.md", "train_config.json",
            "policy_preprocessor.json", "policy_postprocessor.json", "backbone_files/tokenizer.json",
            "backbone_files/tokenizer_config.json", "backbone_files/preprocessor_config.json"} <= set(names)
    assert all(n.endswith((".safetensors", ".json", ".yaml", ".md")) for n in names)
    # Nothing local is uploaded: no path of this machine in any text file, the caption stream's position included.
    assert "caption_stream.json" in names
    for name in names:
        if not name.endswith(".safetensors"):
            text = (pushed / name).read_text()
            for local in (str(tmp_path), str(tiny_vlm), str(libero_demo), str(Path.cwd())):
                assert local not in text, (name, local)
    train_config = json.loads((pushed / "train_config.json").read_text())
    assert train_config["dataset"]["root"] == "<local>/libero_demo" and train_config["output_dir"] == "<local>/run"
    assert json.loads((pushed / "config.json").read_text())["trained_with"]["caption_data"] == "<local>/captions.json"
    assert json.loads((pushed / "caption_stream.json").read_text())["source"] == "captions.json"
    # The run's own configs keep their paths: the local checkpoint resumes from them.
    local_train_config = out / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    assert json.loads(local_train_config.read_text())["dataset"]["root"] == str(libero_demo)

    card = (pushed / "README.md").read_text()
    for fact in (f"`<local>/{Path(tiny_vlm).name}`", "heads: oft, pi; acting head: `pi`", "continued pre-training backbone",
                 "steps 2, batch size 2", "local/libero_demo"):
        assert fact in card, fact

    local = out / "checkpoints" / "last" / "pretrained_model"
    noise = torch.randn(1, 4, 7, generator=torch.Generator().manual_seed(0))
    actions = []
    for source in (local, pushed):
        policy = VLActPolicy.from_pretrained(source)
        pre, post = make_pre_post_processors(policy.config, pretrained_path=str(source))
        batch = pre(make_batch(batch_size=1, with_action=False))
        actions.append(post(policy.predict_action_chunk(batch, noise=noise)[:, 0]))
    assert torch.equal(actions[0], actions[1])

    # Restored by repo id, everything comes down with the checkpoint: the backbone folder is never read.
    config = json.loads((pushed / "config.json").read_text())
    (pushed / "config.json").write_text(json.dumps({**config, "vlm_name_or_path": str(tmp_path / "deleted")}))
    for module in ("lerobot.configs.policies", "lerobot.policies.pretrained"):
        monkeypatch.setattr(f"{module}.hf_hub_download", hub.hf_hub_download)
    monkeypatch.setattr(huggingface_hub, "hf_hub_download", hub.hf_hub_download)
    policy = VLActPolicy.from_pretrained("someone/vlact-libero-tiny")
    assert str(policy.config.pretrained_path) == "someone/vlact-libero-tiny"
    assert torch.equal(post(policy.predict_action_chunk(batch, noise=noise)[:, 0]), actions[0])


@pytest.mark.subprocess
@pytest.mark.libero
def test_push_without_repo_id_is_refused(tiny_vlm, libero_demo, tmp_path, monkeypatch):
    with pytest.raises(ValueError, match=r"repo_id"):
        train_in_process([
            "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}", "--policy.device=cpu",
            "--policy.push_to_hub=true", "--dataset.repo_id=local/libero_demo", f"--dataset.root={libero_demo}",
            f"--output_dir={tmp_path / 'run'}", "--steps=1",
        ], monkeypatch)
