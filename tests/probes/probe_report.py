"""docs/reliability.md from the probes' outcomes: the legend, the counts, the table, and for every
probe that is not CLEAN/OK its command and the end of its output."""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import subprocess
from importlib.metadata import version
from pathlib import Path

from probe_fixtures import REPO
from probe_runner import Outcome, message_text, raised_at

CLASSES = ("CLEAN", "VAGUE", "SILENT", "LOSS", "OK", "BROKEN", "NOT RUN")


def cell(text: str, limit: int = 400) -> str:
    text = " ".join(str(text).split())
    text = text if len(text) <= limit else text[: limit - 3] + "..."
    return text.replace("|", "\\|")


def machine() -> str:
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    versions = ", ".join(f"{name} {version(name)}" for name in ("torch", "transformers", "lerobot"))
    return (f"{platform.node()}: {cpu}, {os.cpu_count()} CPUs (shared; 1-min load average {os.getloadavg()[0]:.1f} "
            f"at the end), {platform.system()} {platform.release()}; Python {platform.python_version()}, {versions}")


def report(outcomes: list[Outcome], command: str, seconds: float) -> str:
    counts = {c: sum(o.verdict == c for o in outcomes) for c in CLASSES}
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    lines = [
        "# Reliability: the bad-input count (issue 12)",
        "",
        "Each probe runs one console command as a user would, on scratch inputs under /tmp, and is",
        "classified from its exit code, its output and the files around it (`tests/probes/probe_runner.py`):",
        "",
        "- **CLEAN**: non-zero exit with a message holding every expected fact (the key/field/file, what was",
        "  expected, what was found, the sample or episode where there is one), and nothing the user made",
        "  changed (folders hashed before and after) or left under a final name;",
        "- **VAGUE**: non-zero exit, but the message lacks one of those facts (or holds the forbidden text);",
        "- **SILENT**: exit 0 although the input is bad (or training on NaN);",
        "- **LOSS**: something of the user's changed, or something was left under a name the user gave;",
        "- **OK** / **BROKEN**: an input that is fine must work (and pass its check): it did / it did not;",
        "- **NOT RUN**: the probe could not set up its situation (said why).",
        "",
        "\"Expected facts\" are what a clear message must say: mostly substrings of the input (its path,",
        "its bad value, the field or flag), plus a few words such a message needs (`expected`, `line` for a",
        "parse error, the flag that fixes it); `a or b` accepts either. \"Item\" is the number of issue 12's",
        "\"Why\" list the probe comes from (`own`: added). Facts are looked for in the output less LeRobot's config",
        "dump (which echoes every flag and path given) and less traceback frames (their source lines).",
        "\"Got\" is the line of that text holding the most of them (else the last error-like line); for a",
        "run that must work, the line that shows it did.",
        "",
        f"Command: `{command}` (commit {commit}), {datetime.date.today().isoformat()}, {seconds / 60:.1f} min.",
        f"Machine: {machine()}.",
        "",
        "Counts: " + ", ".join(f"{c} {n}" for c, n in counts.items() if n) + f" (of {len(outcomes)}).",
        "",
        "| # | probe | item | input | expected facts | class | got | notes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, o in enumerate(outcomes, 1):
        p = o.probe
        facts = "; ".join(f"`{f}`" if isinstance(f, str) else " or ".join(f"`{a}`" for a in f) for f in p.expect)
        if p.works:
            facts = "(must work)" + (f"; `{p.forbid}` absent" if p.forbid else "")
        notes = [f"exit {o.rc}", f"{o.seconds:.0f} s"] + ([o.why] if o.why else [])
        if not p.works and "Traceback" in o.output:
            notes.append("with a traceback")
        lines.append(f"| {i} | `{p.name}` | {p.issue} | {cell(p.given)} | {cell(facts)} | **{o.verdict}** | "
                     f"`{cell(o.line, 300)}` | {cell('; '.join(notes))} |")
    flagged = [o for o in outcomes if o.verdict not in ("CLEAN", "OK")]
    if flagged:
        lines += ["", "## Probes that are not CLEAN / OK", ""]
    for o in flagged:
        cmd = shlex.join(o.probe.cmd) if isinstance(o.probe.cmd, list) else "(see the probe's runner)"
        tail = [line for line in message_text(o.output).splitlines() if line.strip()][-12:]
        where = raised_at(o.output)
        tail += [f"# raised at {where}"] if where else []
        lines += [f"### `{o.probe.name}`: {o.verdict} ({o.why})", "", o.probe.given, "",
                  "```", f"{'cd ' + str(o.probe.cwd) + ' && ' if o.probe.cwd else ''}{cmd}",
                  f"# exit {o.rc}; the end of its output, less the config dump and traceback frames:", *tail, "```", ""]
    return "\n".join(lines) + "\n"
