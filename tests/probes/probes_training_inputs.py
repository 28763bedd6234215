"""Probes of what lerobot-train is given: non-finite data (item 1), every VLActConfig check (2), and the
inputs that used to train silently (6)."""

from __future__ import annotations

from probe_checks import finite_training
from probe_commands import Scratch, checkpoints, train
from probe_fixtures import Fixtures, cli
from probe_runner import Probe


def training_input_probes(fx: Fixtures, sc: Scratch) -> list[Probe]:
    """Items 1, 2 and 6."""
    s, out, mixture, partial = fx.scratch, sc.out, sc.mixture, sc.partial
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
    return found
