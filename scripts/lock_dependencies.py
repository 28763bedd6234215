"""Writes constraints.txt: the exact versions of every package `lerobot_policy_vlact[test]` pulls in, as installed
in this environment (the set CI and the demo install through scripts/setup.sh).

Run it in a .venv that `bash scripts/setup.sh` made after pyproject.toml's ranges changed:

    .venv/bin/python scripts/lock_dependencies.py
"""

from __future__ import annotations

import argparse
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = "lerobot_policy_vlact"


def closure(root: str, extras: set[str]) -> dict[str, str]:
    """{canonical name: installed version} of every distribution `root[extras]` requires, transitively."""
    found: dict[str, str] = {}
    todo = [(root, frozenset(extras))]
    seen: set[tuple[str, frozenset]] = set()
    while todo:
        name, wanted = todo.pop()
        if (name, wanted) in seen:
            continue
        seen.add((name, wanted))
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            raise SystemExit(f"lock: {name} is required but not installed here; run bash scripts/setup.sh first") from None
        found[canonicalize_name(name)] = dist.version
        for line in dist.requires or []:
            requirement = Requirement(line)
            environments = [{"extra": extra} for extra in wanted] or [{"extra": ""}]
            if requirement.marker is None or any(requirement.marker.evaluate(e) for e in environments):
                todo.append((requirement.name, frozenset(requirement.extras)))
    found.pop(canonicalize_name(root))
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--extras", default="test", help="comma-separated extras of the plugin to lock")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "constraints.txt")
    args = parser.parse_args(argv)
    pins = closure(ROOT, set(filter(None, args.extras.split(","))))
    header = ("# The exact set CI and the demo install (scripts/setup.sh: pip install -c constraints.txt).\n"
              "# Written by scripts/lock_dependencies.py; pyproject.toml declares the ranges.\n")
    args.out.write_text(header + "".join(f"{name}=={version}\n" for name, version in sorted(pins.items())))
    print(f"lock: {len(pins)} packages pinned in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
