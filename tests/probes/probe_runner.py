"""One bad-input probe: run a console command as a user would, then classify what the user got.

Classes (docs/reliability.md explains them to the reader):
- CLEAN: the command failed (non-zero exit) with a message holding every expected fact (the
  key/field/file, what was expected, what was found, the sample or episode where there is one),
  none of the forbidden text, and nothing the user made changed or left under a final name;
- VAGUE: it failed, but the message lacks one of those facts (or holds forbidden text);
- SILENT: it exited 0 although the input is bad (or trained on NaN);
- LOSS: a file or folder of the user's changed, or something was left under a name the user gave
  (a half-written artefact, a created folder);
- OK / BROKEN: for inputs that are fine and must work: it worked (and passed its check), or not;
- NOT RUN: the probe could not set up its situation (its check says why).

Facts are looked for in the output less LeRobot's config dump and traceback frames (see
`message_text`); forbidden text anywhere in the output.
"""

from __future__ import annotations

import re
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from probe_fixtures import ENV, digest

Expect = str | tuple[str, ...]  # a fact: one string, or alternatives (any one will do)


@dataclass
class Probe:
    name: str
    issue: str  # the issue-12 item it comes from ("1".."8"), issue 19's ("19.1".."19.7"), or "own"
    given: str  # the input, in words
    cmd: list[str] | Callable[[], tuple[int, str]]  # a command, or a runner giving (exit code, output)
    expect: tuple[Expect, ...] = ()
    works: bool = False  # the input is fine: the command must succeed
    forbid: tuple[str, ...] = ()
    unchanged: tuple[Path, ...] = ()  # hashed before and after
    absent: tuple[Path, ...] = ()  # must not exist afterwards
    cwd: Path | None = None
    before: Callable[[], None] | None = None
    after: Callable[[str], tuple[str, str] | None] | None = None  # (class, why) when the result is wrong
    timeout: int = 400
    show: str | None = None  # regex of the output line to show as "got" (default: see relevant_line)


@dataclass
class Outcome:
    probe: Probe
    verdict: str
    rc: int
    seconds: float
    line: str  # the last relevant line of the output
    why: str = ""
    output: str = field(default="", repr=False)


def _has(output: str, fact: Expect) -> bool:
    return any(alt in output for alt in ((fact,) if isinstance(fact, str) else fact))


def _show(fact: Expect) -> str:
    return fact if isinstance(fact, str) else " or ".join(fact)


CONFIG_DUMP = re.compile(r"^INFO \S+ \S+ \S+ \{'")  # LeRobot's pformat of the whole config, one log record
FRAME = '  File "'  # a traceback frame; its source and caret lines follow, indented by 4


def message_text(output: str) -> str:
    """The output less LeRobot's config dump (it echoes every flag and path the user gave) and less
    traceback frames (their source lines): a fact found there says nothing about the message."""
    kept, skipping = [], None
    for line in output.splitlines():
        if CONFIG_DUMP.match(line):
            skipping = "dump"
        elif line.startswith(FRAME):
            skipping = "frame"
        elif skipping == "dump" and line[:1].isspace() or skipping == "frame" and line.startswith("    "):
            pass
        else:
            skipping = None
        if skipping is None:
            kept.append(line)
    return "\n".join(kept)


def raised_at(output: str) -> str:
    """The last traceback frame of the output (where the error was raised), or ''."""
    lines = output.splitlines()
    frames = [i for i, line in enumerate(lines) if line.startswith(FRAME)]
    if not frames:
        return ""
    i = frames[-1]
    code = lines[i + 1].strip() if i + 1 < len(lines) and lines[i + 1].startswith("    ") else ""
    return f"{lines[i].strip()}: {code}"


NOISE = re.compile(r"^(WARNING:root:No accelerated|WARNING:lerobot.configs.policies:Device|Map:|Loading weights)")
ERRORISH = re.compile(r"(error|exception|expected|refus|not found|no such|cannot|invalid)", re.I)


def relevant_line(output: str, expect: tuple[Expect, ...], show: str | None = None) -> str:
    """The last line of the whole output matching `show`; else, in `message_text(output)`, the last
    line holding the most expected facts; else the last error-like line; else the last line."""
    shown = [line.strip() for line in output.splitlines() if show and re.search(show, line)]
    if shown:
        return shown[-1]
    lines = [line.strip() for line in message_text(output).splitlines()]
    lines = [line for line in lines if line and not NOISE.match(line)]
    if not lines:
        return ""
    scored = [(sum(_has(line, f) for f in expect), i) for i, line in enumerate(lines)]
    best, index = max(scored)
    if best:
        return lines[index]
    errors = [line for line in lines if ERRORISH.search(line)]
    return (errors or lines)[-1]


TIMED_OUT = -999


def _text(data) -> str:
    return data.decode(errors="replace") if isinstance(data, bytes) else (data or "")


def run_probe(probe: Probe) -> Outcome:
    if probe.before:
        probe.before()
    hashes = {p: digest(p) for p in probe.unchanged}
    start = time.time()
    if callable(probe.cmd):
        rc, output = probe.cmd()
    else:
        try:
            result = subprocess.run(probe.cmd, env=ENV, cwd=probe.cwd, capture_output=True, text=True,
                                    timeout=probe.timeout)
            rc, output = result.returncode, result.stdout + result.stderr
        except subprocess.TimeoutExpired as error:
            rc, output = TIMED_OUT, f"{_text(error.stdout)}{_text(error.stderr)}\nTIMEOUT after {probe.timeout} s"
    seconds = time.time() - start
    message = message_text(output)
    outcome = Outcome(probe, "", rc, seconds, relevant_line(output, probe.expect, probe.show), output=output)
    outcome.verdict, outcome.why = classify(probe, rc, output, message, hashes)
    return outcome


def classify(probe: Probe, rc: int, output: str, message: str, hashes: dict) -> tuple[str, str]:
    """`message`: the output less the config dump and traceback frames (facts are looked for there)."""
    changed = [str(p) for p, h in hashes.items() if h is not None and digest(p) != h]
    left = [str(p) for p in probe.absent if p.exists()]
    if changed or left:
        return "LOSS", "; ".join([f"changed: {p}" for p in changed] + [f"left: {p}" for p in left])
    if rc == TIMED_OUT:
        return ("BROKEN" if probe.works else "VAGUE"), f"no answer within {probe.timeout} s"
    extra = probe.after(output) if probe.after else None
    noise = [text for text in probe.forbid if text in output]
    if probe.works:
        if rc != 0:
            return "BROKEN", f"exit {rc}"
        if extra:
            return extra
        return ("VAGUE", f"output holds {noise}") if noise else ("OK", "")
    if rc == 0:
        return "SILENT", "exit 0"
    if extra:
        return extra
    missing = [_show(f) for f in probe.expect if not _has(message, f)]
    if missing or noise:
        return "VAGUE", "; ".join(([f"missing {missing}"] if missing else []) + ([f"holds {noise}"] if noise else []))
    return "CLEAN", ""
