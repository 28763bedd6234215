"""The cells of a head-transfer study: each one stock command, in an order that respects what it reads.

- `tokenizer-pretrain` / `tokenizer-finetune`: `vlact-fit-fast-tokenizer` on a dataset that a FAST
  head trains on (the mixture's layout actions as they are; a robot's normalised with MEAN_STD, the
  fine-tuning default), once each;
- `pretrain-<heads>`: `lerobot-train --policy.type=vlact` on the pre-training data, once per
  non-empty head set, whatever number of fine-tuning cells read it;
- `finetune-<heads>-<head>`: `lerobot-train` on the downstream data with one fresh head, from that
  pre-training run's checkpoint (`--policy.path`, `--policy.reset_heads=true`) or, for the
  from-scratch row, from the backbone; `--dataset.eval_split` and `--eval_steps` at its last step
  log the held-out action error; the study's `rename_map` maps the downstream cameras onto a
  pre-trained policy's (never for the from-scratch row, which LeRobot refuses);
- `eval-<heads>-<head>`: `lerobot-eval` of that checkpoint, when the study names an environment.

A cell's folder is `output_dir/cells/<name>`; its commands write there only.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from lerobot_vlact.data.mixture.format import EMBODIMENT_COLUMN

from .spec import Study, flag_value

BIN = Path(sys.executable).parent
CHECKPOINT = Path("train") / "checkpoints" / "last" / "pretrained_model"
DEFAULT_CHUNK = 50  # VLActConfig.chunk_size


@dataclass(frozen=True)
class Cell:
    name: str
    kind: str  # tokenizer | pretrain | finetune | eval
    command: tuple[str, ...]
    after: tuple[str, ...] = ()  # the cells whose outputs it reads
    row: tuple[str, ...] | None = None  # finetune / eval: the pre-training head set ...
    head: str | None = None  # ... and the fine-tuning head of its matrix entry


def row_name(heads: tuple[str, ...]) -> str:
    return "+".join(heads) if heads else "scratch"


def folder(study: Study, name: str) -> Path:
    return study.output_dir / "cells" / name


def _is_mixture(root: str | None) -> bool:
    if root is None:
        return False
    features = json.loads((Path(root) / "meta" / "info.json").read_text()).get("features", {})
    return EMBODIMENT_COLUMN in features


def _tokenizer_cell(study: Study, stage: str, dataset, flags) -> Cell:
    chunk = flag_value(flags, "--policy.chunk_size") or str(DEFAULT_CHUNK)
    normalization = "IDENTITY" if _is_mixture(dataset.root) else "MEAN_STD"
    out = folder(study, f"tokenizer-{stage}") / "fast_tokenizer"
    command = (str(BIN / "vlact-fit-fast-tokenizer"), str(out), f"--dataset.repo_id={dataset.repo_id}",
               *([f"--dataset.root={dataset.root}"] if dataset.root else []), f"--chunk-size={chunk}",
               f"--normalization={normalization}", *study.tokenizer_flags)
    return Cell(f"tokenizer-{stage}", "tokenizer", command)


def _train(study: Study, name: str, start: list[str], dataset, flags, extra: list[str]) -> tuple[str, ...]:
    return (str(BIN / "lerobot-train"), *start, *dataset.flags(), f"--output_dir={folder(study, name) / 'train'}",
            "--policy.push_to_hub=false", "--wandb.enable=false", *extra, *flags)


def plan(study: Study) -> list[Cell]:
    """Every cell of the study, each after the cells it reads."""
    cells: list[Cell] = []
    tokenizers = {}
    if any("fast" in heads for heads in study.head_sets):
        cells.append(_tokenizer_cell(study, "pretrain", study.pretrain_dataset, study.pretrain_flags))
        tokenizers["pretrain"] = cells[-1]
    if "fast" in study.finetune_heads:
        cells.append(_tokenizer_cell(study, "finetune", study.finetune_dataset, study.finetune_flags))
        tokenizers["finetune"] = cells[-1]
    scratch = [f"--policy.type=vlact", f"--policy.vlm_name_or_path={study.backbone}"]
    for heads in study.head_sets:
        if not heads:
            continue
        name = f"pretrain-{row_name(heads)}"
        fast = ["--policy.fast_tokenizer_path=" + tokenizers["pretrain"].command[1]] if "fast" in heads else []
        command = _train(study, name, [*scratch, f"--policy.heads=[{','.join(heads)}]"], study.pretrain_dataset,
                         study.pretrain_flags, fast)
        cells.append(Cell(name, "pretrain", command, ("tokenizer-pretrain",) if fast else ()))
    for heads in study.head_sets:
        for head in study.finetune_heads:
            name = f"finetune-{row_name(heads)}-{head}"
            rename = [f"--rename_map={json.dumps(study.rename_map)}"] if heads and study.rename_map else []
            if heads:
                start = [f"--policy.path={folder(study, 'pretrain-' + row_name(heads)) / CHECKPOINT}",
                         f'--policy.heads=["{head}"]', "--policy.reset_heads=true", *rename]
                after = [f"pretrain-{row_name(heads)}"]
            else:
                start, after = [*scratch, f"--policy.heads=[{head}]"], []
            fast = ["--policy.fast_tokenizer_path=" + tokenizers["finetune"].command[1]] if head == "fast" else []
            held_out = [f"--dataset.eval_split={study.eval_split}", f"--eval_steps={study.finetune_steps}"]
            command = _train(study, name, start, study.finetune_dataset, study.finetune_flags, [*held_out, *fast])
            cells.append(Cell(name, "finetune", command, tuple(after + (["tokenizer-finetune"] if fast else [])),
                              heads, head))
            if study.eval_flags is not None:
                eval_name = f"eval-{row_name(heads)}-{head}"
                command = (str(BIN / "lerobot-eval"), f"--policy.path={folder(study, name) / CHECKPOINT}", *rename,
                           f"--output_dir={folder(study, eval_name) / 'eval'}", *study.eval_flags)
                cells.append(Cell(eval_name, "eval", command, (name,), heads, head))
    return cells
