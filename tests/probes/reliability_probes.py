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
import os
import shlex
import shutil
import signal
import sys
import time
from pathlib import Path

import torch

from probe_checks import (Interrupt, episode_saved, files_exist, finite_training, frames_written, same_png,
                          torchcodec_control)
from probe_fixtures import REPO, SMALL_POLICY, TRAIN_LOOP, Fixtures, cli, make_fixtures, write_yaml
from probe_report import report
from probes_first_hour import first_hour_probes
from probe_runner import Probe, run_probe

ARM_KINDS = "[eef, eef, eef, eef, eef, eef, gripper]"
EVAL_LIBERO = ["--env.type=libero", "--env.task=libero_object", "--env.task_ids=[0]", "--env.observation_height=64",
               "--env.observation_width=64", "--env.episode_length=8", "--eval.n_episodes=1", "--eval.batch_size=1"]


def drop_mixture_table(root: Path) -> None:
    """A mixture as an older build's edited copy: no meta/vlact_mixture.json, no table in meta/info.json."""
    (root / "meta" / "vlact_mixture.json").unlink()
    info = json.loads((root / "meta" / "info.json").read_text())
    del info["features"]["observation.vlact_embodiment"]["vlact_embodiments"]
    (root / "meta" / "info.json").write_text(json.dumps(info))


def train(fx: Fixtures, data: Path, out: Path, *extra: str, vlm: Path | None = None) -> list[str]:
    """lerobot-train from scratch on `data`, small sizes, one step; `extra` flags win (given last)."""
    return [cli("lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={vlm or fx.tiny}", *SMALL_POLICY,
            *dataset(data), f"--output_dir={out}", *TRAIN_LOOP, *extra]


def dataset(data: Path) -> list[str]:
    return [f"--dataset.repo_id=local/{data.name}", f"--dataset.root={data}"]


def checkpoints(out: Path) -> Path:
    return out / "checkpoints"


# ---------------------------------------------------------------- the probes


def probes(fx: Fixtures) -> list[Probe]:
    s = fx.scratch
    runs, inputs, elsewhere = s / "runs", s / "inputs", s / "elsewhere"
    for folder in (runs, inputs, elsewhere):
        folder.mkdir(exist_ok=True)
    out = lambda name: runs / name  # noqa: E731
    yaml_file = lambda name, data: write_yaml(inputs / f"{name}.yaml", data)  # noqa: E731

    def mixture(name: str, change, libero: Path | None = None) -> tuple[Path, Path]:
        """A mixture file for root runs/<name>, changed by `change(spec)`; (file, root)."""
        root = runs / name
        data = fx.mixture_spec(root, libero)
        change(data)
        return yaml_file(name, data), root

    def partial(root: Path) -> Path:
        return root.parent / f".{root.name}.vlact-partial"

    found: list[Probe] = []
    add = found.append

    # 1. NaN actions (and inf state) in a native dataset
    for head in ("oft", "pi"):
        add(Probe(f"nan_actions_{head}", "1", f"LIBERO-shaped dataset, episode 1 frames 0-3 hold a NaN action dim; "
                  f"`--policy.heads=[{head}]`", train(fx, fx.nan, out(f"nan_{head}"), f"--policy.heads=[{head}]"),
                  expect=(str(fx.nan), "'action'", "NaN", "episode 1 frame 0", "finite", "--policy.nan_actions=mask"),
                  absent=(checkpoints(out(f"nan_{head}")),)))
    add(Probe("nan_actions_mask", "1", "the same dataset with `--policy.nan_actions=mask --policy.heads=[oft,pi]` "
              "(must train on finite losses and report the 4 masked frames)",
              train(fx, fx.nan, out("nan_mask"), "--policy.nan_actions=mask", "--policy.heads=[oft,pi]"), works=True,
              after=finite_training(out("nan_mask"), 4), show=r"\bloss:"))
    add(Probe("diverging_run", "1", "finite data, `--policy.optimizer_lr=1e30 --policy.optimizer_lr_backbone=1e30 "
              "--steps=3 --save_freq=3`: the weights blow up after step 1 (must stop, naming the step and the losses, "
              "and write no checkpoint)",
              train(fx, fx.libero, out("diverging"), "--policy.optimizer_lr=1e30",
                    "--policy.optimizer_lr_backbone=1e30", "--policy.scheduler_warmup_steps=1", "--steps=3",
                    "--save_freq=3"),
              expect=("non-finite loss", "step 2", "loss_oft"), absent=(checkpoints(out("diverging")),)))
    add(Probe("inf_state", "own", "LIBERO-shaped dataset, episode 0 frame 5 has `observation.state[3] = inf`",
              train(fx, fx.inf_state, out("inf_state")),
              expect=(str(fx.inf_state), "'observation.state'", ("NaN", "inf"), "episode 0 frame 5"),
              absent=(checkpoints(out("inf_state")),)))

    # 2. every VLActConfig check on the command line
    config_checks = [
        ("heads_unknown", "2", ["--policy.heads=[oft,fast]"], "--policy.heads", "['oft', 'fast']"),
        ("chunk_size_0", "2", ["--policy.chunk_size=0"], "--policy.chunk_size", "found 0"),
        ("n_action_steps_above_chunk", "2", ["--policy.chunk_size=4", "--policy.n_action_steps=5"],
         "--policy.n_action_steps", "found 5"),
        ("image_size_0", "2", ["--policy.image_size=[0,0]"], "--policy.image_size", "(0, 0)"),
        ("inference_head_not_in_heads", "2", ["--policy.heads=[oft]", "--policy.inference_head=pi"],
         "--policy.inference_head", "'pi'"),
        ("dtype_bad", "2", ["--policy.dtype=fp8"], "--policy.dtype", "'fp8'"),
        ("nan_actions_bad", "2", ["--policy.nan_actions=ignore"], "--policy.nan_actions", "'ignore'"),
        ("image_size_not_32", "own", ["--policy.image_size=[100,100]"], "--policy.image_size", "(100, 100)"),
        ("head_loss_weights_unknown", "own", ["--policy.heads=[oft]", "--policy.head_loss_weights={gr00t: 2.0}"],
         "--policy.head_loss_weights", "gr00t"),
        ("freeze_llm_layers_fractional_count", "own", ["--policy.freeze_llm_layers=2.5"], "--policy.freeze_llm_layers",
         "2.5"),
        ("caption_loss_weight_negative", "own", ["--policy.caption_loss_weight=-1"], "--policy.caption_loss_weight",
         "-1"),
    ]
    for name, item, flags, field, value in config_checks:
        add(Probe(name, item, f"`{' '.join(flags)}`", train(fx, fx.libero, out(name), *flags),
                  expect=(field, "expected", value), forbid=("Couldn't instantiate",),
                  absent=(checkpoints(out(name)),)))
    add(Probe("embodiment_unknown", "own", "`--policy.action_layout=true --policy.embodiment=ur5`",
              train(fx, fx.libero, out("embodiment_unknown"), "--policy.action_layout=true", "--policy.embodiment=ur5"),
              expect=("--policy.embodiment", "'ur5'", "franka_libero"),
              absent=(checkpoints(out("embodiment_unknown")),)))
    missing_vlm = s / "no_such_backbone"
    add(Probe("vlm_folder_missing", "own", "`--policy.vlm_name_or_path=<a folder that does not exist>`",
              train(fx, fx.libero, out("vlm_missing"), vlm=missing_vlm),
              expect=("--policy.vlm_name_or_path", str(missing_vlm)),
              absent=(missing_vlm, checkpoints(out("vlm_missing")))))

    # 6. silent acceptances
    add(Probe("embodiment_loss_weights_typo", "6", "lerobot-train on the mixture with "
              "`--policy.embodiment_loss_weights='{frankaa: 8.0, agilex: 1.0}'`",
              train(fx, fx.mixture, out("weights_typo"),
                    "--policy.embodiment_loss_weights={frankaa: 8.0, agilex: 1.0}"),
              expect=("embodiment_loss_weights", "frankaa", "franka_libero"),
              absent=(checkpoints(out("weights_typo")),)))

    def keeps_nothing(d):
        d["sources"][0].update(units=[1.0] * 7, max_discard=1.0)  # LIBERO commands read as metres per step
    spec, root = mixture("mix_keeps_nothing", keeps_nothing)
    add(Probe("mixture_source_keeps_no_frame", "6", "mixture file whose `sources[0]` (LIBERO) declares "
              "`units: [1.0]*7` and `max_discard: 1.0`: every frame fails the speed rule",
              [cli("vlact-build-mixture"), str(spec)],
              expect=("sources[0]", "keeps 0 of", "eef_velocity"), absent=(root, partial(root))))

    # 5. mixture builds: atomic, checked before writing
    for name, ready, when in (("mixture_sigint", frames_written, "while it writes its first frames"),
                              ("mixture_sigint_late", episode_saved, "once its first episode is saved")):
        spec, root = mixture(name, lambda d: None, libero=fx.libero_long)
        interrupt = Interrupt(spec, partial(root), signal.SIGINT, ready)
        add(Probe(name, "5", f"vlact-build-mixture (2 x 60 LIBERO + 2 x 12 AgileX frames) interrupted with SIGINT "
                  f"(Ctrl-C) {when}", interrupt, absent=(root, partial(root)), after=interrupt.check,
                  show=r"^\[(no )?signal"))
        add(Probe(f"{name}_rerun", "5", "the same command again (must build)", [cli("vlact-build-mixture"), str(spec)],
                  works=True, show="^embodiments:", absent=(partial(root),),
                  after=files_exist(root / "meta" / "vlact_mixture.json")))
    kill_spec, kill_root = mixture("mix_killed", lambda d: None, libero=fx.libero_long)
    sigkill = Interrupt(kill_spec, partial(kill_root), signal.SIGKILL, frames_written)
    add(Probe("mixture_sigkill", "own", "vlact-build-mixture killed with SIGKILL while it writes frames (no cleanup "
              "can run; nothing may appear under the root's name)", sigkill, absent=(kill_root,), after=sigkill.check,
              show=r"^\[(no )?signal"))
    add(Probe("mixture_rerun_after_sigkill", "own", "the same command again (must build, clearing the killed build's "
              "hidden partial folder)", [cli("vlact-build-mixture"), str(kill_spec)], works=True, show="^embodiments:",
              absent=(partial(kill_root),), after=files_exist(kill_root / "meta" / "vlact_mixture.json")))
    spec, root = mixture("mix_image_size_0", lambda d: d.update(image_size=[0, 0]))
    add(Probe("mixture_image_size_0", "5", "mixture file with `image_size: [0, 0]`",
              [cli("vlact-build-mixture"), str(spec)],
              expect=(str(spec), "image_size", "expected", "[0, 0]"), absent=(root, partial(root))))
    missing_source = s / "no_such_dataset"
    spec, root = mixture("mix_missing_source", lambda d: d["sources"][1].update(root=str(missing_source)))
    add(Probe("mixture_source_root_missing", "5", "mixture file whose `sources[1].root` does not exist",
              [cli("vlact-build-mixture"), str(spec)], expect=("sources[1].root", str(missing_source), "expected"),
              absent=(missing_source, root, partial(root))))
    add(Probe("mixture_existing_root", "own", "mixture file whose root is the mixture built before",
              [cli("vlact-build-mixture"), str(s / "mixture.yaml")], expect=(str(fx.mixture), "already exists"),
              unchanged=(fx.mixture,)))
    broken_mixture = s / "mixture_without_metadata"
    add(Probe("mixture_without_metadata", "5", "lerobot-train on a copy of the mixture without "
              "`meta/vlact_mixture.json` and without the table in `meta/info.json` (what an interrupted build "
              "used to leave; an edited copy of an older build)",
              train(fx, broken_mixture, out("mixture_without_metadata")),
              before=lambda: (shutil.copytree(fx.mixture, broken_mixture), drop_mixture_table(broken_mixture)),
              expect=(str(broken_mixture), "vlact_mixture.json"),
              absent=(checkpoints(out("mixture_without_metadata")),)))

    # 7. parse and load errors name their file
    spec, root = mixture("mix_no_root", lambda d: d.pop("root"))
    add(Probe("mixture_without_root", "7", "mixture file without `root:`", [cli("vlact-build-mixture"), str(spec)],
              expect=(str(spec), "'root'", "expected", ("found None", "found none")), absent=(root, partial(root))))
    spec, root = mixture("mix_no_embodiment", lambda d: d["sources"][0].pop("embodiment"))
    add(Probe("mixture_source_without_embodiment", "7", "mixture file whose `sources[0]` has no `embodiment:`",
              [cli("vlact-build-mixture"), str(spec)], expect=(str(spec), "sources[0].embodiment", "expected"),
              forbid=("--policy.embodiment",), absent=(root, partial(root))))
    spec, root = mixture("mix_gripper_range", lambda d: d["sources"][0].update(gripper_range=[1.0]))
    add(Probe("mixture_gripper_range_short", "7", "mixture file with `sources[0].gripper_range: [1.0]`",
              [cli("vlact-build-mixture"), str(spec)],
              expect=(str(spec), "sources[0]", "gripper_range", "expected", ("[1.0]", "(1.0,)")),
              absent=(root, partial(root))))
    broken_embodiment = inputs / "broken_arm.yaml"
    broken_embodiment.write_text(f"name: arm\nslots: [12, 13, 14, 15, 16, 17, 18\nkinds: {ARM_KINDS}\n")
    spec, root = mixture("mix_broken_embodiment", lambda d: d["sources"][0].update(embodiment=str(broken_embodiment)))
    add(Probe("embodiment_yaml_broken_mixture", "7", "mixture source whose embodiment file is broken YAML "
              "(a `]` missing)",
              [cli("vlact-build-mixture"), str(spec)], expect=(str(broken_embodiment), ("YAML", "yaml"), "line"),
              absent=(root, partial(root))))
    add(Probe("embodiment_yaml_broken_train", "7",
              "`--policy.action_layout=true --policy.embodiment=<the broken YAML>`",
              train(fx, fx.libero, out("broken_embodiment"), "--policy.action_layout=true",
                    f"--policy.embodiment={broken_embodiment}"),
              expect=("--policy.embodiment", str(broken_embodiment), "line"),
              absent=(checkpoints(out("broken_embodiment")),)))
    partial_embodiment = inputs / "misspelt_arm.yaml"
    partial_embodiment.write_text(f"name: arm\nslots: [12, 13, 14, 15, 16, 17, 18]\nkind: {ARM_KINDS}\n")
    spec, root = mixture("mix_misspelt_embodiment",
                         lambda d: d["sources"][0].update(embodiment=str(partial_embodiment)))
    add(Probe("embodiment_yaml_misspelt_field", "own", "mixture source whose embodiment file says `kind:` for `kinds:`",
              [cli("vlact-build-mixture"), str(spec)], expect=(str(partial_embodiment), "'kinds'", "'kind'"),
              absent=(root, partial(root))))
    spec, root = mixture("mix_ur5", lambda d: d["sources"][0].update(embodiment="ur5"))
    add(Probe("mixture_unknown_embodiment", "own", "mixture file with `sources[0].embodiment: ur5`",
              [cli("vlact-build-mixture"), str(spec)], expect=("sources[0].embodiment", "'ur5'", "franka_libero"),
              absent=(root, partial(root))))
    spec, root = mixture("mix_action_dim", lambda d: d["sources"][1].update(embodiment="franka"))
    add(Probe("mixture_action_dim_mismatch", "own", "mixture file declaring the AgileX source (14-dim actions) "
              "`embodiment: franka` (7-dim)", [cli("vlact-build-mixture"), str(spec)],
              expect=("sources[1]", "7-dim", "14-dim"), absent=(root, partial(root))))
    spec, root = mixture("mix_camera", lambda d: d["sources"][0]["cameras"].update(
        {"observation.images.top": d["sources"][0]["cameras"].pop("observation.images.image")}))
    add(Probe("mixture_camera_not_in_dataset", "own", "mixture file mapping camera `observation.images.top`, which "
              "the LIBERO source does not have", [cli("vlact-build-mixture"), str(spec)],
              expect=("sources[0]", "observation.images.top", "observation.images.image2"),
              absent=(root, partial(root))))
    not_yaml = inputs / "not_yaml.yaml"
    not_yaml.write_text("repo_id: local/m\nroot: " + str(runs / "mix_not_yaml") + "\nsources: [\n  {root: x\n")
    add(Probe("mixture_yaml_invalid", "own", "mixture file that is not valid YAML (a `]` missing)",
              [cli("vlact-build-mixture"), str(not_yaml)], expect=(str(not_yaml), "line"),
              absent=(runs / "mix_not_yaml",)))

    captions_cut = inputs / "captions_cut" / "captions.json"
    captions_cut.parent.mkdir()
    for image in fx.captions.parent.glob("*.png"):
        shutil.copy(image, captions_cut.parent)
    text = fx.captions.read_text()
    captions_cut.write_text(text[: text.index("a robot arm opens") + 8])  # cut inside sample 1
    add(Probe("caption_json_broken", "7", "`--policy.caption_data=captions.json`, the file cut off inside sample 1",
              train(fx, fx.libero, out("caption_json"), f"--policy.caption_data={captions_cut}"),
              expect=(str(captions_cut), "sample 1", "expected"), absent=(checkpoints(out("caption_json")),)))
    captions_bad = inputs / "captions_bad_image" / "captions.json"
    shutil.copytree(fx.captions.parent, captions_bad.parent)
    (captions_bad.parent / "img2.png").write_bytes(b"not an image\n")
    add(Probe("caption_image_invalid", "7", "`--policy.caption_data=captions.json` whose sample 2 image `img2.png` "
              "holds text bytes (one loader worker; caught when drawn)",
              train(fx, fx.libero, out("caption_image"), f"--policy.caption_data={captions_bad}",
                    "--policy.caption_batch_size=4", "--policy.caption_num_workers=1"),
              expect=(str(captions_bad), "sample 2", "img2.png"), absent=(checkpoints(out("caption_image")),)))
    missing_captions = inputs / "no_such_captions.json"
    add(Probe("caption_data_missing", "own", "`--policy.caption_data=<a file that does not exist>`",
              train(fx, fx.libero, out("caption_missing"), f"--policy.caption_data={missing_captions}"),
              expect=("caption_data", str(missing_captions)),
              absent=(checkpoints(out("caption_missing")), missing_captions)))

    truncated = inputs / "truncated_checkpoint"
    weights = truncated / "model.safetensors"

    def truncate():
        shutil.copytree(fx.checkpoint, truncated)
        weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    add(Probe("checkpoint_weights_truncated", "7", "`lerobot-train --policy.path=<a checkpoint copy whose "
              "model.safetensors is cut to half>` (an interrupted copy)",
              [cli("lerobot-train"), f"--policy.path={truncated}", "--policy.device=cpu", "--policy.push_to_hub=false",
               "--dataset.repo_id=local/libero", f"--dataset.root={fx.libero}", f"--output_dir={out('truncated')}",
               *TRAIN_LOOP], before=truncate,
              expect=(str(weights), "expected", ("truncated", "corrupt")), unchanged=(truncated,),
              absent=(checkpoints(out("truncated")),)))
    no_tokenizer = inputs / "checkpoint_without_tokenizer"
    add(Probe("checkpoint_backbone_files_incomplete", "own", "lerobot-eval (LIBERO) of a checkpoint copy whose "
              "`backbone_files/tokenizer.json` was deleted",
              [cli("lerobot-eval"), f"--policy.path={no_tokenizer}", "--policy.device=cpu", *EVAL_LIBERO,
               f"--output_dir={out('eval_no_tokenizer')}"],
              before=lambda: (shutil.copytree(fx.checkpoint, no_tokenizer),
                              (no_tokenizer / "backbone_files" / "tokenizer.json").unlink()),
              expect=(str(no_tokenizer / "backbone_files"), "tokenizer.json", "expected"), unchanged=(no_tokenizer,)))

    random_file = inputs / "random" / "steps_10_pytorch_model.pt"
    random_file.parent.mkdir()
    random_file.write_bytes(os.urandom(4096))
    add(Probe("importer_random_file", "7", "vlact-import-starvla given 4 KiB of random bytes named "
              "`steps_10_pytorch_model.pt`", [cli("vlact-import-starvla"), str(random_file), str(out("import_random"))],
              expect=(str(random_file), "expected", "starVLA checkpoint"), forbid=("weights_only",),
              absent=(out("import_random"),)))
    pickled = inputs / "pickled" / "steps_10_pytorch_model.pt"
    pickled.parent.mkdir()
    torch.save(argparse.Namespace(lr=1e-4), pickled)
    add(Probe("importer_pickled_object", "own", "vlact-import-starvla given a `torch.save` of a Python object "
              "(an argparse.Namespace), not a state dict", [cli("vlact-import-starvla"), str(pickled),
                                                            str(out("import_pickled"))],
              expect=(str(pickled), "expected", "starVLA checkpoint"), forbid=("weights_only",),
              absent=(out("import_pickled"),)))
    head_only = inputs / "head_only" / "steps_10_pytorch_model.pt"
    head_only.parent.mkdir()
    torch.save({"action_model.model.fc2.weight": torch.zeros(7, 8)}, head_only)
    add(Probe("importer_no_backbone_keys", "own", "vlact-import-starvla given a state dict holding only "
              "`action_model.*` keys", [cli("vlact-import-starvla"), str(head_only), str(out("import_head_only")),
                                        f"--vlm={fx.tiny}"],
              expect=(str(head_only), "qwen_vl_interface.model.", "found none"), absent=(out("import_head_only"),)))

    # 4. no tool writes into a folder holding a model or a dataset
    add(Probe("importer_into_checkpoint", "4", "vlact-import-starvla of a valid starVLA run into the folder of "
              "a trained checkpoint", [cli("vlact-import-starvla"), str(fx.starvla), str(fx.checkpoint)],
              expect=(str(fx.checkpoint), "expected", "found", "--overwrite"), unchanged=(fx.checkpoint,)))
    imported = out("imported")
    add(Probe("importer_new_folder", "own", "the same import into a new folder (must work: the starVLA run above "
              "is valid)", [cli("vlact-import-starvla"), str(fx.starvla), str(imported)], works=True, show="^imported",
              after=files_exist(imported / "model.safetensors", imported / "config.json",
                                imported / "backbone_files" / "tokenizer.json")))
    user_model = inputs / "user_backbone"
    add(Probe("tiny_backbone_into_model", "own", "vlact-make-tiny-backbone into a folder holding someone's backbone "
              "(a copy of the tiny one plus their notes.md)", [cli("vlact-make-tiny-backbone"), str(user_model)],
              before=lambda: (shutil.copytree(fx.tiny, user_model), (user_model / "notes.md").write_text("mine\n")),
              expect=(str(user_model), "notes.md", "--overwrite"), unchanged=(user_model,)))
    add(Probe("record_demo_into_dataset", "own", "vlact-record-libero-demo into an existing dataset folder",
              [cli("vlact-record-libero-demo"), str(fx.libero), "--episodes", "1", "--max-steps", "4"],
              expect=(str(fx.libero), "--overwrite"), unchanged=(fx.libero,)))

    # 8. the torchcodec traceback
    add(Probe("torchcodec_traceback", "8", "lerobot-train, 1 step on the AgileX-shaped video dataset, on this machine "
              "(torchcodec installed, FFmpeg's shared libraries absent): must train with no traceback",
              train(fx, fx.agilex, out("video")), works=True, forbid=("Traceback", "libtorchcodec"), show="torchcodec",
              after=torchcodec_control))

    # own: cameras, resume, tools
    add(Probe("eval_rename_map_wrong_target", "own", "lerobot-eval (LIBERO) of the checkpoint with "
              "`--rename_map='{\"observation.images.image\": \"observation.images.cam0\"}'`, a camera the policy does "
              "not read", [cli("lerobot-eval"), f"--policy.path={fx.checkpoint}", "--policy.device=cpu",
                          '--rename_map={"observation.images.image": "observation.images.cam0"}', *EVAL_LIBERO,
                          f"--output_dir={out('eval_rename')}"],
              expect=("observation.images.image", "observation.images.cam0", "expected")))
    add(Probe("finetune_new_action_dim", "own", "`lerobot-train --policy.path=<the LIBERO checkpoint, 7-dim actions>` "
              "on a dataset with LIBERO's cameras and 14-dim actions, without --policy.reset_heads",
              finetune(fx, fx.libero_14d, out("finetune_14d")),
              expect=(str(fx.checkpoint), "(7,", "(14,"), absent=(checkpoints(out("finetune_14d")),)))
    add(Probe("finetune_other_cameras", "own", "`lerobot-train --policy.path=<the LIBERO checkpoint> "
              "--policy.reset_heads=true` on the AgileX dataset (cameras cam_high, cam_left_wrist, cam_right_wrist), "
              "no --rename_map (LeRobot's own feature check)",
              finetune(fx, fx.agilex, out("finetune_agilex"), "--policy.reset_heads=true"),
              expect=("observation.images.cam_high", "observation.images.image"),
              absent=(checkpoints(out("finetune_agilex")),)))
    missing_run = s / "no_such_run" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    add(Probe("resume_missing_checkpoint", "own", "`lerobot-train --resume=true --config_path=<a train_config.json "
              "that does not exist>` (LeRobot's own path)",
              [cli("lerobot-train"), "--resume=true", f"--config_path={missing_run}"],
              expect=(str(missing_run),), absent=(s / "no_such_run",)))
    resume_copy = s / "run_without_weights"
    resume_config = resume_copy / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    add(Probe("resume_weights_deleted", "own", "`lerobot-train --resume=true` from a copy of the run whose "
              "checkpoint lost `model.safetensors`",
              [cli("lerobot-train"), "--resume=true", f"--config_path={resume_config}", f"--output_dir={resume_copy}"],
              before=lambda: (shutil.copytree(fx.work / "run", resume_copy),
                              (resume_config.parent / "model.safetensors").unlink()),
              expect=("model.safetensors", str(resume_copy)), unchanged=(resume_copy,)))
    add(Probe("plot_episode_out_of_range", "own", "vlact-plot-actions `--episode=5` on a 2-episode dataset",
              [cli("vlact-plot-actions"), f"--policy.path={fx.checkpoint}", "--dataset.repo_id=local/libero",
               f"--dataset.root={fx.libero}", "--episode=5", f"--output={out('plot5.png')}"],
              expect=("--episode", "found 5", "0..1"), absent=(out("plot5.png"),)))
    missing_dataset = s / "no_such_local_dataset"
    add(Probe("dataset_root_missing", "own", "lerobot-train `--dataset.root=<a folder that does not exist>` "
              "(offline; LeRobot's own path)", train(fx, missing_dataset, out("dataset_missing")),
              expect=(str(missing_dataset),), absent=(missing_dataset, checkpoints(out("dataset_missing")))))

    found += first_hour_probes(fx, runs, inputs, elsewhere)  # issue 19, items 19.1-19.7
    # 3. self-contained checkpoints (last: the backbone folder is deleted here)
    add(Probe("checkpoint_other_cwd", "3", "vlact-plot-actions of the checkpoint (trained with "
              "`--policy.vlm_name_or_path=my_backbone`, relative) from another working directory: must predict "
              "what it predicts in the training directory", plot(fx, fx.checkpoint, elsewhere / "other_cwd.png"),
              cwd=elsewhere, works=True, show="^wrote", after=same_png(elsewhere / "other_cwd.png", fx.reference_png)))
    add(Probe("eval_other_cwd", "3", "lerobot-eval (1 LIBERO episode) of the checkpoint from another working directory",
              [cli("lerobot-eval"), f"--policy.path={fx.checkpoint}", "--policy.device=cpu", *EVAL_LIBERO,
               f"--output_dir={elsewhere / 'eval'}"], cwd=elsewhere, works=True, show="'pc_success'",
              after=files_exist(elsewhere / "eval" / "eval_info.json")))
    moved = s / "robot_computer" / "policy"

    def delete_backbone_and_move():
        shutil.rmtree(fx.work / "my_backbone")
        shutil.copytree(fx.checkpoint, moved)
    add(Probe("checkpoint_backbone_deleted_moved", "3", "`my_backbone/` deleted, the checkpoint copied to another "
              "folder; vlact-plot-actions from a third directory: must predict the same",
              plot(fx, moved, elsewhere / "moved.png"), cwd=elsewhere, before=delete_backbone_and_move, works=True,
              show="^wrote",
              after=same_png(elsewhere / "moved.png", fx.reference_png)))
    return found


def finetune(fx: Fixtures, data: Path, out: Path, *extra: str) -> list[str]:
    return [cli("lerobot-train"), f"--policy.path={fx.checkpoint}", "--policy.device=cpu", "--policy.push_to_hub=false",
            *dataset(data), f"--output_dir={out}", *TRAIN_LOOP, *extra]


def plot(fx: Fixtures, policy: Path, png: Path) -> list[str]:
    return [cli("vlact-plot-actions"), f"--policy.path={policy}", "--dataset.repo_id=local/libero",
            f"--dataset.root={fx.libero}", "--episode=1", f"--output={png}"]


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
