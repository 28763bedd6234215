"""`vlact-build-mixture MIXTURE.yaml [--workers N] [--executor slurm]`: robots' datasets -> one pre-training dataset.

LeRobot 0.6.1 trains on exactly one dataset, so the mixture is one LeRobot v3 dataset that stock
`lerobot-train --policy.type=vlact` reads (format: `mixture_format`; input file: `mixture_spec`):
- cameras renamed to the mixture's shared names, resized to `image_size` and stored as video,
  encoded by LeRobot's encoder with its recording defaults and the file's `video_codec`
  (default libsvtav1, LeRobot's); a camera already at that size and codec keeps its encoded stream (copied, never decoded); a mixture camera a source lacks holds
  a black placeholder frame, and the cameras each embodiment has are recorded;
- `action` in the 20-dim layout, made by each source's embodiment transform (its fps, units and
  gripper range fitted per source) after the cleaning rules (`cleaning`);
- `observation.state` zero-padded to the widest source; per-frame embodiment index and weight.

Mixture weights are per-frame loss weights: a source with weight w and n kept frames gets
w / sum(w) * N / n on each, so under LeRobot's uniform sampling every source's share of the
loss is w / sum(w) (paper: dual-arm : single-arm = 1 : 2).

The build, on datatrove (`mixture_run`):
1. pass 1 (this process, `mixture_plan`): every source opened and checked, every episode
   cleaned, the per-source losses checked, the weights and shards fixed. Every error (bad spec
   value, features that differ from the embodiment, a missing camera, an unreadable video file,
   a source that keeps nothing, an existing root) is raised here, before anything is written;
2. the shards (`mixture_shard`), N at a time: each a LeRobot dataset of one source's episodes;
3. the finish (`mixture_finish`): LeRobot's aggregation of the shards, the metadata, the move.

Everything is written in the build folder `partial_folder(root)` beside `root`:
`plan.json`, `shards/`, `progress/`, `logs/` (datatrove's), `mixture/`. The dataset appears
under `root` only complete, metadata included, and the build folder is then removed. A build
that fails or is killed leaves the folder: started again with the same spec and sources, it
skips the completed shards and redoes the rest (a shard that was being written is rewritten);
with another spec or changed sources it starts over, except with another `video_codec`, which
is refused before any work (its shards would mix two codecs' worth of encoding time). An existing root is never touched.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import shutil
import time
from dataclasses import asdict
from pathlib import Path

from .format import read_mixture_metadata
from .plan import check_losses, clean_source, make_plan, read_plan
from .run import Progress, make_executors
from .sources import TargetStream, open_source
from .spec import MixtureSpec, SlurmSpec, parse_mixture_spec, parse_slurm

logger = logging.getLogger(__name__)
EXECUTORS = ("local", "slurm")


def partial_folder(root: Path) -> Path:
    """The build folder of `root`: beside it, never under its name."""
    root = Path(root).absolute()
    return root.parent / f".{root.name}.vlact-partial"


def plan_mixture(spec: MixtureSpec) -> dict:
    """Pass 1 (see the module): the plan, or an error naming the source; writes nothing."""
    target = TargetStream.for_mixture(spec.image_size, spec.video_codec)
    cleaned = [clean_source(open_source(source, target), spec.chunk_size) for source in spec.sources]
    warnings = [w for c in cleaned for w in check_losses(c)]
    for warning in warnings:
        logger.warning(warning)
    return make_plan(spec, cleaned, warnings)


def _check_resumed_codec(folder: Path, spec: MixtureSpec, where: str) -> None:
    """A build folder whose shards were encoded with another `video_codec` is refused, not silently rebuilt."""
    old = read_plan(folder)
    if old is None:
        return
    found = old.get("video_codec", "libsvtav1")  # plans written before the key existed: LeRobot's default
    if found != spec.video_codec:
        raise ValueError(f"{where}: 'video_codec': the build folder {folder} holds a build encoded with {found!r}, "
                         f"found {spec.video_codec!r}; set 'video_codec: {found}' to resume it, or remove the "
                         "folder to start over")


def _prepare(folder: Path, plan: dict) -> None:
    """Resume the build in `folder` if it holds this plan, else start it afresh there."""
    old = read_plan(folder)
    if old is not None and old["fingerprint"] == plan["fingerprint"]:
        logger.info("resuming the build in %s", folder)
        return
    if folder.exists():
        if old is not None:
            logger.warning("%s holds a build of another spec or of changed sources; starting over", folder)
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    tmp = folder / ".plan.json.tmp"
    tmp.write_text(json.dumps(plan, indent=1))
    os.replace(tmp, folder / "plan.json")


def _slurm(spec: MixtureSpec, overrides: dict | None, where: str) -> SlurmSpec:
    merged = {**asdict(spec.slurm), **{k: v for k, v in (overrides or {}).items() if v is not None}}
    slurm = parse_slurm(merged, f"{where} with the command line's SLURM flags")
    if not slurm.partition:
        raise ValueError(f"{where}: --executor slurm needs a partition: 'slurm.partition' in the file or --partition")
    return slurm


def build_mixture(data: dict, where: str = "mixture file", workers: int | None = None, executor: str = "local",
                  slurm: dict | None = None) -> dict:
    """Build the mixture described by `data` (the YAML's content).

    Locally, returns {"embodiments", "sources", "report", "warnings"} as written to the mixture's
    metadata, and the "seconds" each phase took (plan, shards, finish). With `executor="slurm"`
    (SlurmSpec fields in `slurm` override the file's), returns the plan's report, the build
    folder and the finish job's id once the jobs are submitted. `workers`: shards written at once
    (default: 1 locally, no limit on SLURM; the build folder must then be on a filesystem that
    the cluster's nodes share). With `workers > 1` the shards run
    in datatrove's process pool (forkserver start), so a script calling this must do it under
    `if __name__ == "__main__":`.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"--executor: expected one of {list(EXECUTORS)}, found {executor!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"--workers: expected an integer >= 1, found {workers!r}")
    spec = parse_mixture_spec(data, where)
    slurm_spec = _slurm(spec, slurm, where) if executor == "slurm" else None
    if spec.root.exists():
        raise FileExistsError(f"{where}: 'root': {spec.root} already exists; nothing written (choose a new root)")
    folder = partial_folder(spec.root)
    _check_resumed_codec(folder, spec, where)
    start = time.perf_counter()
    plan = plan_mixture(spec)
    _prepare(folder, plan)
    workers = workers or (1 if slurm_spec is None else -1)
    shards, finish = make_executors(folder, len(plan["shards"]), workers, slurm_spec, spec.repo_id)
    if slurm_spec is not None:
        finish.run()
        return {"report": plan["report"], "warnings": plan["warnings"], "folder": str(folder), "job_id": finish.job_id}
    seconds = {"plan": time.perf_counter() - start}
    with Progress(folder, sum(s["frames"] for s in plan["shards"])):
        shards.run()
    seconds["shards"] = time.perf_counter() - start - seconds["plan"]
    finish.run()
    seconds["finish"] = time.perf_counter() - start - seconds["plan"] - seconds["shards"]
    shutil.rmtree(folder)
    meta = read_mixture_metadata(spec.root)
    report = dict(meta["report"])
    return {"embodiments": meta["embodiments"], "sources": meta["sources"], "warnings": report.pop("warnings"),
            "report": report, "seconds": seconds}


def main(argv: list[str] | None = None) -> None:
    import yaml

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mixture", type=Path, help="mixture YAML (see lerobot_vlact/data/mixture/spec.py)")
    parser.add_argument("--workers", type=int, help="shards written at once (default: 1; SLURM: no limit)")
    parser.add_argument("--executor", choices=EXECUTORS, default="local")
    for field, kind in (("partition", str), ("time", str), ("cpus_per_task", int), ("mem_per_cpu_gb", int), ("qos", str)):
        parser.add_argument(f"--{field.replace('_', '-')}", dest=field, type=kind,
                            help=f"SLURM {field} (overrides slurm.{field})")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    try:
        data = yaml.safe_load(args.mixture.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise SystemExit(f"{args.mixture}: cannot read the mixture file: {error}") from None
    overrides = {k: getattr(args, k) for k in ("partition", "time", "cpus_per_task", "mem_per_cpu_gb", "qos")}
    try:
        info = build_mixture(data, where=f"mixture file {args.mixture}", workers=args.workers, executor=args.executor,
                             slurm=overrides)
    except (ValueError, KeyError, FileNotFoundError, FileExistsError, RuntimeError) as error:
        raise SystemExit(f"vlact-build-mixture: {error.args[0] if error.args else error}") from None
    print("cleaning report (per source):")
    for name, counts in info["report"].items():
        print(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in sorted(counts.items()) if not isinstance(v, dict)))
    for warning in info["warnings"]:
        print(f"WARNING {warning}")
    if "job_id" in info:
        print(f"submitted SLURM job {info['job_id']} (it runs after the shard jobs); build folder: {info['folder']}")
    else:
        print(f"embodiments: {[e['name'] for e in info['embodiments']]}")
        print("seconds: " + ", ".join(f"{phase} {s:.1f}" for phase, s in info["seconds"].items()))
    # the interpreter's exit would otherwise collect every object of LeRobot's imports (torch, transformers):
    # 2-5 s here; frozen, the exit skips them
    gc.freeze()
