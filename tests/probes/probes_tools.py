"""Probes of the console tools around training: the torchcodec traceback (item 8), cameras, resume, the
plotter (own), and self-contained checkpoints (3, run last: they delete the backbone folder)."""

from __future__ import annotations

import shutil

from probe_checks import files_exist, same_png, torchcodec_control
from probe_commands import EVAL_LIBERO, Scratch, checkpoints, finetune, plot, train
from probe_fixtures import Fixtures, cli
from probe_runner import Probe


def tool_probes(fx: Fixtures, sc: Scratch) -> list[Probe]:
    """Item 8 and the tools' own probes."""
    s, out = fx.scratch, sc.out
    found: list[Probe] = []
    add = found.append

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
    return found


def self_contained_probes(fx: Fixtures, sc: Scratch) -> list[Probe]:
    """Item 3: a checkpoint predicts the same from another directory, and after its backbone folder is deleted
    and the checkpoint moved (run last)."""
    s, elsewhere = fx.scratch, sc.elsewhere
    found: list[Probe] = []
    add = found.append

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
