"""A tool's output folder is written whole or not at all, and never over something a user has.

`new_output_folder(out_dir, overwrite)` refuses an existing folder that holds anything (or a file
at that path) unless `overwrite`, before any work. It yields an empty staging folder beside
`out_dir`; only when the block completes is the staging folder moved to `out_dir`, the old one
(with `overwrite`) moved aside first and deleted last. So `out_dir` never holds a mixture of two
results or a half-written one; a failed or interrupted run leaves the old folder as it was.
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def check_output_folder(out_dir: Path, overwrite: bool) -> None:
    """Raise FileExistsError, naming the folder and the flag, if writing `out_dir` would replace anything."""
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"{out_dir}: expected a new or empty folder, found a file")
    held = sorted(p.name for p in out_dir.iterdir()) if out_dir.is_dir() else []
    if held and not overwrite:
        shown = ", ".join(held[:5]) + (f", ... ({len(held)} entries)" if len(held) > 5 else "")
        raise FileExistsError(
            f"{out_dir}: expected a new or empty folder, found one holding {shown}; "
            "pass --overwrite to replace it"
        )


@contextmanager
def new_output_folder(out_dir: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Yields the staging folder to write into; on success it becomes `out_dir` (see the module)."""
    out_dir = Path(out_dir)
    check_output_folder(out_dir, overwrite)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    staging = out_dir.parent / f".{out_dir.name}.partial-{tag}"
    staging.mkdir(parents=True)
    try:
        yield staging
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    old = out_dir.parent / f".{out_dir.name}.old-{tag}"
    if out_dir.exists():
        out_dir.rename(old)
    staging.rename(out_dir)
    shutil.rmtree(old, ignore_errors=True)
