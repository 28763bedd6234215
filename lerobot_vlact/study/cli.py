"""`vlact-head-transfer STUDY.yaml [--launcher local|slurm] [--dry-run]`: the paper's head-transfer
study (pre-training head sets x fine-tuning heads) as stock LeRobot commands, resumable.

The study file is checked whole before anything runs (see `spec.py`); its copy is kept in
`output_dir/study.yaml`, and a rerun with a changed file is refused (use a new `output_dir`).
"""

from __future__ import annotations

import argparse
import shlex
import sys

from .cells import plan
from .results import write_results
from .run import is_done, run_local
from .spec import StudyError, load_study

STUDY_COPY = "study.yaml"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", help="the study file (YAML)")
    parser.add_argument("--launcher", choices=["local", "slurm"], default="local",
                        help="local: the cells one after another here; slurm: one job per cell through submitit")
    parser.add_argument("--dry-run", action="store_true", help="print every cell's command and whether it is done")
    args = parser.parse_args(argv)
    try:
        study = load_study(args.study)
    except StudyError as error:
        sys.exit(f"vlact-head-transfer: {error}")
    cells = plan(study)
    copy = study.output_dir / STUDY_COPY
    text = study.path.read_text()
    if copy.is_file() and copy.read_text() != text:
        sys.exit(f"vlact-head-transfer: output_dir: {study.output_dir} holds a study run from another study file "
                 f"({copy}); resume with that file, or choose a new output_dir")
    if args.dry_run:
        for cell in cells:
            print(f"# {cell.name}{' (done)' if is_done(study, cell) else ''}\n{shlex.join(cell.command)}")
        return
    study.output_dir.mkdir(parents=True, exist_ok=True)
    copy.write_text(text)
    if args.launcher == "slurm":
        from .slurm import submit

        submit(study, cells)
        return
    run_local(study, cells)
    write_results(study, cells)
    print((study.output_dir / "results.md").read_text())
