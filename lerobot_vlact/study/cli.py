"""`vlact-head-transfer STUDY.yaml [--launcher local|slurm] [--dry-run] [--train-flags=...] [--eval-flags=...]`:
the paper's head-transfer study (pre-training head sets x fine-tuning heads) as stock LeRobot
commands, resumable.

The study file is checked whole before anything runs (see `spec.py`). `--train-flags` /
`--eval-flags` are appended to every lerobot-train / lerobot-eval cell after the file's own (later
flags win: a smaller scale for a trial run). The file and those flags are kept in
`output_dir/study_run.json`; a rerun with other ones is refused (use a new `output_dir`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys

from .cells import plan
from .results import write_results
from .run import is_done, run_local
from .spec import StudyError, load_study

RUN_RECORD = "study_run.json"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", help="the study file (YAML)")
    parser.add_argument("--launcher", choices=["local", "slurm"], default="local",
                        help="local: the cells one after another here; slurm: one job per cell through submitit")
    parser.add_argument("--dry-run", action="store_true", help="print every cell's command and whether it is done")
    parser.add_argument("--train-flags", default="", help="flags appended to every lerobot-train cell (one string)")
    parser.add_argument("--eval-flags", default="", help="flags appended to every lerobot-eval cell (one string)")
    args = parser.parse_args(argv)
    try:
        study = load_study(args.study)
    except StudyError as error:
        sys.exit(f"vlact-head-transfer: {error}")
    train, evaluate = shlex.split(args.train_flags), shlex.split(args.eval_flags)
    study = dataclasses.replace(study, pretrain_flags=(*study.pretrain_flags, *train),
                                finetune_flags=(*study.finetune_flags, *train),
                                eval_flags=None if study.eval_flags is None else (*study.eval_flags, *evaluate))
    cells = plan(study)
    record = study.output_dir / RUN_RECORD
    run = {"study": study.path.read_text(), "train_flags": train, "eval_flags": evaluate}
    if record.is_file() and json.loads(record.read_text()) != run:
        sys.exit(f"vlact-head-transfer: output_dir: {study.output_dir} holds a study run from another study file or "
                 f"other --train-flags / --eval-flags ({record}); resume with those, or choose a new output_dir")
    if args.dry_run:
        for cell in cells:
            print(f"# {cell.name}{' (done)' if is_done(study, cell) else ''}\n{shlex.join(cell.command)}")
        return
    study.output_dir.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps(run, indent=1) + "\n")
    if args.launcher == "slurm":
        from .slurm import submit

        submit(study, cells)
        return
    run_local(study, cells)
    write_results(study, cells)
    print((study.output_dir / "results.md").read_text())
