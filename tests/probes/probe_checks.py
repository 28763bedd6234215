"""Checks for tests/probes/reliability_probes.py: what a run that must work has to show, and the runner
that interrupts a mixture build once its partial folder holds written data."""

from __future__ import annotations

import math
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from probe_fixtures import ENV, cli


def finite_training(out: Path, masked_frames: int):
    """A run that must train on finite losses, report the masked frames and write its checkpoint."""

    def check(output: str):
        losses = [float(m) for m in re.findall(r"\bloss:\s*([-+0-9.eEnaif]+)", output)]
        if not losses:
            return "BROKEN", "no loss logged"
        if not all(math.isfinite(v) for v in losses):
            return "SILENT", f"trained with non-finite losses {losses}"
        if not (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file():
            return "BROKEN", "no checkpoint written"
        if not re.search(rf"\b{masked_frames} frames\b", output):
            return "VAGUE", f"the {masked_frames} masked frames are not reported"
        return None

    return check


def same_png(png: Path, reference: Path):
    def check(output: str):
        if not png.is_file():
            return "BROKEN", f"{png} not written"
        if png.read_bytes() != reference.read_bytes():
            return "BROKEN", "predicted actions differ from the ones in the training directory (plots differ)"
        return None

    return check


def files_exist(*paths: Path):
    def check(output: str):
        missing = [str(p) for p in paths if not p.exists()]
        return ("BROKEN", f"missing {missing}") if missing else None

    return check


def torchcodec_control(output: str):
    """The probe only means something where bare LeRobot prints the torchcodec traceback."""
    bare = subprocess.run([sys.executable, "-c", "from lerobot.configs.default import DatasetConfig; "
                           "DatasetConfig(repo_id='local/x')"], env=ENV, capture_output=True, text=True, timeout=120)
    if "Traceback" not in bare.stderr:
        return "NOT RUN", "torchcodec loads on this machine: bare LeRobot prints no traceback either"
    return None


def frames_written(folder: Path) -> bool:
    return folder.is_dir() and any(p.suffix == ".png" for p in folder.rglob("*"))


def episode_saved(folder: Path) -> bool:
    return folder.is_dir() and any(p.suffix == ".parquet" for p in (folder / "data").rglob("*"))


class Interrupt:
    """vlact-build-mixture, sent `sig` as soon as `ready(partial folder)` holds."""

    def __init__(self, spec: Path, partial: Path, sig: int, ready: Callable[[Path], bool]):
        self.spec, self.partial, self.sig, self.ready, self.note = spec, partial, sig, ready, ""

    def __call__(self) -> tuple[int, str]:
        with tempfile.TemporaryFile("w+") as log:  # not a pipe: a full pipe would stall the build
            # SIGINT acts as at a terminal, even where this bench runs in the background (which ignores it)
            process = subprocess.Popen([cli("vlact-build-mixture"), str(self.spec)], env=ENV, stdout=log,
                                       stderr=subprocess.STDOUT, text=True,
                                       preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
            deadline = time.time() + 300
            while time.time() < deadline and process.poll() is None:
                if self.ready(self.partial):
                    process.send_signal(self.sig)
                    self.note = f"signal {self.sig} sent once {self.ready.__name__}"
                    break
                time.sleep(0.02)
            process.wait(timeout=300)
            log.seek(0)
            output = log.read()
        return process.returncode, output + f"\n[{self.note or 'no signal sent: the build ended first'}]"

    def check(self, output: str):
        return None if self.note else ("NOT RUN", f"the build ended before {self.ready.__name__}")
