"""`vlact-head-transfer STUDY.yaml`: the head-transfer matrix from stock commands, resumable, on SLURM too.
The README's 2 x 2 study with LIBERO evaluation runs in tests/test_readme.py."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from factories import BIN, ENV, run

from lerobot_vlact.study.cells import plan
from lerobot_vlact.study.spec import StudyError, load_study

REPO = Path(__file__).resolve().parents[1]

TINY = ["--steps=2", "--batch_size=2", "--num_workers=0", "--policy.device=cpu", "--policy.dtype=float32",
        "--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.oft_hidden_dim=64", "--policy.image_size=[32,32]"]
EVAL = ["--env.type=libero", "--env.task=libero_object", "--env.task_ids=[0]", "--env.observation_height=64",
        "--env.observation_width=64", "--env.episode_length=8", "--eval.n_episodes=1", "--eval.batch_size=1",
        "--policy.device=cpu"]


def study_file(tmp_path: Path, tiny_vlm: str, data: Path, head_sets, heads, eval_flags=None, **extra) -> Path:
    dataset = {"repo_id": "local/libero_demo", "root": str(data)}
    spec = {"output_dir": str(tmp_path / "study"), "backbone": tiny_vlm,
            "pretrain": {"dataset": dict(dataset), "head_sets": head_sets, "flags": TINY},
            "finetune": {"dataset": dict(dataset), "heads": heads, "eval_split": 0.5, "flags": TINY}, **extra}
    if eval_flags:
        spec["eval"] = eval_flags
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def started(output: str) -> list[str]:
    return re.findall(r"\[vlact-head-transfer\] start cell (\S+)", output)


@pytest.mark.parametrize(("change", "message"), [
    (lambda s: s["pretrain"]["head_sets"].append(["oft", "diffusion"]),
     r"pretrain.head_sets\[1\]: unknown head 'diffusion'; expected names among \['oft', 'pi', 'gr00t', 'fast'\]"),
    (lambda s: s["finetune"].update(heads=["fst"]), r"finetune.heads: unknown head 'fst'"),
    (lambda s: s["finetune"]["dataset"].update(root="/nonexistent/data"),
     r"finetune.dataset.root: expected a LeRobot dataset folder \(meta/info.json\), found none at /nonexistent/data"),
    (lambda s: s["finetune"].update(flags=["--batch_size=2"]), r"finetune.flags: expected --steps=N"),
    (lambda s: s.update(eval=["--env.type=metaworld"]),
     r"eval: --env.type=metaworld needs the simulator package 'metaworld', which is not installed"),
    (lambda s: s.update(eval=["--env.type=carla"]), r"eval: expected --env.type=<one of \[.*'libero'.*\]>, found 'carla'"),
    (lambda s: s.update(rename_map=["observation.images.image"]), r"rename_map: expected a mapping of camera keys"),
])
def test_a_bad_study_file_is_refused_before_any_training_naming_the_field(tiny_vlm, tmp_path, change, message):
    data = tmp_path / "data"
    (data / "meta").mkdir(parents=True)
    (data / "meta" / "info.json").write_text("{}")
    path = study_file(tmp_path, tiny_vlm, data, [[]], ["oft"])
    spec = yaml.safe_load(path.read_text())
    change(spec)
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(StudyError, match=message):
        load_study(path)


def test_a_study_file_that_is_not_yaml_is_refused_with_its_line_and_the_quoting_rule(tmp_path):
    path = tmp_path / "study.yaml"
    path.write_text("output_dir: out\npretrain:\n  flags: [--steps=3, --policy.image_size=[128,128]]\n")
    with pytest.raises(StudyError, match=r"study file .*study.yaml: expected YAML, found a syntax error \(.*line 3.*\); "
                                         r"a flag that holds brackets or commas, such as '--policy.image_size=\[128,128\]'"):
        load_study(path)


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_command_refuses_a_bad_study_file_before_it_writes_anything(tiny_vlm, tmp_path):
    data = tmp_path / "data"
    (data / "meta").mkdir(parents=True)
    (data / "meta" / "info.json").write_text("{}")
    path = study_file(tmp_path, tiny_vlm, data, [[], ["oft", "diffusion"]], ["oft"])
    result = subprocess.run([str(BIN / "vlact-head-transfer"), str(path)], env=ENV, capture_output=True, text=True)
    assert result.returncode != 0, result.stdout[-2000:]
    assert "vlact-head-transfer: pretrain.head_sets[1]: unknown head 'diffusion'" in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "study").exists()  # nothing ran, nothing was written


def test_the_benchmark_study_reads_what_its_script_records_and_plans_its_eight_cells(tmp_path, monkeypatch):
    """configs/studies/bench_libero_task0.yaml, its mixture and bench/head_transfer.sh agree (the
    benchmark itself takes about 80 minutes: docs/benchmarks.md)."""
    script = (REPO / "bench" / "head_transfer.sh").read_text()
    recorded = {f"outputs/bench_study/{name}" for name in re.findall(r"\$DATA/(\w+)", script)}
    mixture = yaml.safe_load((REPO / "configs" / "mixtures" / "bench_study.yaml").read_text())
    study_text = yaml.safe_load((REPO / "configs" / "studies" / "bench_libero_task0.yaml").read_text())
    assert {source["root"] for source in mixture["sources"]} <= recorded
    assert study_text["finetune"]["dataset"]["root"] in recorded
    assert study_text["pretrain"]["dataset"]["root"] == mixture["root"] and study_text["backbone"] in recorded
    monkeypatch.chdir(tmp_path)  # the study's paths are relative to where it runs
    for root in [*recorded, mixture["root"]]:
        (tmp_path / root / "meta").mkdir(parents=True, exist_ok=True)
        (tmp_path / root / "meta" / "info.json").write_text("{}")
    cells = {cell.name: cell for cell in plan(load_study(REPO / "configs" / "studies" / "bench_libero_task0.yaml"))}
    assert sorted(cells) == sorted(["pretrain-oft", "pretrain-oft+pi+gr00t", *(
        f"{kind}-{row}-oft" for kind in ("finetune", "eval") for row in ("scratch", "oft", "oft+pi+gr00t"))])
    assert "--steps=3000" in cells["pretrain-oft"].command and "--steps=1000" in cells["finetune-oft-oft"].command


def test_shared_pre_training_runs_once_and_every_cell_is_a_stock_command(tiny_vlm, tmp_path):
    data = tmp_path / "data"
    (data / "meta").mkdir(parents=True)
    (data / "meta" / "info.json").write_text("{}")
    cams = {"observation.images.image": "observation.images.cam0"}
    study = load_study(study_file(tmp_path, tiny_vlm, data, [[], ["oft"], ["oft", "fast"]], ["oft", "fast"], EVAL,
                                  rename_map=cams))
    cells = {cell.name: cell for cell in plan(study)}
    assert sorted(n for n in cells if n.startswith("pretrain-")) == ["pretrain-oft", "pretrain-oft+fast"]
    assert len([n for n in cells if n.startswith("finetune-")]) == len([n for n in cells if n.startswith("eval-")]) == 6
    tuned = cells["finetune-oft+fast-fast"]
    checkpoint = f"--policy.path={tmp_path}/study/cells/pretrain-oft+fast/train/checkpoints/last/pretrained_model"
    assert tuned.command[0] == str(BIN / "lerobot-train") and checkpoint in tuned.command
    assert {'--policy.heads=["fast"]', "--policy.reset_heads=true", "--dataset.eval_split=0.5", "--eval_steps=2",
            f"--policy.fast_tokenizer_path={tmp_path}/study/cells/tokenizer-finetune/fast_tokenizer"} <= set(tuned.command)
    assert tuned.after == ("pretrain-oft+fast", "tokenizer-finetune")
    scratch = cells["finetune-scratch-oft"].command
    assert "--policy.type=vlact" in scratch and f"--policy.vlm_name_or_path={tiny_vlm}" in scratch
    # the cameras are renamed for a pre-trained policy only (LeRobot refuses a rename map from scratch)
    rename = f"--rename_map={json.dumps(cams)}"
    assert rename in tuned.command and rename in cells["eval-oft+fast-fast"].command
    assert not any(f.startswith("--rename_map") for f in (*scratch, *cells["eval-scratch-oft"].command))
    assert cells["eval-oft-fast"].command[0] == str(BIN / "lerobot-eval")
    # the pre-training mixture's tokenizer sees its actions as they are; a robot's, normalised
    assert "--normalization=MEAN_STD" in cells["tokenizer-pretrain"].command


@pytest.mark.slow
@pytest.mark.subprocess
def test_a_killed_study_resumes_with_only_the_cells_it_had_not_finished(tiny_vlm, libero_demo, tmp_path):
    path = study_file(tmp_path, tiny_vlm, libero_demo, [[], ["oft"]], ["oft"])  # 3 cells, held-out error only
    cells = tmp_path / "study" / "cells"
    process = subprocess.Popen([str(BIN / "vlact-head-transfer"), str(path)], env=ENV, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 600
    while not list(cells.glob("*/done.json")) and process.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    finished = {p.parent.name: p.stat().st_mtime for p in cells.glob("*/done.json")}
    assert len(finished) == 1, finished
    output = run([str(BIN / "vlact-head-transfer"), str(path)])
    assert sorted(started(output)) == sorted({"pretrain-oft", "finetune-scratch-oft", "finetune-oft-oft"} - set(finished))
    assert {p.parent.name: p.stat().st_mtime for p in cells.glob("*/done.json") if p.parent.name in finished} == finished
    assert started(run([str(BIN / "vlact-head-transfer"), str(path)])) == []  # all done: nothing runs again
    changed = path.read_text().replace("eval_split: 0.5", "eval_split: 0.4")
    path.write_text(changed)
    result = subprocess.run([str(BIN / "vlact-head-transfer"), str(path)], env=ENV, capture_output=True, text=True)
    assert result.returncode != 0 and "holds a study run from another study file" in result.stderr


FAKE_SBATCH = """#!/bin/bash
# stand-in sbatch: keep the script and its arguments, hand out the next job id
n=$(( $(ls "$FAKE_SLURM_DIR"/job_*.sh 2>/dev/null | wc -l) + 1 ))
cp "${@: -1}" "$FAKE_SLURM_DIR/job_$n.sh"
echo "Submitted batch job $n"
"""
FAKE_SRUN = """#!/bin/bash
# stand-in srun: drop its options (--output and --error take a value), run the command here
while [[ $# -gt 0 && "$1" == -* ]]; do case "$1" in --output|--error) shift 2;; *) shift;; esac; done
exec "$@"
"""


@pytest.mark.slow
@pytest.mark.subprocess
def test_on_slurm_each_cell_is_a_job_after_the_jobs_it_reads(tiny_vlm, libero_demo, tmp_path):
    fake = tmp_path / "bin"
    fake.mkdir()
    for name, text in {"sbatch": FAKE_SBATCH, "srun": FAKE_SRUN}.items():
        (fake / name).write_text(text)
        (fake / name).chmod(0o755)
    path = study_file(tmp_path, tiny_vlm, libero_demo, [[], ["oft"]], ["oft"], slurm={"timeout_min": 30})
    env = {**ENV, "PATH": f"{fake}:{ENV['PATH']}", "FAKE_SLURM_DIR": str(tmp_path)}
    result = subprocess.run([str(BIN / "vlact-head-transfer"), str(path), "--launcher", "slurm"], env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    jobs = dict(re.findall(r"cell (\S+): SLURM job (\d+)", result.stdout))
    assert set(jobs) == {"pretrain-oft", "finetune-scratch-oft", "finetune-oft-oft"}
    scripts = {n: (tmp_path / f"job_{n}.sh").read_text() for n in range(1, len(jobs) + 2)}
    assert f"#SBATCH --dependency=afterok:{jobs['pretrain-oft']}" in scripts[int(jobs["finetune-oft-oft"])]
    assert "--dependency" not in scripts[int(jobs["finetune-scratch-oft"])]
    assert "#SBATCH --time=30" in scripts[1]
    assert "#SBATCH --dependency=afterany:1:2:3" in scripts[4]  # the results job, after every cell
    for n, script in scripts.items():  # the cluster runs them in submission order, as the dependencies allow
        body = script.replace("%j", str(n)).replace("%t", "0")
        job_env = {**env, "SLURM_JOB_ID": str(n), "SLURM_PROCID": "0", "SLURM_NTASKS": "1", "SLURM_LOCALID": "0",
                   "SLURM_NODEID": "0", "SLURM_JOB_NUM_NODES": "1", "SLURM_JOB_NODELIST": "localhost"}
        job = subprocess.run(["bash", "-c", body], env=job_env, capture_output=True, text=True, timeout=600)
        assert job.returncode == 0, (n, job.stdout[-2000:], job.stderr[-2000:])
    results = json.loads((tmp_path / "study" / "results.json").read_text())
    assert all(e["held_out_l1"] > 0 for e in results["entries"])
    again = subprocess.run([str(BIN / "vlact-head-transfer"), str(path), "--launcher", "slurm"], env=env,
                           capture_output=True, text=True, timeout=300)
    assert "cell " not in again.stdout.replace("results: SLURM job", "")  # every cell done: only the results job
