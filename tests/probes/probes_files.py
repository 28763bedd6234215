"""Probes of the files the tools load (item 7: captions, checkpoints, starVLA runs) and of the folders they
write into (4: no tool writes into a folder holding a model or a dataset)."""

from __future__ import annotations

import argparse
import os
import shutil

import torch

from probe_checks import files_exist
from probe_commands import EVAL_LIBERO, Scratch, checkpoints, train
from probe_fixtures import TRAIN_LOOP, Fixtures, cli
from probe_runner import Probe


def file_probes(fx: Fixtures, sc: Scratch) -> list[Probe]:
    """Items 7 (loaded files) and 4 (output folders)."""
    inputs, out = sc.inputs, sc.out
    found: list[Probe] = []
    add = found.append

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
    return found
