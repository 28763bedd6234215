"""Bad-input probes through the real console tools (issue 12's count), written to docs/reliability.md.

Every probe runs a command as a user would (`lerobot-train --policy.type=vlact`, `lerobot-eval`,
`vlact-build-mixture`, `vlact-import-starvla`, `vlact-make-tiny-backbone`, `vlact-plot-actions`,
`vlact-record-libero-demo`) on scratch inputs (tests/probes/probe_fixtures.py) and is classified by
tests/probes/probe_runner.py from its exit code, its output and the state of the files around it. Each
probe names the facts a clean message must hold (the key/field/file, what was expected, what was
found); they are facts of the input (its path, its bad value), not the code's wording.

    .venv/bin/python tests/probes/reliability_probes.py [--scratch DIR] [--only NAME ...] [--no-write]

About 15 minutes on 2 CPU cores (most of it Python start-up of ~60 commands).
"""

from __future__ import annotations

import argparse
import datetime
import json
import shlex
import sys
import time
from pathlib import Path

from probe_commands import Scratch
from probe_fixtures import REPO, Fixtures, make_fixtures
from probe_report import report
from probe_runner import Probe, run_probe
from probes_files import file_probes
from probes_first_hour import first_hour_probes
from probes_mixture import mixture_probes
from probes_tools import self_contained_probes, tool_probes
from probes_training_inputs import training_input_probes


def probes(fx: Fixtures) -> list[Probe]:
    """Every probe, in the order they run (the self-contained checkpoint probes last: they delete the backbone)."""
    sc = Scratch(fx)
    return [*training_input_probes(fx, sc), *mixture_probes(fx, sc), *file_probes(fx, sc), *tool_probes(fx, sc),
            *first_hour_probes(fx, sc.runs, sc.inputs, sc.elsewhere),  # issue 19, items 19.1-19.7
            *self_contained_probes(fx, sc)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scratch", type=Path, default=None, help="scratch folder (default: a new one under /tmp)")
    parser.add_argument("--only", nargs="*", default=None, help="run only the probes with these names")
    parser.add_argument("--no-write", action="store_true", help="print the table, do not write docs/reliability.md")
    parser.add_argument("--details", type=Path, default=None, help="write every probe's full output as JSON here")
    args = parser.parse_args()
    started = time.time()
    scratch = args.scratch or Path(f"/tmp/vlact-reliability-{datetime.datetime.now():%Y%m%d-%H%M%S}")
    if scratch.exists():
        raise SystemExit(f"--scratch {scratch}: expected a new folder, found one that exists")
    scratch.mkdir(parents=True)
    log = lambda message: print(f"[{time.time() - started:6.0f} s] {message}", flush=True)  # noqa: E731
    fx = make_fixtures(scratch, log)
    selected = [p for p in probes(fx) if args.only is None or p.name in args.only]
    outcomes = []
    for probe in selected:
        outcome = run_probe(probe)
        outcomes.append(outcome)
        log(f"{outcome.verdict:7} {probe.name} (exit {outcome.rc}, {outcome.seconds:.0f} s) {outcome.why} | "
            f"{outcome.line[:200]}")
    command = shlex.join([".venv/bin/python", "tests/probes/reliability_probes.py", *sys.argv[1:]])
    table = report(outcomes, command, time.time() - started)
    print(table)
    if args.details:
        args.details.write_text(json.dumps([{"name": o.probe.name, "verdict": o.verdict, "rc": o.rc, "why": o.why,
                                             "cmd": o.probe.cmd if isinstance(o.probe.cmd, list) else "(runner)",
                                             "output": o.output[-8000:]} for o in outcomes], indent=1))
    if not args.no_write and args.only is None:
        (REPO / "docs" / "reliability.md").write_text(table)
        log(f"wrote {REPO / 'docs' / 'reliability.md'}")


if __name__ == "__main__":
    main()
