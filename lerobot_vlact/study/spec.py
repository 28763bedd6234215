"""The study file of `vlact-head-transfer`, read and checked before any cell runs.

    output_dir: runs/head_transfer          # results and one folder per cell; a rerun resumes it
    backbone: Qwen/Qwen3-VL-4B-Instruct     # --policy.vlm_name_or_path of every run that starts from it
    pretrain:
      dataset: {repo_id: local/mixture, root: data/mixture}
      head_sets: [[], [fast], [oft], [oft, gr00t], [oft, pi, gr00t]]   # [] = no pre-training: the from-scratch row
      flags: [--steps=300, --batch_size=4]  # more lerobot-train flags, as on its command line
    finetune:
      dataset: {repo_id: local/libero_demo, root: data/libero_demo}
      heads: [oft, pi, gr00t, fast]
      eval_split: 0.1                       # held-out episodes for the action error (LeRobot's --dataset.eval_split)
      flags: [--steps=600, --batch_size=8]  # --steps is required: the held-out error is measured at the last step
    eval: [--env.type=libero, --env.task=libero_object, --env.task_ids=[0], --eval.n_episodes=10]  # or omit: held-out error only
    rename_map: {observation.images.image: observation.images.cam0}  # the downstream cameras onto the pre-trained
                                            # policy's: --rename_map of the pre-trained rows' fine-tuning and evaluation
                                            # (LeRobot refuses it for a policy trained from scratch)
    fast_tokenizer: [--vocab-size=1024]     # flags of vlact-fit-fast-tokenizer, fitted once per dataset a FAST head trains on
    slurm: {partition: gpu, timeout_min: 600, gpus_per_node: 1}   # submitit parameters of --launcher slurm

Every error names the field, what was expected and what was found.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from lerobot_vlact.policies.vlact.heads.registry import HEAD_NAMES

# The simulator package each LeRobot environment imports (lerobot.envs), where LeRobot names one.
SIMULATORS = {"libero": "libero", "libero_plus": "libero", "aloha": "gym_aloha", "pusht": "gym_pusht",
              "metaworld": "metaworld"}


class StudyError(ValueError):
    """A study file that cannot run: raised before any training."""


@dataclass(frozen=True)
class Dataset:
    repo_id: str
    root: str | None = None

    def flags(self) -> list[str]:
        return [f"--dataset.repo_id={self.repo_id}", *([f"--dataset.root={self.root}"] if self.root else [])]


@dataclass(frozen=True)
class Study:
    path: Path
    output_dir: Path
    backbone: str
    pretrain_dataset: Dataset
    head_sets: tuple[tuple[str, ...], ...]
    pretrain_flags: tuple[str, ...]
    finetune_dataset: Dataset
    finetune_heads: tuple[str, ...]
    eval_split: float
    finetune_flags: tuple[str, ...]
    eval_flags: tuple[str, ...] | None
    tokenizer_flags: tuple[str, ...] = ()
    slurm: dict = field(default_factory=dict)
    rename_map: dict = field(default_factory=dict)

    @property
    def finetune_steps(self) -> int:
        return int(flag_value(self.finetune_flags, "--steps"))


def flag_value(flags, name: str) -> str | None:
    """The value of `--name=value` among `flags` (the last one wins, as draccus reads them), or None."""
    values = [f.split("=", 1)[1] for f in flags if f.startswith(name + "=")]
    return values[-1] if values else None


def _require(data: dict, key: str, kind: type, where: str):
    if key not in data:
        raise StudyError(f"{where}{key}: expected a {kind.__name__}, found no such field")
    if not isinstance(data[key], kind):
        raise StudyError(f"{where}{key}: expected a {kind.__name__}, found {data[key]!r}")
    return data[key]


def _flags(data: dict, key: str, where: str) -> tuple[str, ...]:
    flags = data.get(key) or []
    if not isinstance(flags, list) or not all(isinstance(f, str) and f.startswith("--") for f in flags):
        raise StudyError(f"{where}{key}: expected a list of --flag=value strings, found {flags!r}")
    return tuple(flags)


def _heads(names, where: str) -> tuple[str, ...]:
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise StudyError(f"{where}: expected a list of head names, found {names!r}")
    unknown = [n for n in names if n not in HEAD_NAMES]
    if unknown:
        raise StudyError(f"{where}: unknown head {unknown[0]!r}; expected names among {list(HEAD_NAMES)}")
    return tuple(names)


def _dataset(data: dict, where: str) -> Dataset:
    entry = _require(data, "dataset", dict, where)
    repo_id = _require(entry, "repo_id", str, f"{where}dataset.")
    root = entry.get("root")
    if root is not None:
        if not (Path(root) / "meta" / "info.json").is_file():
            raise StudyError(f"{where}dataset.root: expected a LeRobot dataset folder (meta/info.json), found none at "
                             f"{root}")
        return Dataset(repo_id, str(Path(root).resolve()))
    home = Path(os.environ.get("HF_LEROBOT_HOME", Path.home() / ".cache/huggingface/lerobot"))
    if os.environ.get("HF_HUB_OFFLINE") == "1" and not (home / repo_id / "meta" / "info.json").is_file():
        raise StudyError(f"{where}dataset.repo_id: expected {repo_id!r} under {home} (HF_HUB_OFFLINE=1: nothing is "
                         "downloaded), found none; give its dataset.root")
    return Dataset(repo_id)


def _eval_flags(data: dict) -> tuple[str, ...] | None:
    if data.get("eval") is None:
        return None
    flags = _flags(data, "eval", "")
    env = flag_value(flags, "--env.type")
    from lerobot.envs.configs import EnvConfig

    known = sorted(EnvConfig.get_known_choices())
    if env not in known:
        raise StudyError(f"eval: expected --env.type=<one of {known}>, found {env!r}")
    module = SIMULATORS.get(env)
    if module and importlib.util.find_spec(module) is None:
        raise StudyError(f"eval: --env.type={env} needs the simulator package {module!r}, which is not installed "
                         f"(install lerobot[{env}]; for libero and aloha, this plugin's [{env}] extra)")
    return flags


def load_study(path: str | Path) -> Study:
    """Read and check a study file (see the module)."""
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"study file: expected a YAML file, found none at {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise StudyError(f"study file {path}: expected YAML, found a syntax error ({' '.join(str(error).split())}); "
                         "a flag that holds brackets or commas, such as '--policy.image_size=[128,128]', needs quotes "
                         "in a [...] list, or write the list one '- ' item a line") from error
    if not isinstance(data, dict):
        raise StudyError(f"study file {path}: expected a mapping of fields, found {type(data).__name__}")
    pretrain = _require(data, "pretrain", dict, "")
    finetune = _require(data, "finetune", dict, "")
    head_sets = _require(pretrain, "head_sets", list, "pretrain.")
    if not head_sets:
        raise StudyError("pretrain.head_sets: expected at least one head set ([] is the from-scratch row), found none")
    sets = tuple(_heads(s, f"pretrain.head_sets[{i}]") for i, s in enumerate(head_sets))
    heads = _heads(_require(finetune, "heads", list, "finetune."), "finetune.heads")
    if not heads:
        raise StudyError("finetune.heads: expected at least one head, found none")
    finetune_flags = _flags(finetune, "flags", "finetune.")
    steps = flag_value(finetune_flags, "--steps")
    if steps is None or not steps.isdigit() or int(steps) < 1:
        raise StudyError(f"finetune.flags: expected --steps=N (N >= 1: the held-out error is measured at the last "
                         f"step), found {steps!r}")
    split = finetune.get("eval_split", 0.1)
    if not isinstance(split, (int, float)) or not 0 < split < 1:
        raise StudyError(f"finetune.eval_split: expected a share of the episodes in (0, 1), found {split!r}")
    slurm = data.get("slurm") or {}
    if not isinstance(slurm, dict):
        raise StudyError(f"slurm: expected a mapping of submitit parameters, found {slurm!r}")
    rename_map = data.get("rename_map") or {}
    if not isinstance(rename_map, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in rename_map.items()):
        raise StudyError(f"rename_map: expected a mapping of camera keys to camera keys, found {rename_map!r}")
    return Study(
        path=path.resolve(), output_dir=Path(_require(data, "output_dir", str, "")).resolve(),
        backbone=data.get("backbone", "Qwen/Qwen3-VL-4B-Instruct"), pretrain_dataset=_dataset(pretrain, "pretrain."),
        head_sets=sets, pretrain_flags=_flags(pretrain, "flags", "pretrain."),
        finetune_dataset=_dataset(finetune, "finetune."), finetune_heads=heads, eval_split=float(split),
        finetune_flags=finetune_flags, eval_flags=_eval_flags(data),
        tokenizer_flags=_flags(data, "fast_tokenizer", ""), slurm=slurm, rename_map=rename_map,
    )
