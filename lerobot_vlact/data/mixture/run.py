"""Running a build's shards on datatrove: on this machine with N workers, or as SLURM array jobs.

Two datatrove executors share the build folder: the shards (one task per shard, `WriteShard`, at
most N at a time) and the finish (one task, `FinishMixture`, run after every shard succeeded).
datatrove marks a task complete in `logs/<stage>/completions/` only after it returned; started
again, an executor skips completed tasks, which is what makes a killed build resume.

Locally, a progress bar (frames written, frames/s, ETA) follows the shards' progress files. With
SLURM the command returns once the jobs are submitted; datatrove's own logs and
`logs/shards/completions/` show how far they are.
"""

from __future__ import annotations

import re
import sys
import threading
from pathlib import Path

from .finish import FinishMixture
from .shard import WriteShard
from .spec import SlurmSpec


def start_forkserver() -> None:
    """Start the forkserver that datatrove's local pool forks its workers from, importing the shard writer and
    LeRobot's writer there once: every worker starts with them imported instead of importing them itself
    (seconds each)."""
    import multiprocess
    from multiprocess import forkserver

    multiprocess.get_context("forkserver").set_forkserver_preload([WriteShard.__module__, f"{__package__}.encoder"])
    forkserver.ensure_running()


def make_executors(folder: Path, shards: int, workers: int, slurm: SlurmSpec | None, job_name: str):
    """(shard executor, finish executor); the finish depends on the shards (running it first runs or submits them)."""
    logs = Path(folder) / "logs"
    if slurm is None:
        from datatrove.executor import LocalPipelineExecutor

        if min(workers, shards) > 1:  # else datatrove runs the shards in this process
            start_forkserver()
        shard_run = LocalPipelineExecutor([WriteShard(str(folder))], tasks=shards, workers=min(workers, shards),
                                          logging_dir=str(logs / "shards"))
        return shard_run, LocalPipelineExecutor([FinishMixture(str(folder))], tasks=1, workers=1,
                                                logging_dir=str(logs / "finish"), depends=shard_run)
    from datatrove.executor.slurm import SlurmPipelineExecutor

    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", job_name)
    common = dict(time=slurm.time, partition=slurm.partition, cpus_per_task=slurm.cpus_per_task,
                  mem_per_cpu_gb=slurm.mem_per_cpu_gb, qos=slurm.qos,
                  env_command=f"export PATH={Path(sys.executable).parent}:$PATH")  # datatrove's launcher on PATH
    shard_run = SlurmPipelineExecutor([WriteShard(str(folder))], tasks=shards, workers=workers, job_name=f"{name}_shards",
                                      logging_dir=str(logs / "shards"), **common)
    return shard_run, SlurmPipelineExecutor([FinishMixture(str(folder))], tasks=1, job_name=f"{name}_finish",
                                            logging_dir=str(logs / "finish"), depends=shard_run, **common)


class Progress:
    """A tqdm bar over the frames the shards report in `folder/progress/` (polled twice a second)."""

    def __init__(self, folder: Path, total: int):
        self.folder, self.total = Path(folder), total
        self._stop = threading.Event()

    def frames(self) -> int:
        done = 0
        for path in (self.folder / "progress").glob("[0-9]*"):
            try:
                done += int(path.read_text() or 0)
            except (OSError, ValueError):
                continue  # being replaced
        return done

    def _follow(self, bar) -> None:
        while not self._stop.wait(0.5):
            bar.update(self.frames() - bar.n)

    def __enter__(self):
        from tqdm import tqdm

        self._bar = tqdm(total=self.total, initial=self.frames(), unit="frame", desc="mixture shards", smoothing=0.1)
        self._thread = threading.Thread(target=self._follow, args=(self._bar,), daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self._bar.update(self.frames() - self._bar.n)
        self._bar.close()
