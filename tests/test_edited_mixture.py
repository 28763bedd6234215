"""A mixture edited by `lerobot-edit-dataset` (delete_episodes, split, merge) still trains.

LeRobot's tool writes a fresh `meta/` without `meta/vlact_mixture.json`; the embodiment table
travels in the embodiment column's entry of `meta/info.json` features. The mixture has two
LIBERO-like episodes (0, 1: franka_libero, id 0) and two AgileX-like ones (2, 3: agilex, id 1).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot_vlact.testing.datasets_like import agilex_like, libero_like
from factories import BIN, ENV, TINY_HEAD_FLAGS, edit_dataset, run, train_command

from lerobot_vlact.data.mixture.cli import build_mixture
from lerobot_vlact.data.mixture.format import (
    EMBODIMENT_COLUMN,
    TABLE_KEY,
    WEIGHT_COLUMN,
    metadata_path,
    read_mixture_metadata,
)
from lerobot_vlact.policies.vlact.dataset_checks import check_finite

CAMERAS = ["observation.images.cam0", "observation.images.cam1"]
EDIT = str(BIN / "lerobot-edit-dataset")
TABLE = ["franka_libero", "agilex"]


def spec(base: Path, root: Path) -> dict:
    libero = libero_like(base / "libero", tasks=("put the alphabet soup in the basket", "pick up the ketchup"),
                         steps=12)
    agilex = agilex_like(base / "agilex", tasks=("fold the towel", "stack the cups"), steps=12)
    sources = [
        {"root": str(libero), "embodiment": "franka_libero", "weight": 2.0,
         "cameras": dict(zip(["observation.images.image", "observation.images.image2"], CAMERAS))},
        {"root": str(agilex), "embodiment": "agilex", "weight": 1.0,
         "cameras": dict(zip(["observation.images.cam_high", "observation.images.cam_left_wrist"], CAMERAS))}]
    return {"repo_id": "local/mixture", "root": str(root), "image_size": [32, 32], "chunk_size": 4, "cameras": CAMERAS,
            "sources": sources}


@pytest.fixture(scope="module")
def mixture(tmp_path_factory):
    base = tmp_path_factory.mktemp("edited")
    build_mixture(spec(base, base / "mixture"))
    return base / "mixture"


def features(root: Path) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())["features"]


def column(root: Path, name: str) -> list[float]:
    values = pq.read_table(sorted((root / "data").glob("*/*.parquet"))).column(name).to_pylist()
    return np.asarray(values, dtype=float).reshape(-1).tolist()


def actions(root: Path) -> np.ndarray:
    return np.asarray(pq.read_table(sorted((root / "data").glob("*/*.parquet"))).column("action").to_pylist(), float)


def read(root: Path) -> dict | None:
    return read_mixture_metadata(root, features(root))


def train(tiny_vlm: str, repo_id: str, root: Path, out: Path) -> None:
    log = run(train_command(tiny_vlm, root, out, *TINY_HEAD_FLAGS, repo_id=repo_id, batch_size=4))
    last = log.split("step:2")[-1].split("\n")[0]
    assert "loss" in last and "nan" not in last, last


@pytest.mark.subprocess
@pytest.mark.slow
def test_delete_episodes_keeps_the_table_and_the_weights_and_the_copy_trains(mixture, tiny_vlm, tmp_path):
    out = tmp_path / "deleted"
    edit_dataset(["--repo_id=local/mixture", f"--root={mixture}", "--new_repo_id=local/deleted", f"--new_root={out}",
                  "--operation.type=delete_episodes", "--operation.episode_indices=[2, 3]"])
    assert not metadata_path(out).exists()  # LeRobot's tool does not carry the file
    meta = read(out)
    assert [e["name"] for e in meta["embodiments"]] == TABLE  # agilex stays in the table, with no frames
    assert meta["report"] is None and "original build" in meta["report_of"]
    assert column(out, EMBODIMENT_COLUMN) == [0.0] * 24
    assert column(out, WEIGHT_COLUMN) == column(mixture, WEIGHT_COLUMN)[:24]  # the weights as they were
    train(tiny_vlm, "local/deleted", out, tmp_path / "run")


@pytest.mark.subprocess
@pytest.mark.slow
def test_split_halves_and_their_merge_keep_the_table_and_train(mixture, tiny_vlm, tmp_path):
    edit_dataset(["--repo_id=local/mixture", f"--root={mixture}", f"--new_root={tmp_path / 'split'}",
                  "--operation.type=split", '--operation.splits={"train": [0, 2], "val": [1, 3]}'])
    train_root, val_root = tmp_path / "split" / "train", tmp_path / "split" / "val"
    for root in (train_root, val_root):
        assert not metadata_path(root).exists() and [e["name"] for e in read(root)["embodiments"]] == TABLE
        assert column(root, EMBODIMENT_COLUMN) == [0.0] * 12 + [1.0] * 12
    train(tiny_vlm, "local/mixture_train", train_root, tmp_path / "run_train")

    merged = tmp_path / "merged"
    edit_dataset(["--new_repo_id=local/merged", f"--new_root={merged}", "--operation.type=merge",
                  "--operation.repo_ids=['local/mixture_train', 'local/mixture_val']",
                  f"--operation.roots=['{train_root}', '{val_root}']"])
    assert [e["name"] for e in read(merged)["embodiments"]] == TABLE
    assert column(merged, EMBODIMENT_COLUMN) == [0.0] * 12 + [1.0] * 12 + [0.0] * 12 + [1.0] * 12
    weights = column(mixture, WEIGHT_COLUMN)
    assert column(merged, WEIGHT_COLUMN) == weights[:12] + weights[24:36] + weights[12:24] + weights[36:]
    # LeRobot's merge turns the NaN of unsupervised slots into null; the check says so and how to restore them
    nans = int(np.isnan(actions(mixture)).sum())  # franka rows: no joints; agilex rows: no end effector
    with pytest.raises(ValueError, match=rf"'action' holds {nans} null values .*lerobot-edit-dataset "
                                         r"--operation.type=merge.*python -m lerobot_vlact.data.mixture.nan_repair .*merged"):
        check_finite(merged, ["action"], ("action",))
    log = run([str(BIN / "python"), "-m", "lerobot_vlact.data.mixture.nan_repair", str(merged)])
    assert f"{nans} null values restored to NaN" in log
    original = actions(mixture)
    np.testing.assert_array_equal(actions(merged), np.concatenate([original[:12], original[24:36], original[12:24],
                                                                   original[36:]]))
    train(tiny_vlm, "local/merged", merged, tmp_path / "run_merged")


@pytest.mark.subprocess
@pytest.mark.slow
def test_a_merge_of_mixtures_with_different_tables_is_refused_naming_both(mixture, tmp_path):
    other = tmp_path / "other"  # the same mixture but for its table's order (as if built with the sources swapped)
    shutil.copytree(mixture, other)
    info = json.loads((other / "meta" / "info.json").read_text())
    info["features"][EMBODIMENT_COLUMN][TABLE_KEY].reverse()
    (other / "meta" / "info.json").write_text(json.dumps(info))
    merged = tmp_path / "merged"
    result = subprocess.run([EDIT, "--new_repo_id=local/merged", f"--new_root={merged}", "--operation.type=merge",
                              "--operation.repo_ids=['local/mixture', 'local/other']",
                              f"--operation.roots=['{mixture}', '{other}']"],
                            env=ENV, capture_output=True, text=True, timeout=600)
    output = result.stdout + result.stderr
    assert result.returncode != 0 and "Same features is expected" in output
    first, second = output.split("Same features is expected")[-1].split(TABLE_KEY)[1:]
    assert first.index("'name': 'agilex'") < first.index("'name': 'franka_libero'")  # LeRobot names 'other' first
    assert second.index("'name': 'franka_libero'") < second.index("'name': 'agilex'")
    assert not (merged / "data").exists()


def test_a_mixture_built_before_the_table_was_in_info_json_reads_its_file(mixture, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(mixture, old)
    info = json.loads((old / "meta" / "info.json").read_text())
    del info["features"][EMBODIMENT_COLUMN][TABLE_KEY]
    (old / "meta" / "info.json").write_text(json.dumps(info))
    meta = read(old)
    assert [e["name"] for e in meta["embodiments"]] == TABLE and "local/agilex" in meta["report"]


@pytest.mark.subprocess
@pytest.mark.slow
def test_an_edited_copy_of_a_mixture_built_before_says_how_to_restore_its_file(mixture, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(mixture, old)
    info = json.loads((old / "meta" / "info.json").read_text())
    del info["features"][EMBODIMENT_COLUMN][TABLE_KEY]
    (old / "meta" / "info.json").write_text(json.dumps(info))
    out = tmp_path / "deleted"
    edit_dataset(["--repo_id=local/old", f"--root={old}", "--new_repo_id=local/deleted", f"--new_root={out}",
                  "--operation.type=delete_episodes", "--operation.episode_indices=[0]"])
    with pytest.raises(ValueError, match=r"no embodiment table .*lerobot-edit-dataset \(delete_episodes, split, merge\)"
                                         r".*copy the original mixture's meta/vlact_mixture.json into .*deleted/meta"):
        read(out)
    shutil.copy(metadata_path(old), metadata_path(out))  # as the message says
    assert [e["name"] for e in read(out)["embodiments"]] == TABLE


def test_a_removed_embodiment_column_is_named_as_the_lost_table(mixture):
    kept = {k: v for k, v in features(mixture).items() if k != EMBODIMENT_COLUMN}
    with pytest.raises(ValueError, match=r"'observation.vlact_embodiment' is gone \(lerobot-edit-dataset "
                                         r"--operation.type=remove_feature drops it"):
        read_mixture_metadata(mixture / "elsewhere", kept)


def test_a_copied_file_of_another_mixture_is_refused_naming_both_tables(mixture, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(mixture, copy)
    data = json.loads(metadata_path(copy).read_text())
    data["embodiments"].reverse()
    metadata_path(copy).write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"has the embodiment table \['agilex', 'franka_libero'\] but meta/info.json "
                                         r"\(which the frames' ids index\) has \['franka_libero', 'agilex'\]"):
        read(copy)
