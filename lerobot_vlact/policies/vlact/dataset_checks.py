"""Checks on a training dataset's parquet columns, run once before the first step (vectorised,
file by file, so memory stays bounded): non-finite actions or state, mixture embodiment ids."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from lerobot_vlact.data.mixture.format import EMBODIMENT_COLUMN

logger = logging.getLogger(__name__)
SHOWN = 5  # offending frames named in an error


def _parquet_files(root) -> list[Path]:
    return sorted((Path(root) / "data").rglob("*.parquet"))


def _columns(path: Path, keys: list[str]) -> dict[str, np.ndarray]:
    """Numeric columns of one data file as (N, d) float64 arrays (list columns flattened)."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    present = [k for k in keys if k in pq.read_schema(path).names]
    table = pq.read_table(path, columns=present)
    out = {}
    for key in present:
        column = table.column(key).combine_chunks()
        if hasattr(column.type, "value_type"):  # list<float> / fixed_size_list<float>
            flat = pc.list_flatten(column)
            if flat.null_count:
                raise ValueError(
                    f"dataset {path.parents[2]}: '{key}' holds {flat.null_count} null values in {path.name}; expected "
                    f"numbers (LeRobot's reader cannot load a null). LeRobot's aggregation, as in lerobot-edit-dataset "
                    f"--operation.type=merge, turns NaN into null: restore them with "
                    f"`python -m lerobot_vlact.data.mixture.nan_repair {path.parents[2]}`")
            values = flat.to_numpy(zero_copy_only=False).astype(np.float64)
            out[key] = values.reshape(len(column), -1)
        else:
            out[key] = column.to_numpy(zero_copy_only=False).astype(np.float64).reshape(len(column), -1)
    return out


def check_finite(root, keys: list[str], mask_keys: tuple[str, ...]) -> dict[str, int]:
    """Count non-finite frames per key; a key not in `mask_keys` with any is an error naming the
    episode and frame indices. Returns {key: frames with a non-finite value}."""
    counts = {key: 0 for key in keys}
    for path in _parquet_files(root):
        columns = _columns(path, [*keys, "episode_index", "frame_index"])
        for key in keys:
            if key not in columns:
                continue
            bad = ~np.isfinite(columns[key]).all(axis=1)
            counts[key] += int(bad.sum())
            if bad.any() and key not in mask_keys:
                rows = np.flatnonzero(bad)[:SHOWN]
                where = ", ".join(f"episode {int(columns['episode_index'][r, 0])} frame {int(columns['frame_index'][r, 0])}"
                                  for r in rows)
                hint = (", or pass --policy.nan_actions=mask to give non-finite action steps no loss"
                        if key == "action" else "")
                raise ValueError(f"dataset {root}: '{key}' holds NaN/inf ({int(bad.sum())}+ frames in {path.name}: "
                                 f"{where}); expected finite values. Fix the data{hint}")
    return counts


def check_embodiment_ids(root, table_size: int) -> None:
    """Every mixture frame's embodiment id indexes the table (checked once, not per batch)."""
    for path in _parquet_files(root):
        ids = _columns(path, [EMBODIMENT_COLUMN]).get(EMBODIMENT_COLUMN)
        if ids is None:
            raise ValueError(f"dataset {root}: {path.name} has no '{EMBODIMENT_COLUMN}' column; not a VLAct mixture file")
        bad = (ids < 0) | (ids >= table_size) | (ids != np.round(ids))
        if bad.any():
            raise ValueError(f"dataset {root}: '{EMBODIMENT_COLUMN}' must index the {table_size} embodiments of "
                             f"the mixture's table, found {sorted(set(ids[bad].tolist()))[:SHOWN]} in {path.name}")


STATISTICS = {"mean": np.nanmean, "std": np.nanstd, "min": np.nanmin, "max": np.nanmax}
QUANTILES = {"q01": 1, "q10": 10, "q50": 50, "q90": 90, "q99": 99}


def finite_statistics(root, key: str, names) -> dict[str, np.ndarray]:
    """Per-dim statistics of `key` over its finite values only (LeRobot's own are NaN wherever one
    value is), for the statistics `names` LeRobot computed."""
    values = np.concatenate([_columns(path, [key])[key] for path in _parquet_files(root)])
    values = np.where(np.isfinite(values), values, np.nan)
    out = {}
    for name in names:
        if name in STATISTICS:
            out[name] = STATISTICS[name](values, axis=0)
        elif name in QUANTILES:
            out[name] = np.nanpercentile(values, QUANTILES[name], axis=0)
    return out
