"""Issue 19's probes: what a new user hit in their first hour, through the real console tools.

One probe (at least) per item of issue 19, its "item" column "19.1" ... "19.7". Each runs the
commands a user would (`python -c "import datasets; ..."`, `lerobot-train`, `lerobot-edit-dataset`,
`vlact-plot-actions`) on the bench's scratch inputs (tests/probes/probe_fixtures.py) plus a 6-joint arm
recorded in degrees whose first joint runs 170 -> 190 (lerobot_vlact/testing/datasets_like.py `degree_arm_like`)
and its embodiment file (units pi/180). A probe made of several commands is a runner: it stops at
the first command that fails and gives that exit code; its check (`after=`) reads what the last
one printed. `python -c` runs from a scratch folder, so the package under test is the one on
PYTHONPATH, not a checkout in the working directory.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

from lerobot_vlact.testing.datasets_like import degree_arm_like
from probe_fixtures import ENV, SMALL_POLICY, TRAIN_LOOP, Fixtures, cli
from probe_runner import TIMED_OUT, Probe, message_text

DEGREE = 0.017453292519943295  # pi / 180, as an embodiment file writes it
ARM_YAML = ("name: degree_arm\nslots: [0, 1, 2, 3, 4, 5]\nkinds: [joint, joint, joint, joint, joint, joint]\n"
            f"units: [{', '.join([str(DEGREE)] * 6)}]\n")
# 25 steps at a high learning rate decaying to nothing: the tiny model learns the 190-degree hold
LEARN_ARM = ["--policy.optimizer_lr=1e-2", "--policy.scheduler_warmup_steps=1", "--policy.scheduler_decay_steps=100",
             "--steps=25", "--batch_size=4", "--save_freq=25", "--log_freq=5"]
PREDICT = """import sys
from lerobot_vlact.tools.plot_actions import predict_episode
predicted = predict_episode(sys.argv[1], "local/arm", sys.argv[2], 0)[0]
print("predicted shoulder_pan, frames 12-23:", " ".join(f"{v:.1f}" for v in predicted[12:, 0]))
"""
CARD = """import sys
from lerobot.configs.train import TrainPipelineConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy
import lerobot_vlact.policies.vlact  # registers --policy.type=vlact, as LeRobot's plugin discovery does in lerobot-train
cfg = TrainPipelineConfig.from_pretrained(sys.argv[1])
meta = LeRobotDatasetMetadata(cfg.dataset.repo_id, root=cfg.dataset.root)
policy = make_policy(cfg.policy, ds_meta=meta)  # the run's policy, as lerobot-train builds it
card = policy.generate_model_card(cfg.dataset.repo_id, policy.config.type, policy.config.license, policy.config.tags,
                                  cfg=cfg, dataset_meta=meta)  # as push_model_to_hub calls it
print("--- the card ---")
print(card.text)
"""
LABELS = """import sys
import matplotlib.figure
from lerobot_vlact.tools import plot_actions
save = matplotlib.figure.Figure.savefig
def savefig(figure, *args, **kwargs):
    print("panel labels:", [axis.get_ylabel() for axis in figure.axes])
    return save(figure, *args, **kwargs)
matplotlib.figure.Figure.savefig = savefig
plot_actions.main(sys.argv[1:])
"""


def sh(cmd: list[str], cwd: Path | None = None, timeout: int = 400) -> tuple[int, str]:
    try:
        result = subprocess.run(cmd, env=ENV, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return TIMED_OUT, f"$ {' '.join(cmd)}\nTIMEOUT after {timeout} s"
    return result.returncode, f"$ {' '.join(cmd)}\n{result.stdout}{result.stderr}"


def chain(*steps):
    """A runner: each step a (command, cwd) pair (see `at`) or a callable (a file operation, or a
    command run only when needed: it gives (exit code, output) or None); stops at the first step
    that fails."""

    def run() -> tuple[int, str]:
        outputs = []
        for step in steps:
            if callable(step):
                try:
                    rc, output = step() or (0, "")
                except OSError as error:
                    rc, output = 1, f"{type(error).__name__}: {error}"
            else:
                rc, output = sh(*step)
            outputs.append(output)
            if rc != 0:
                break
        return rc, "\n".join(outputs)

    return run


def at(cwd: Path, *cmd: str) -> tuple[list[str], Path]:
    return list(cmd), cwd


def python(code: str, *args: str) -> list[str]:
    return [sys.executable, "-c", code, *args]


def train(fx: Fixtures, data: Path, out: Path, *extra: str, drop: tuple[str, ...] = ()) -> list[str]:
    """lerobot-train from scratch, small sizes, one step; `extra` flags win; `drop`: flags of the
    small sizes left out (by their name)."""
    small = [flag for flag in SMALL_POLICY if flag.split("=")[0] not in drop]
    return [cli("lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={fx.tiny}", *small,
            f"--dataset.repo_id=local/{data.name}", f"--dataset.root={data}", f"--output_dir={out}", *TRAIN_LOOP,
            *extra]


def model(out: Path) -> Path:
    return out / "checkpoints" / "last" / "pretrained_model"


def config_of(out: Path) -> dict:
    path = model(out) / "config.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def near_190(output: str):
    found = re.findall(r"frames 12-23: (.*)", output)
    if not found:
        return "BROKEN", "no prediction printed"
    values = [float(v) for v in found[-1].split()]
    if not all(150 < v < 210 for v in values):
        return "BROKEN", f"predicted shoulder pan {min(values):.0f}..{max(values):.0f} degrees, trained on 190"
    return None


def card_names(output: str):
    card = output.rpartition("--- the card ---")[2]  # not the training log before it
    prompt = [line for line in card.splitlines() if "in the prompt" in line]
    missing = [name for name in ("franka_libero", "agilex") if not prompt or name not in prompt[-1]]
    if missing or "vlact_mixture" in card:
        return "BROKEN", (f"the card's prompt line lacks {missing}" if missing else "the card") + (
            " and names `vlact_mixture` (the mixture's robot_type)" if "vlact_mixture" in card else "")
    return None


def use_amp_named(output: str):
    if not any("use_amp" in line and "--policy.dtype" in line for line in message_text(output).splitlines()):
        return "BROKEN", "trained; no line names --policy.use_amp with --policy.dtype"
    return None


def layout_on(out: Path, yaml_file: Path):
    def check(output: str):
        if config_of(out).get("action_layout") is not True:
            return "BROKEN", "trained without the 20-dim layout (config.json action_layout false)"
        if not any(str(yaml_file) in line and "layout" in line for line in message_text(output).splitlines()):
            return "VAGUE", "the layout is on, but no line says the file turned it on"
        return None

    return check


def joint_labels(png: Path):
    def check(output: str):
        found = re.findall(r"panel labels: (.*)", output)
        if not png.is_file():
            return "BROKEN", f"{png} not written"
        if not found or "shoulder_pan.pos" not in found[-1]:
            return "BROKEN", f"panels labelled {found[-1] if found else '(none)'}, the dataset names its joints"
        return None

    return check


def first_hour_probes(fx: Fixtures, runs: Path, inputs: Path, elsewhere: Path) -> list[Probe]:
    arm = degree_arm_like(inputs / "arm")
    arm_yaml = inputs / "degree_arm.yaml"
    arm_yaml.write_text(ARM_YAML)
    found: list[Probe] = []
    add = found.append

    add(Probe("datasets_after_plugin", "19.1", "`python -c \"import datasets; import lerobot_vlact; "
              "datasets.Dataset.from_dict({'x': [[0.5]]})\"` (datasets' casting after the plugin is imported)",
              [sys.executable, "-c", "import datasets; import lerobot_vlact; "
               "print('from_dict:', datasets.Dataset.from_dict({'x': [[0.5]]}).to_dict())"],
              cwd=elsewhere, works=True, show="^from_dict"))

    joint_run = runs / "joint_past_180"
    train_arm = at(elsewhere, *train(fx, arm, joint_run, "--policy.action_layout=true",
                                     f"--policy.embodiment={arm_yaml}", *LEARN_ARM))
    add(Probe("joint_past_180", "19.2", "lerobot-train (25 steps) `--policy.action_layout=true "
              "--policy.embodiment=<degree_arm.yaml, units pi/180>` on a 6-joint arm in degrees whose first joint runs "
              "170 -> 190 and holds 190; the restored policy (vlact-plot-actions' predictor) must answer near 190, "
              "not -170", chain(train_arm, at(elsewhere, *python(PREDICT, str(model(joint_run)), str(arm)))),
              works=True, after=near_190, show="frames 12-23"))

    trained_here, moved = runs / "yaml_deleted_work", inputs / "robot_computer" / "arm_policy"
    trained_here.mkdir()
    shutil.copy(arm_yaml, trained_here / "my_arm.yaml")

    def delete_yaml_and_move() -> None:
        (trained_here / "my_arm.yaml").unlink()
        shutil.copytree(model(trained_here / "run"), moved)
    add(Probe("embodiment_yaml_deleted", "19.3", "lerobot-train `--policy.action_layout=true "
              "--policy.embodiment=my_arm.yaml` (relative), then `my_arm.yaml` deleted and the checkpoint copied "
              "elsewhere; vlact-plot-actions of the copy from a third directory must work",
              chain(at(trained_here, *train(fx, arm, Path("run"), "--policy.action_layout=true",
                                            "--policy.embodiment=my_arm.yaml")),
                    delete_yaml_and_move,
                    at(elsewhere, cli("vlact-plot-actions"), f"--policy.path={moved}", "--dataset.repo_id=local/arm",
                       f"--dataset.root={arm}", "--episode=0", f"--output={elsewhere / 'yaml_deleted.png'}")),
              works=True, show="^wrote"))

    edited, edited_run = inputs / "mixture_edited", runs / "edited_mixture"
    add(Probe("edited_mixture_trains", "19.4", "`lerobot-edit-dataset --operation.type=delete_episodes "
              "--operation.episode_indices=[3]` on the two-robot mixture, then lerobot-train 1 step on the copy",
              chain(at(elsewhere, cli("lerobot-edit-dataset"), "--repo_id=local/mixture", f"--root={fx.mixture}",
                       "--new_repo_id=local/mixture_edited", f"--new_root={edited}",
                       "--operation.type=delete_episodes", "--operation.episode_indices=[3]"),
                    at(elsewhere, *train(fx, edited, edited_run))),
              works=True, show=r"\bloss:"))

    push_run = runs / "push_offline"
    add(Probe("push_to_hub_offline", "19.5", "lerobot-train `--policy.push_to_hub=true --policy.repo_id=me/test` "
              "with HF_HUB_OFFLINE=1 (must stop before the first step, naming the flag and why)",
              train(fx, fx.libero, push_run, "--policy.push_to_hub=true", "--policy.repo_id=me/test"),
              expect=("--policy.push_to_hub", "HF_HUB_OFFLINE"), absent=(push_run / "checkpoints",)))

    mixture_run = runs / "mixture_card"
    add(Probe("model_card_names", "19.6", "lerobot-train 1 step on the two-robot mixture (franka_libero, agilex), "
              "then the card LeRobot pushes (`generate_model_card` on the run's policy as lerobot-train builds it, "
              "called as at push): must name the prompts' embodiments, not the mixture's robot_type `vlact_mixture`",
              chain(at(elsewhere, *train(fx, fx.mixture, mixture_run)),
                    at(elsewhere, *python(CARD, str(model(mixture_run))))),
              works=True, after=card_names, show="embodiment in the prompt"))

    add(Probe("use_amp_named", "19.7", "lerobot-train `--policy.use_amp=true` (must train, and say that VLAct's "
              "precision is --policy.dtype)", train(fx, fx.libero, runs / "use_amp", "--policy.use_amp=true"),
              cwd=elsewhere, works=True, after=use_amp_named, show=r"use_amp.*--policy\.dtype"))
    add(Probe("chunk_size_alone", "19.7", "lerobot-train `--policy.chunk_size=4` without --policy.n_action_steps "
              "(must train)", train(fx, fx.libero, runs / "chunk_alone", drop=("--policy.n_action_steps",)),
              cwd=elsewhere, works=True, show=r"\bloss:"))
    yaml_run = runs / "yaml_without_layout"
    add(Probe("embodiment_yaml_without_layout", "19.7", "lerobot-train `--policy.embodiment=<degree_arm.yaml>` "
              "without --policy.action_layout on the degree arm (must train in the layout, and say so)",
              train(fx, arm, yaml_run, f"--policy.embodiment={arm_yaml}"), cwd=elsewhere, works=True,
              after=layout_on(yaml_run, arm_yaml), show="layout is on"))
    add(Probe("plot_feature_names", "19.7", "vlact-plot-actions on the degree arm, whose `action` names its joints "
              "(`shoulder_pan.pos`, ...): the PNG's panels must carry those names (read from the figure at save)",
              chain(lambda: None if model(joint_run).is_dir() else sh(*train_arm),
                    at(elsewhere, *python(LABELS, f"--policy.path={model(joint_run)}", "--dataset.repo_id=local/arm",
                                          f"--dataset.root={arm}", "--episode=0",
                                          f"--output={elsewhere / 'arm_labels.png'}"))),
              works=True, after=joint_labels(elsewhere / "arm_labels.png"), show="^panel labels"))
    return found
