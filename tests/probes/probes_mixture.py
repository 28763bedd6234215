"""Probes of vlact-build-mixture: atomic builds, checked before writing (item 5), and its files' parse
errors (7)."""

from __future__ import annotations

import shutil
import signal

from probe_checks import Interrupt, episode_saved, files_exist, frames_written
from probe_commands import ARM_KINDS, Scratch, checkpoints, drop_mixture_table, train
from probe_fixtures import Fixtures, cli
from probe_runner import Probe


def mixture_probes(fx: Fixtures, sc: Scratch) -> list[Probe]:
    """Items 5 and 7 (the mixture file and the embodiment files it names)."""
    s, runs, inputs, out, mixture, partial = fx.scratch, sc.runs, sc.inputs, sc.out, sc.mixture, sc.partial
    found: list[Probe] = []
    add = found.append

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
    return found
