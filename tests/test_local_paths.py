"""A Hub push's configs name no path of this machine; Hub ids and the run's own config stay as they are."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from lerobot_vlact.policies.vlact.local_paths import is_local_path, without_local_paths


@dataclasses.dataclass
class Data:
    repo_id: str
    root: Path | None


@dataclasses.dataclass
class Run:
    dataset: Data
    backbone: str
    output_dir: str
    sources: list
    vlm_config: dict


def test_local_paths_are_hidden_in_a_copy(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "outputs" / "run").mkdir(parents=True)
    run = Run(Data("local/libero_demo", tmp_path / "data" / "libero_demo"), "Qwen/Qwen3-VL-4B-Instruct",
              "outputs/run", ["~/captions.json", "oft"], {"_name_or_path": "/models/qwen", "hidden_size": 8})
    public = without_local_paths(run)
    assert public.dataset == Data("local/libero_demo", "<local>/libero_demo")  # absolute, though absent here
    assert public.backbone == "Qwen/Qwen3-VL-4B-Instruct"  # a Hub id
    assert public.output_dir == "<local>/run"  # relative, existing here
    assert public.sources == ["<local>/captions.json", "oft"]
    assert public.vlm_config == {"_name_or_path": "<local>/qwen", "hidden_size": 8}
    assert run.dataset.root == tmp_path / "data" / "libero_demo" and run.output_dir == "outputs/run"
    assert run.vlm_config["_name_or_path"] == "/models/qwen"
    assert without_local_paths(public) == public  # hidden once, stays so


def test_what_is_not_a_local_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert not any(is_local_path(v) for v in ("", "Qwen/Qwen3-VL-4B-Instruct", "observation.images.cam0", "float32"))
    assert all(is_local_path(v) for v in ("/data", "./x", "../x", "~/x"))
