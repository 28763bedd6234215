"""The last step of a mixture build: LeRobot's aggregation of the shards, the metadata, the move into place.

`finish_mixture(folder)` (the datatrove step `FinishMixture`, one task that runs after every
shard) checks that each shard of the plan is complete (its folder and report, the planned frame
count), joins them with `lerobot.datasets.aggregate.aggregate_datasets` (the code behind
`lerobot-edit-dataset --operation.type merge`) into `folder/mixture`, writes
`meta/vlact_mixture.json` there (the per-source cleaning report of pass 1 with each source's
`written` counts merged over its shards) and only then renames it to the mixture's root. An
aggregation cut short is redone from the shards; a root that appeared meanwhile is never replaced.

LeRobot 0.6.1's aggregation passes the data through pandas and `pa.Table.from_pandas`, which
turns every NaN inside a list column into null, and LeRobot's reader cannot load a null. The
mixture's `action` is NaN wherever a slot is unsupervised, so `restore_nan` turns those nulls
back into NaN (LeRobot's data rows never hold null) and rewrites each data file with LeRobot's
own `write_table_one_row_group_per_episode`. `tests/test_mixture_build.py` checks that the
aggregation still does this, so the step can go when LeRobot stops doing it.
"""

from __future__ import annotations

import json
import os
import shutil
from collections import Counter
from pathlib import Path

from datatrove.pipeline.base import PipelineStep

from lerobot_vlact.embodiments import Embodiment

from .format import write_mixture_metadata
from .plan import read_plan
from .shard import SHARD_REPORT, shard_path


class FinishMixture(PipelineStep):
    """datatrove step: aggregate the shards of the plan in `folder` and move the mixture into place."""

    name = "vlact mixture aggregation"
    type = "LeRobot aggregate"

    def __init__(self, folder: str):
        super().__init__()
        self.folder = str(folder)

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        finish_mixture(Path(self.folder))
        return data


def _shard_reports(folder: Path, plan: dict) -> list[dict]:
    reports = []
    for rank, shard in enumerate(plan["shards"]):
        path = shard_path(folder, rank) / SHARD_REPORT
        report = json.loads(path.read_text()) if path.is_file() else None
        if report is None or report["frames"] != shard["frames"]:
            found = "nothing" if report is None else f"{report['frames']} frames"
            raise RuntimeError(f"{folder}: shard {rank} ({plan['sources'][shard['source']]['name']}) expected "
                               f"{shard['frames']} frames, found {found}; run the build again to rewrite it")
        reports.append(report)
    return reports


def restore_nan(root: Path) -> int:
    """Null -> NaN inside the float list columns of `root`'s data files (see the module); the count restored."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    from lerobot.datasets.io_utils import write_table_one_row_group_per_episode

    restored = 0
    for path in sorted((Path(root) / "data").glob("*/*.parquet")):
        table = pq.read_table(path)
        changed = False
        for i, field in enumerate(table.schema):
            if not pa.types.is_list(field.type) or not pa.types.is_floating(field.type.value_type):
                continue
            column = table.column(i).combine_chunks()
            nulls = column.values.null_count
            if nulls:
                values = pc.fill_null(column.values, pa.scalar(np.nan, field.type.value_type))
                table = table.set_column(i, field, pa.ListArray.from_arrays(column.offsets, values, type=field.type))
                restored += nulls
                changed = True
        if changed:
            tmp = path.with_name(f".{path.name}.tmp")
            write_table_one_row_group_per_episode(table, tmp)
            os.replace(tmp, path)
    return restored


def merged_report(plan: dict, shard_reports: list[dict]) -> dict:
    """Pass 1's report per source, with `written`: frames, episodes and streams summed over its shards."""
    report = {}
    for index, info in enumerate(plan["sources"]):
        mine = [r for r in shard_reports if r["source"] == index]
        written = {"frames": sum(r["frames"] for r in mine), "episodes": sum(r["episodes"] for r in mine),
                   "shards": len(mine)}
        for kind in ("streams_copied", "streams_encoded"):
            written[kind] = dict(sum((Counter(r[kind]) for r in mine), Counter()))
        cleaning = sum((Counter(r["cleaning"]) for r in mine), Counter())
        expected = plan["report"][info["name"]]
        wrong = {k: (v, expected.get(k, 0)) for k, v in cleaning.items() if v != expected.get(k, 0)}
        if wrong:
            raise RuntimeError(f"{info['name']}: the shards' cleaning counts differ from pass 1's: {wrong}")
        report[info["name"]] = {**expected, "written": written}
    return report


def finish_mixture(folder: Path) -> Path:
    """Aggregate, describe and move the mixture built in `folder` (see the module); returns its root."""
    from lerobot.datasets.aggregate import aggregate_datasets

    folder = Path(folder)
    plan = read_plan(folder)
    root = Path(plan["root"])
    reports = _shard_reports(folder, plan)
    out = folder / "mixture"
    shutil.rmtree(out, ignore_errors=True)
    ranks = range(len(plan["shards"]))
    aggregate_datasets([f"{plan['repo_id']}_shard_{r:05d}" for r in ranks], plan["repo_id"],
                       roots=[shard_path(folder, r) for r in ranks], aggr_root=out)
    restore_nan(out)
    table = [Embodiment.from_spec(e, f"{folder}/plan.json embodiments[{i}]") for i, e in enumerate(plan["embodiments"])]
    sources = [{"name": s["name"], "embodiment": s["embodiment"]["name"], "weight": s["weight"], "fps": s["fps"],
                "cameras": [c for c in plan["cameras"] if c not in s["placeholder_cameras"]]} for s in plan["sources"]]
    write_mixture_metadata(out, table, sources, {**merged_report(plan, reports), "warnings": plan["warnings"]})
    if root.exists():
        raise FileExistsError(f"{root} appeared while the mixture was being built; the mixture is left in {out}")
    os.rename(out, root)
    shutil.rmtree(folder / "shards", ignore_errors=True)
    return root
