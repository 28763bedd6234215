"""The commands the probes run and the scratch folders they write under (tests/probes/reliability_probes.py)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from probe_fixtures import SMALL_POLICY, TRAIN_LOOP, Fixtures, cli, write_yaml

ARM_KINDS = "[eef, eef, eef, eef, eef, eef, gripper]"
EVAL_LIBERO = ["--env.type=libero", "--env.task=libero_object", "--env.task_ids=[0]", "--env.observation_height=64",
               "--env.observation_width=64", "--env.episode_length=8", "--eval.n_episodes=1", "--eval.batch_size=1"]


@dataclass
class Scratch:
    """Folders under the fixtures' scratch: runs/ (every command's output), inputs/ (broken copies and files the
    probes write), elsewhere/ (another working directory)."""

    fx: Fixtures
    runs: Path = field(init=False)
    inputs: Path = field(init=False)
    elsewhere: Path = field(init=False)

    def __post_init__(self) -> None:
        self.runs, self.inputs, self.elsewhere = (self.fx.scratch / n for n in ("runs", "inputs", "elsewhere"))
        for folder in (self.runs, self.inputs, self.elsewhere):
            folder.mkdir(exist_ok=True)

    def out(self, name: str) -> Path:
        return self.runs / name

    def mixture(self, name: str, change, libero: Path | None = None) -> tuple[Path, Path]:
        """A mixture file for root runs/<name>, changed by `change(spec)`; (file, root)."""
        root = self.runs / name
        data = self.fx.mixture_spec(root, libero)
        change(data)
        return write_yaml(self.inputs / f"{name}.yaml", data), root

    @staticmethod
    def partial(root: Path) -> Path:
        """Where vlact-build-mixture stages a build of `root` (hidden beside it)."""
        return root.parent / f".{root.name}.vlact-partial"


def drop_mixture_table(root: Path) -> None:
    """A mixture as an older build's edited copy: no meta/vlact_mixture.json, no table in meta/info.json."""
    (root / "meta" / "vlact_mixture.json").unlink()
    info = json.loads((root / "meta" / "info.json").read_text())
    del info["features"]["observation.vlact_embodiment"]["vlact_embodiments"]
    (root / "meta" / "info.json").write_text(json.dumps(info))


def train(fx: Fixtures, data: Path, out: Path, *extra: str, vlm: Path | None = None) -> list[str]:
    """lerobot-train from scratch on `data`, small sizes, one step; `extra` flags win (given last)."""
    return [cli("lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={vlm or fx.tiny}", *SMALL_POLICY,
            *dataset(data), f"--output_dir={out}", *TRAIN_LOOP, *extra]


def finetune(fx: Fixtures, data: Path, out: Path, *extra: str) -> list[str]:
    """lerobot-train --policy.path from the fixtures' checkpoint on `data`."""
    return [cli("lerobot-train"), f"--policy.path={fx.checkpoint}", "--policy.device=cpu", "--policy.push_to_hub=false",
            *dataset(data), f"--output_dir={out}", *TRAIN_LOOP, *extra]


def plot(fx: Fixtures, policy: Path, png: Path) -> list[str]:
    """vlact-plot-actions of `policy` on the LIBERO-shaped dataset's episode 1."""
    return [cli("vlact-plot-actions"), f"--policy.path={policy}", "--dataset.repo_id=local/libero",
            f"--dataset.root={fx.libero}", "--episode=1", f"--output={png}"]


def dataset(data: Path) -> list[str]:
    return [f"--dataset.repo_id=local/{data.name}", f"--dataset.root={data}"]


def checkpoints(out: Path) -> Path:
    return out / "checkpoints"
