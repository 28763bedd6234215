"""`python -m lerobot_vlact.data.mixture.nan_repair ROOT`: turn back into NaN the nulls LeRobot's aggregation
leaves in a dataset's float list columns (`lerobot-edit-dataset --operation.type=merge` of
mixtures, whose `action` is NaN on unsupervised slots; see `mixture_finish.restore_nan`).

Only those nulls change (LeRobot's data rows never hold null, and its reader cannot load one);
each data file holding one is rewritten in place, the rest are left alone.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .finish import restore_nan


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="the dataset folder (holding meta/ and data/)")
    args = parser.parse_args(argv)
    if not (args.root / "meta" / "info.json").is_file():
        raise SystemExit(f"{args.root}: expected a LeRobot dataset folder with meta/info.json, found none")
    print(f"{args.root}: {restore_nan(args.root)} null values restored to NaN")


if __name__ == "__main__":
    main()
