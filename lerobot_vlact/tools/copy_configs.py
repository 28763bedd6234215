"""`vlact-copy-configs [DEST]`: the recipe files the README names (`configs/...`: the pre-training and
fine-tuning recipes, mixtures, studies, embodiments, the accelerate configs), copied out of the installed
package into DEST (default `configs`), so that the README's commands run outside a clone as they are.

A file that already exists in DEST is never overwritten: it is listed as kept, and the rest are copied.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

SHIPPED = Path(__file__).resolve().parents[1] / "configs"


def copy_configs(dest: Path) -> tuple[list[Path], list[Path]]:
    """Copies every shipped recipe file into `dest` (same relative paths); returns (copied, kept)."""
    if not SHIPPED.is_dir():
        raise FileNotFoundError(f"vlact-copy-configs: the package's recipe folder {SHIPPED} is missing")
    copied, kept = [], []
    for source in sorted(p for p in SHIPPED.rglob("*.yaml") if p.is_file()):
        target = dest / source.relative_to(SHIPPED)
        if target.exists():
            kept.append(target)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(source, target)
        copied.append(target)
    return copied, kept


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dest", nargs="?", type=Path, default=Path("configs"))
    args = parser.parse_args(argv)
    copied, kept = copy_configs(args.dest)
    for path in kept:
        print(f"kept   {path} (exists; not overwritten)")
    print(f"vlact-copy-configs: {len(copied)} recipe files copied into {args.dest}, {len(kept)} kept")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
