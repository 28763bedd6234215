"""Every command the README shows runs, as shown, in order.

The README has two code blocks: the two commands, and the recipe. `bash scripts/demo.sh` runs the
recipe's commands verbatim with scale flags appended (scripts/run_recipe.py); here at its tiny
scale, in a scratch working directory, and the outputs of each stage are checked.
`bash scripts/test.sh` is the command running this test (CI calls it through .ci/run).
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from factories import ENV, acting_heads, stop_process

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
sys.path.insert(0, str(REPO / "scripts"))
import run_recipe  # noqa: E402

pytestmark = pytest.mark.timeout(2400)  # the first test that uses `demo` runs the whole tiny demo: two simulators


def code_blocks() -> list[str]:
    return re.findall(r"```(\w*)\n(.*?)```", README, re.S)


def readme_recipe() -> list[str]:
    """The recipe block's commands read as bash reads them, independently of scripts/run_recipe.py: the bash
    block after "## The recipe, step by step", a backslash-newline joins two lines, `#` lines are comments."""
    block = code_blocks()[1][1]
    assert README.index("## The recipe, step by step") < README.index(block)
    lines = block.replace("\\\n", "").splitlines()
    return [line.strip() for line in lines if line.strip() and not line.lstrip().startswith("#")]


def words(commands: list[str]) -> list[list[str]]:
    """Each command's arguments as the shell splits them (what it runs; spacing between them is not part of it)."""
    return [shlex.split(command) for command in commands]


def test_the_runner_reads_the_readme_recipe_verbatim():
    recipe = words(readme_recipe())
    assert len(recipe) == 11 and recipe[0][:2] == ["vlact-record-libero-demo", "outputs/demo/libero_demo"]
    assert recipe[1][:2] == ["vlact-record-aloha-demo", "outputs/demo/aloha_demo"]
    assert recipe[4][:4] == ["lerobot-train", "--policy.type=vlact", "--policy.heads=[oft,pi,gr00t]",
                             "--policy.freeze_vision_encoder=true"]  # a continued line joins the next
    assert recipe[4][-2:] == ["--output_dir=outputs/demo/pretrain", "--policy.push_to_hub=false"]
    assert words(run_recipe.recipe_commands(REPO / "README.md")) == recipe


@pytest.mark.libero
def test_the_readme_shows_only_the_two_commands_and_the_recipe():
    blocks = code_blocks()
    assert [lang for lang, _ in blocks] == ["bash", "bash", "bash"]
    commands = [line.split("#")[0].strip() for line in blocks[0][1].splitlines() if line.split("#")[0].strip()]
    assert commands == ["bash scripts/demo.sh", "bash scripts/test.sh"]
    assert "bash scripts/test.sh" in (REPO / ".ci" / "run").read_text()
    recipe = readme_recipe()
    assert [c.split()[0] for c in recipe] == [
        "vlact-record-libero-demo", "vlact-record-aloha-demo", "vlact-make-demo-captions", "vlact-build-mixture",
        "lerobot-train", "lerobot-train", "lerobot-train", "lerobot-train", "lerobot-eval", "lerobot-train",
        "lerobot-eval"]
    assert run_recipe.recipe_commands(REPO / "README.md", run_recipe.HEADINGS["study"]) == [
        "vlact-head-transfer configs/studies/demo.yaml"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("demo")
    result = subprocess.run(["bash", str(REPO / "scripts" / "demo.sh")], env={**ENV, "DEMO_SCALE": "tiny",
                            "DEMO_WORKDIR": str(work)}, capture_output=True, text=True, timeout=1800)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-6000:]
    (work / "demo_output.txt").write_text(output)
    return work


@pytest.mark.subprocess
def test_demo_runs_every_recipe_command_and_prints_a_summary(demo):
    output = (demo / "demo_output.txt").read_text()
    recipe = readme_recipe()
    ran = re.findall(r"^== \[(\d+)/(\d+)\] (.*)$", output, re.M)
    assert [(int(n), int(total)) for n, total, _ in ran] == [(n, len(recipe)) for n in range(1, len(recipe) + 1)]
    assert words([command for _, _, command in ran]) == words(recipe)  # every command, verbatim, in order
    assert re.findall(r"^== step (\d+) done", output, re.M) == [str(n) for n in range(1, len(recipe) + 1)]
    report = json.loads((demo / "outputs/demo/mixture/meta/vlact_mixture.json").read_text())["report"]
    libero = report["local/libero_demo"]
    assert libero["frames_kept"] >= 0.9 * libero["frames"]  # the recording's own actions pass the rules
    summary = output.split("== summary")[1]
    assert "local/libero_demo:" in summary and "local/aloha_demo:" in summary
    assert re.search(r"^eval +LIBERO success [01] / 1 \((0|100)%; 95% interval \d+-\d+%\)", summary, re.M)
    assert re.search(r"^eval +ALOHA success [01] / 1 \((0|100)%; 95% interval \d+-\d+%\)", summary, re.M)


@pytest.mark.subprocess
def test_demo_pretraining_trains_three_heads_with_captions_and_resumes(demo):
    logs = demo / "outputs" / "demo" / "logs"
    resumed = (logs / "06_resume.log").read_text()
    for name in ("loss_oft", "loss_pi", "loss_gr00t", "loss_caption"):
        assert f"{name}:" in resumed, name
    step = json.loads((demo / "outputs/demo/pretrain/checkpoints/last/training_state/training_step.json").read_text())
    assert step["step"] == run_recipe.SCALES["tiny"]["steps"] + 2
    saved = json.loads((demo / "outputs/demo/pretrain/checkpoints/last/pretrained_model/train_config.json").read_text())
    assert saved["policy"]["freeze_llm_layers"] == 0.5 and saved["policy"]["caption_data"]


def native_head_and_normaliser(checkpoint: Path, dataset: Path, action_dim: int, robot: str,
                               joints: tuple[int, ...] = ()):
    """A fine-tuned checkpoint predicts the robot's `action_dim` native dims (prompt name `robot`), and its
    saved preprocessor normalises them MEAN_STD with the fine-tuning dataset's statistics, except the absolute
    joints (`joints`), which stay in radians (mean 0, std 1; see native_joints.py). The policy."""
    import torch
    from lerobot.configs.types import FeatureType, NormalizationMode
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.processor import NormalizerProcessorStep

    from lerobot_vlact import VLActPolicy

    tuned = VLActPolicy.from_pretrained(checkpoint)
    assert tuned.layout.mode == "native" and tuned.layout.names == [robot]  # the prompt's robot name
    assert tuned.heads["oft"].mlp[-1].out_features == action_dim
    pre, _ = make_pre_post_processors(tuned.config, pretrained_path=str(checkpoint))
    step = next(s for s in pre.steps if isinstance(s, NormalizerProcessorStep))
    assert step.norm_map[FeatureType.ACTION] is NormalizationMode.MEAN_STD
    assert tuple(tuned.config.native_joint_dims or ()) == joints
    stats = json.loads((dataset / "meta" / "stats.json").read_text())["action"]
    for name, radians in (("mean", 0.0), ("std", 1.0)):
        expected = torch.tensor(stats[name], dtype=torch.float32)
        expected[list(joints)] = radians
        assert expected.shape == (action_dim,) and torch.allclose(step._tensor_stats["action"][name], expected), name
    return tuned


@pytest.mark.subprocess
def test_demo_fine_tuning_takes_the_papers_defaults_and_says_so(demo):
    log = (demo / "outputs" / "demo" / "logs" / "07_finetune.log").read_text()
    assert "freeze_llm_layers: 0.5 in the checkpoint's run -> 0.0 (the fine-tuning default" in log
    assert "caption_data: 'outputs/demo/captions/captions.json' in the checkpoint's run -> None" in log
    assert "action_layout: True in the checkpoint's run -> False (the fine-tuning default" in log
    assert "normalization_mapping['ACTION']: 'IDENTITY' in the checkpoint's run -> 'MEAN_STD'" in log
    assert "loss_caption" not in log and "reset_heads: dropped" in log
    tuned = native_head_and_normaliser(demo / "outputs/demo/finetune/checkpoints/last/pretrained_model",
                                       demo / "outputs/demo/libero_demo", 7, "franka_libero")  # robot_type panda
    assert list(tuned.heads) == ["oft"] and all(p.requires_grad for p in tuned.parameters())
    lora = (demo / "outputs" / "demo" / "logs" / "08_finetune_lora.log").read_text()
    assert "loss_oft:" in lora and "Using PEFT! Wrapping model." in lora
    adapter = demo / "outputs/demo/finetune_lora/checkpoints/last/pretrained_model"
    assert (adapter / "adapter_config.json").is_file() and (adapter / "adapter_model.safetensors").is_file()
    evaluation = json.loads((demo / "outputs/demo/eval/eval_info.json").read_text())
    assert evaluation["overall"]["n_episodes"] == run_recipe.SCALES["tiny"]["eval_episodes"]
    assert acting_heads((demo / "outputs" / "demo" / "logs" / "09_lerobot-eval.log").read_text()) == ["oft"]


@pytest.mark.subprocess
def test_demo_pretrains_on_both_simulators_and_acts_in_aloha_with_its_one_camera(demo):
    logs = demo / "outputs" / "demo" / "logs"
    pretrain = (logs / "05_pretrain.log").read_text()
    assert ("cameras per embodiment (from the dataset; a prompt holds only its robot's): franka_libero: "
            "['observation.images.cam0', 'observation.images.cam1'], aloha: ['observation.images.cam0']") in pretrain
    tuned_log = (logs / "10_finetune_aloha.log").read_text()
    assert "cameras ['observation.images.cam1'] dropped: 'aloha' had only ['observation.images.cam0']" in tuned_log
    assert re.search(r"wrap_oft:[0-9.]+", tuned_log)  # ALOHA's absolute joints fine-tune with the wrap term
    tuned = native_head_and_normaliser(demo / "outputs/demo/finetune_aloha/checkpoints/last/pretrained_model",
                                       demo / "outputs/demo/aloha_demo", 14, "aloha",  # 14 joint actions
                                       joints=(0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12))  # all but the grippers
    assert tuned.config.camera_keys == ["observation.images.cam0"]
    assert tuned.heads["oft"].state_in.weight.shape[-1] == 14  # ALOHA's joint state
    evaluation = json.loads((demo / "outputs/demo/eval_aloha/eval_info.json").read_text())
    assert evaluation["overall"]["n_episodes"] == 1
    eval_log = (logs / "11_lerobot-eval.log").read_text()
    assert acting_heads(eval_log) == ["oft"]


@pytest.mark.subprocess
@pytest.mark.libero
def test_the_readme_head_transfer_study_runs_on_the_demo_data_and_writes_its_matrix(demo):
    """The README's study block, verbatim, at the tiny scale, after the recipe: 1 pre-training, 4 fine-tunings
    and 4 LIBERO evaluations, then the matrix with its differences from the from-scratch row."""
    result = subprocess.run([sys.executable, str(REPO / "scripts" / "run_recipe.py"), "--block", "study", "--scale",
                             "tiny", "--workdir", str(demo)], env=ENV, capture_output=True, text=True, timeout=2400)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-6000:]
    assert re.findall(r"^== \[1/1\] (.*)$", output, re.M) == ["vlact-head-transfer configs/studies/demo.yaml"]
    out = demo / "outputs/demo/study"
    names = ["pretrain-oft+pi+gr00t", *(f"{kind}-{row}-{head}" for row in ("scratch", "oft+pi+gr00t")
                                        for head in ("oft", "pi") for kind in ("finetune", "eval"))]
    assert sorted(re.findall(r"start cell (\S+)", output)) == sorted(names)  # shared pre-training: once
    results = json.loads((out / "results.json").read_text())
    entries = {(e["row"], e["head"]): e for e in results["entries"]}
    assert set(entries) == {(row, head) for row in ("scratch", "oft+pi+gr00t") for head in ("oft", "pi")}
    for (row, head), entry in entries.items():
        info = json.loads((out / "cells" / f"eval-{row}-{head}" / "eval" / "eval_info.json").read_text())
        assert entry["success"] == info["overall"]["pc_success"]
        log = (out / "cells" / f"finetune-{row}-{head}" / "log.txt").read_text()
        logged = re.findall(rf"held-out: \d+ frames, .*l1_{head}=([0-9.e-]+)", log)
        assert entry["held_out_l1"] == pytest.approx(float(logged[-1])) and entry["held_out_l1"] > 0
        if row != "scratch":
            base = entries[("scratch", head)]
            assert entry["held_out_l1_delta"] == pytest.approx(entry["held_out_l1"] - base["held_out_l1"])
            assert entry["success_delta"] == pytest.approx(entry["success"] - base["success"])
    tuned = json.loads((out / "cells" / "finetune-oft+pi+gr00t-pi" / "done.json").read_text())["command"]
    assert f"--policy.path={out.resolve()}/cells/pretrain-oft+pi+gr00t/train/checkpoints/last/pretrained_model" in tuned
    table = (out / "results.md").read_text()
    assert "| pre-training heads | oft | pi |" in table and "## success rate (%)" in table and "| oft+pi+gr00t |" in table
    assert (out / "heatmap.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def serving_commands() -> list[list[str]]:
    """The two commands of "## Serving a trained policy", as the shell splits them: the server's, the client's."""
    section = README.split("## Serving a trained policy")[1].split("\n## ")[0]
    inline = [shlex.split(c) for c in re.findall(r"`([^`]+)`", section.replace("\n", " "))]
    server = [c for c in inline if c[0] == "vlact-policy-server" and len(c) > 1]  # the command, not its name
    client = [c for c in inline if c[:3] == ["python", "-m", "lerobot.async_inference.robot_client"]]
    assert len(server) == 1 and len(client) == 1, (server, client)
    return [server[0], client[0]]


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_readme_serving_commands_run_as_written(tmp_path):
    import socket
    import time

    server, client = serving_commands()
    port = int(next(a for a in server if a.startswith("--port=")).split("=")[1])
    assert f"--server_address=127.0.0.1:{port}" in client and "--policy_type=vlact" in client
    bin_dir = Path(sys.executable).parent
    process = subprocess.Popen([str(bin_dir / server[0]), *server[1:]], env=ENV, cwd=tmp_path,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while True:  # the server listens on the README's port
            assert process.poll() is None, process.stdout.read()[-4000:]
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "vlact-policy-server did not listen within 120 s"
                time.sleep(0.5)
        # The stock client parses every flag (vlact included) and stops only where it builds the SO-101 arm,
        # which this machine has neither the arm nor its motor SDK for.
        result = subprocess.run([sys.executable, *client[1:]], env=ENV, cwd=tmp_path, capture_output=True, text=True,
                                timeout=300)
        output = result.stdout + result.stderr
        assert result.returncode != 0
        assert "Couldn't instantiate" not in output and "error: unrecognized" not in output, output[-4000:]
        assert "so_follower.py" in output and ("feetech" in output or "/dev/ttyACM0" in output), output[-4000:]
        assert process.poll() is None  # still serving
    finally:
        stop_process(process)
