"""Running cells: each command printed, then run with its output in the cell's `log.txt`; `done.json`
marks a finished cell. A cell folder without it is what an interrupted run left: it is removed and
the cell runs again from nothing, so a rerun resumes exactly where the last one stopped."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import time
from pathlib import Path

from tqdm import tqdm

from .cells import Cell, folder
from .spec import Study

DONE = "done.json"
LOG = "log.txt"


def is_done(study: Study, cell: Cell) -> bool:
    return (folder(study, cell.name) / DONE).is_file()


def run_cell(cell_folder: str, name: str, command: list[str]) -> float:
    """Run one cell's command from a clean folder; seconds taken. A failure raises, naming the log."""
    where = Path(cell_folder)
    if where.exists():
        shutil.rmtree(where)  # an interrupted attempt: start clean
    where.mkdir(parents=True)
    print(f"[vlact-head-transfer] start cell {name}\n$ {shlex.join(command)}", flush=True)
    started = time.time()
    with (where / LOG).open("w") as log:
        code = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT).returncode
    if code:
        raise RuntimeError(f"cell {name}: exit {code} from `{shlex.join(command)}`; see {where / LOG}")
    seconds = time.time() - started
    (where / DONE).write_text(json.dumps({"command": command, "seconds": round(seconds, 1)}, indent=1) + "\n")
    return seconds


def run_local(study: Study, cells: list[Cell]) -> None:
    """The cells not done yet, in order, with a progress bar of cells done and the ETA."""
    todo = [c for c in cells if not is_done(study, c)]
    with tqdm(total=len(cells), initial=len(cells) - len(todo), unit="cell", desc="head-transfer study",
              dynamic_ncols=True) as bar:
        for cell in todo:
            bar.set_postfix_str(cell.name)
            run_cell(str(folder(study, cell.name)), cell.name, list(cell.command))
            bar.update(1)
