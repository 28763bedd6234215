"""The plugin as a user installs it: a wheel built from this tree, installed into a fresh venv outside the
repository, trains with stock `lerobot-train --policy.type=vlact`, and carries the recipes the README names.

The fresh venv reads its dependencies from this test environment's site-packages (a .pth line after its own),
so nothing is downloaded; only the plugin comes from the wheel, and the test checks that it is the wheel's
code that runs."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from importlib import metadata
from pathlib import Path

import pytest
from factories import ENV, run, train_command

REPO = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.subprocess, pytest.mark.libero]


def build_wheel(out: Path) -> Path:
    """The wheel of a copy of this tree (the build writes its egg-info there, not into the checkout)."""
    tree = out / "tree"
    shutil.copytree(REPO, tree, symlinks=True,
                    ignore=shutil.ignore_patterns(".git", ".venv", "outputs", "__pycache__", "*.egg-info", "build"))
    run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w", str(out), str(tree)])
    (wheel,) = out.glob("lerobot_policy_vlact-*.whl")
    return wheel


def fresh_venv(folder: Path) -> Path:
    """A new venv on this interpreter's base Python, this environment's site-packages after its own."""
    run([sys._base_executable, "-m", "venv", "--without-pip", str(folder)])
    site = folder / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    (site / "zz_test_environment.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return folder / "bin" / "python"


def console_script(python: Path, distribution: str, name: str) -> Path:
    """`name` in the fresh venv's bin/, calling the entry point `distribution` declares for it, as pip writes it."""
    (entry,) = [e for e in metadata.distribution(distribution).entry_points if e.name == name]
    script = python.parent / name
    script.write_text(f"#!{python}\nimport sys\nfrom {entry.module} import {entry.attr}\nsys.exit({entry.attr}())\n")
    script.chmod(0o755)
    return script


def test_the_wheel_installs_outside_the_repository_and_trains(tiny_vlm, libero_demo, tmp_path):
    wheel = build_wheel(tmp_path / "dist")
    names = zipfile.ZipFile(wheel).namelist()
    assert "lerobot_vlact/configs/pretrain_qwen3vl4b.yaml" in names
    assert "lerobot_vlact/configs/accelerate/fsdp_4b.yaml" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert not any(n.startswith(("tests/", "bench/", "scripts/")) for n in names)

    python = fresh_venv(tmp_path / "venv")
    user = tmp_path / "user"  # a working folder that is no clone
    user.mkdir()
    pip = [python, "-m", "pip"]
    run([*map(str, pip), "install", "--quiet", "--no-deps", "--no-index", "--ignore-installed", str(wheel)], cwd=user)
    # The wheel's requirements are met by what is installed (pip check reads every distribution on the path).
    assert "No broken requirements found" in run([*map(str, pip), "check"], cwd=user)
    code = "import lerobot_vlact, lerobot_policy_vlact; print(lerobot_vlact.__file__, lerobot_policy_vlact.__file__)"
    where = subprocess.run([str(python), "-c", code], cwd=user, env=ENV, capture_output=True, text=True, check=True)
    assert all(path.startswith(str(tmp_path / "venv")) for path in where.stdout.split()), where.stdout

    # The recipes outside a clone: copied into ./configs, where the README's commands read them.
    (user / "configs").mkdir()
    (user / "configs" / "pretrain_qwen3vl4b.yaml").write_text("# mine\n")
    output = run([str(python.parent / "vlact-copy-configs")], cwd=user)
    assert (user / "configs" / "pretrain_qwen3vl4b.yaml").read_text() == "# mine\n"  # never overwritten
    assert "kept   configs/pretrain_qwen3vl4b.yaml" in output
    assert (user / "configs" / "mixtures" / "example.yaml").read_text() == \
        (REPO / "configs" / "mixtures" / "example.yaml").read_text()

    lerobot_train = console_script(python, "lerobot", "lerobot-train")
    out = tmp_path / "run"
    command = train_command(tiny_vlm, libero_demo, out, steps=2)
    log = run([str(lerobot_train), *command[1:]], cwd=user)
    assert "step:2" in log or "Checkpoint policy after step 2" in log
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["type"] == "vlact"
