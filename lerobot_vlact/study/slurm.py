"""`--launcher slurm`: every cell not done yet is one SLURM job through submitit, with `afterok`
dependencies on the jobs of the cells it reads, then one job that writes the results after all of
them. The study's `slurm:` mapping is passed to submitit's `update_parameters` (partition,
timeout_min, gpus_per_node, ...). Nothing waits here: the jobs run on the cluster, each writes its
cell's `done.json`, and a rerun of the same command submits only what is still missing."""

from __future__ import annotations

from .cells import Cell, folder
from .run import is_done, run_cell
from .spec import Study


def _write_results(study_path: str) -> None:
    from .cells import plan
    from .results import write_results
    from .spec import load_study

    study = load_study(study_path)
    write_results(study, plan(study))


def submit(study: Study, cells: list[Cell]) -> dict[str, str]:
    """Submit the missing cells and the results job; {cell name: job id}."""
    import submitit

    executor = submitit.AutoExecutor(folder=study.output_dir / "slurm" / "%j", cluster="slurm")
    jobs: dict[str, str] = {}
    for cell in cells:
        if is_done(study, cell):
            continue
        waits = [jobs[name] for name in cell.after if name in jobs]
        executor.update_parameters(name=f"vlact-{cell.name}", **study.slurm,
                                   slurm_additional_parameters={"dependency": f"afterok:{':'.join(waits)}"} if waits else {})
        job = executor.submit(run_cell, str(folder(study, cell.name)), cell.name, list(cell.command))
        jobs[cell.name] = job.job_id
        print(f"[vlact-head-transfer] cell {cell.name}: SLURM job {job.job_id}"
              + (f" after {', '.join(waits)}" if waits else ""), flush=True)
    waits = list(jobs.values())
    executor.update_parameters(name="vlact-results", **study.slurm,
                               slurm_additional_parameters={"dependency": f"afterany:{':'.join(waits)}"} if waits else {})
    jobs["results"] = executor.submit(_write_results, str(study.path)).job_id
    print(f"[vlact-head-transfer] results: SLURM job {jobs['results']}", flush=True)
    return jobs
