"""`vlact-build-mixture` at scale: datatrove shards, workers, resume, copied streams, bad input, SLURM, Hub sources.

Sources follow published datasets (lerobot_vlact/testing/datasets_like.py): a LIBERO-like one (PNG images 64x64,
10 fps, 7-dim actions) and an AgileX-like one (video 48x64, 25 fps, 14-dim actions), so the two
differ in cameras, image sizes, fps and action dims. One episode per shard makes four shards.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from lerobot_vlact.testing.datasets_like import agilex_like, libero_like
from factories import BIN, ENV, TINY_HEAD_FLAGS, run, stop_build_at, train_command

from lerobot_vlact.data.mixture import shard as mixture_shard
from lerobot_vlact.data.mixture.cli import build_mixture, partial_folder

CAMERAS = ["observation.images.cam0", "observation.images.cam1"]
LIBERO_CAMERAS = dict(zip(["observation.images.image", "observation.images.image2"], CAMERAS))
AGILEX_CAMERAS = dict(zip(["observation.images.cam_high", "observation.images.cam_left_wrist"], CAMERAS))


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    base = tmp_path_factory.mktemp("sources")
    return (libero_like(base / "libero", tasks=("put the alphabet soup in the basket", "pick up the ketchup"), steps=12),
            agilex_like(base / "agilex", tasks=("fold the towel", "stack the cups"), steps=12))


def spec(sources, root: Path, **overrides) -> dict:
    libero, agilex = sources
    data = {"repo_id": "local/mixture", "root": str(root), "image_size": [32, 32], "chunk_size": 4, "cameras": CAMERAS,
            "shard_episodes": 1,
            "sources": [
                {"root": str(libero), "embodiment": "franka_libero", "weight": 2.0, "cameras": dict(LIBERO_CAMERAS)},
                {"root": str(agilex), "embodiment": "agilex", "weight": 1.0, "cameras": dict(AGILEX_CAMERAS)}]}
    data.update(overrides)
    return data


def decoded_frames(path: Path) -> np.ndarray:
    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])])


def packets(path: Path) -> list[bytes]:
    with av.open(str(path)) as container:
        return [bytes(p) for p in container.demux(container.streams.video[0]) if p.size]


def content(root: Path) -> dict:
    """Everything a mixture holds: every data column, the episodes table, every decoded frame, the metadata."""
    tables = {}
    for kind in ("data", "meta/episodes"):
        table = pq.read_table(sorted((root / kind).glob("*/*.parquet")))
        tables[kind] = {name: np.asarray(table.column(name).to_pylist(), dtype=object) for name in table.column_names}
    videos = {str(p.relative_to(root)): decoded_frames(p) for p in sorted((root / "videos").rglob("*.mp4"))}
    info = json.loads((root / "meta" / "info.json").read_text())
    return {"tables": tables, "videos": videos, "features": info["features"], "frames": info["total_frames"],
            "mixture": json.loads((root / "meta" / "vlact_mixture.json").read_text()),
            "tasks": pq.read_table(root / "meta" / "tasks.parquet").to_pylist()}


def assert_same_mixture(a: Path, b: Path) -> None:
    ca, cb = content(a), content(b)
    assert ca["frames"] == cb["frames"] and ca["features"] == cb["features"] and ca["tasks"] == cb["tasks"]
    assert ca["mixture"] == cb["mixture"]
    for kind in ca["tables"]:
        assert ca["tables"][kind].keys() == cb["tables"][kind].keys(), kind
        for name, column in ca["tables"][kind].items():
            left, right = (np.array(c.tolist(), dtype=float) if column.dtype == object and name != "tasks" else c
                           for c in (column, cb["tables"][kind][name]))
            np.testing.assert_array_equal(left, right, err_msg=f"{kind}: {name}")
    assert ca["videos"].keys() == cb["videos"].keys()
    for path, frames in ca["videos"].items():
        np.testing.assert_array_equal(frames, cb["videos"][path], err_msg=path)


@pytest.fixture(scope="module")
def built(sources, tmp_path_factory):
    """The same spec built with one worker and with two."""
    base = tmp_path_factory.mktemp("built")
    info = {n: build_mixture(spec(sources, base / f"w{n}"), workers=n) for n in (1, 2)}
    return base / "w1", base / "w2", info


@pytest.mark.slow
def test_two_workers_build_exactly_the_mixture_of_one(built):
    one, two, info = built
    assert_same_mixture(one, two)
    assert info[1]["report"]["local/agilex"]["written"] == {
        "frames": 24, "episodes": 2, "shards": 2, "streams_copied": {},
        "streams_encoded": {"observation.images.cam0": 2, "observation.images.cam1": 2}}
    features = json.loads((two / "meta" / "info.json").read_text())["features"]
    assert features[CAMERAS[0]]["dtype"] == "video" and features[CAMERAS[0]]["shape"] == [32, 32, 3]
    assert not partial_folder(one).exists() and not partial_folder(two).exists()


@pytest.mark.slow
def test_the_mixture_keeps_nan_on_unsupervised_slots_through_lerobots_aggregation(built):
    from lerobot.datasets.aggregate import aggregate_datasets

    one, _, _ = built
    action = np.array(pq.read_table(sorted((one / "data").glob("*/*.parquet"))).column("action").to_pylist(), dtype=float)
    assert np.isnan(action[:24, :12]).all() and not np.isnan(action[24:, :12]).any()  # franka rows: no joints
    # LeRobot itself still turns those NaN into null (why mixture_finish.restore_nan exists):
    aggregate_datasets(["local/mixture"], "local/again", roots=[one], aggr_root=one.parent / "again")
    again = pq.read_table(sorted((one.parent / "again" / "data").glob("*/*.parquet"))).column("action")
    assert sum(v is None for row in again.to_pylist() for v in row) == int(np.isnan(action).sum())


@pytest.mark.subprocess
def test_stock_lerobot_train_trains_on_the_two_worker_mixture_with_three_heads(built, tiny_vlm, tmp_path):
    _, two, _ = built
    out = tmp_path / "pretrain"
    log = run(train_command(tiny_vlm, two, out, "--policy.heads=[oft,pi,gr00t]", *TINY_HEAD_FLAGS,
                            repo_id="local/mixture", batch_size=4))
    last = log.split("step:2")[-1].split("\n")[0]
    assert all(f"{name}:" in last for name in ("loss_oft", "loss_pi", "loss_gr00t")) and "nan" not in last


def test_a_shard_that_raises_leaves_completed_shards_and_the_rerun_gives_the_same_mixture(sources, built, tmp_path,
                                                                                        monkeypatch):
    root = tmp_path / "mixture"
    real = mixture_shard._write_episode

    def crash_in_shard_2(plan, source, dataset, episode, folder, streams):
        counts = real(plan, source, dataset, episode, folder, streams)  # one episode saved, shard not finalised
        if folder.name == "shard-00002.partial":
            raise RuntimeError("simulated crash in shard 2")
        return counts

    monkeypatch.setattr(mixture_shard, "_write_episode", crash_in_shard_2)
    with pytest.raises(RuntimeError, match="simulated crash in shard 2"):
        build_mixture(spec(sources, root))
    work = partial_folder(root)
    assert not root.exists()
    assert sorted(p.name for p in (work / "logs" / "shards" / "completions").iterdir()) == ["00000", "00001"]
    assert sorted(p.name for p in (work / "shards").iterdir()) == ["shard-00000", "shard-00001", "shard-00002.partial"]
    assert (work / "shards" / "shard-00002.partial" / "data").is_dir()  # half-written, never complete

    monkeypatch.undo()
    ran = []
    real_write = mixture_shard.write_shard
    monkeypatch.setattr(mixture_shard, "write_shard", lambda folder, rank: ran.append(rank) or real_write(folder, rank))
    build_mixture(spec(sources, root))
    assert ran == [2, 3]  # completed shards are skipped, the half-written one is rewritten
    assert_same_mixture(built[0], root)
    assert not work.exists()


@pytest.mark.subprocess
def test_a_killed_build_resumes_where_it_stopped(sources, built, tmp_path, monkeypatch):
    root = tmp_path / "mixture"
    (tmp_path / "mixture.yaml").write_text(yaml.safe_dump(spec(sources, root)))
    # SIGKILL once shard 2 has saved its one episode, before LeRobot finalises it: shards 0 and 1 are complete
    reached, _ = stop_build_at(tmp_path / "mixture.yaml", 2, 1, signal.SIGKILL, tmp_path / "paused")
    assert reached, "the build never reached shard 2"
    work = partial_folder(root)
    assert not root.exists()
    assert sorted(p.name for p in (work / "logs" / "shards" / "completions").iterdir()) == ["00000", "00001"]
    assert (work / "shards" / "shard-00002.partial" / "data").is_dir()  # half-written, never complete
    ran = []
    real_write = mixture_shard.write_shard
    monkeypatch.setattr(mixture_shard, "write_shard", lambda folder, rank: ran.append(rank) or real_write(folder, rank))
    build_mixture(spec(sources, root))
    assert ran == [2, 3]  # completed shards are skipped, the half-written one is rewritten
    assert_same_mixture(built[0], root)


@pytest.fixture
def decoded(monkeypatch) -> list[Path]:
    """The video files the builder decodes, recorded in order as it opens them."""
    paths = []
    real = mixture_shard.video_frames
    monkeypatch.setattr(mixture_shard, "video_frames", lambda path, *a: paths.append(path) or real(path, *a))
    return paths


def test_a_camera_already_at_the_target_size_keeps_its_encoded_stream(tmp_path, decoded):
    libero = libero_like(tmp_path / "libero", steps=12)  # PNG images, 10 fps: sets the mixture's fps
    agilex = agilex_like(tmp_path / "agilex", tasks=("fold the towel", "stack the cups"), steps=12, size=(64, 64))
    root = tmp_path / "mixture"
    info = build_mixture(spec((libero, agilex), root, image_size=[64, 64], shard_episodes=2))
    assert decoded == []  # the AgileX streams were never decoded (and LIBERO has images, no video)
    assert info["report"]["local/agilex"]["written"]["streams_copied"] == {"observation.images.cam0": 2,
                                                                          "observation.images.cam1": 2}
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    mixture = LeRobotDataset("local/mixture", root=root)
    source = LeRobotDataset("local/agilex", root=agilex)
    mixed_stats = pq.read_table(sorted((root / "meta" / "episodes").glob("*/*.parquet"))).to_pylist()[1:]
    source_stats = pq.read_table(sorted((agilex / "meta" / "episodes").glob("*/*.parquet"))).to_pylist()
    for key, target in AGILEX_CAMERAS.items():
        mixed = packets(root / "videos" / target / "chunk-000" / "file-000.mp4")
        assert mixed[-24:] == packets(agilex / "videos" / key / "chunk-000" / "file-000.mp4")  # the same bytes
        for frame in (0, 17):  # retimed from 25 to 10 fps, still the source's frames
            assert (mixture[12 + frame][target] == source[frame][key]).all()
        for mixed_row, source_row in zip(mixed_stats, source_stats):  # and the source's image statistics
            np.testing.assert_allclose(mixed_row[f"stats/{target}/mean"], source_row[f"stats/{key}/mean"], rtol=1e-6)


def test_a_corrupt_video_file_is_named_before_anything_is_written(sources, tmp_path):
    libero, agilex = sources
    broken = tmp_path / "agilex"
    shutil.copytree(agilex, broken)
    video = broken / "videos" / "observation.images.cam_high" / "chunk-000" / "file-000.mp4"
    video.write_bytes(b"\x00not a video" * 100)
    root = tmp_path / "mixture"
    with pytest.raises(ValueError, match=r"sources\[1\] \(local/agilex\): camera 'observation.images.cam_high': "
                                         r"video file .*file-000.mp4 \(episodes \[0, 1\]\) cannot be read"):
        build_mixture(spec((libero, broken), root))
    assert not root.exists() and not partial_folder(root).exists()


def test_a_truncated_video_names_the_episode_and_leaves_completed_shards(sources, tmp_path):
    libero, agilex = sources
    broken = tmp_path / "agilex"
    shutil.copytree(agilex, broken)
    video = broken / "videos" / "observation.images.cam_left_wrist" / "chunk-000" / "file-000.mp4"
    video.write_bytes(video.read_bytes()[: video.stat().st_size * 3 // 4])  # header first (faststart): episode 1 cut
    root = tmp_path / "mixture"
    with pytest.raises(ValueError, match=r"local/agilex episode 1: camera 'observation.images.cam_left_wrist': video file "
                                         r".*file-000.mp4: (cannot decode frame \d+|expected 12 frames)"):
        build_mixture(spec((libero, broken), root))
    work = partial_folder(root)
    assert not root.exists()
    assert sorted(p.name for p in (work / "logs" / "shards" / "completions").iterdir()) == ["00000", "00001", "00002"]
    assert (work / "shards" / "shard-00002" / mixture_shard.SHARD_REPORT).is_file()


FAKE_SBATCH = """#!/bin/bash
# A stand-in for SLURM's sbatch: runs each array task of the script now, in order, then reports a job id.
script="${@: -1}"; echo "$*" >> "$FAKE_SLURM_LOG"; cp "$script" "$FAKE_SLURM_DIR/job_$$.slurm"
range=$(grep -oP '(?<=#SBATCH --array=)[0-9]+-[0-9]+' "$script")
for task in $(seq ${range%-*} ${range#*-}); do
  SLURM_ARRAY_TASK_ID=$task SLURM_JOB_ID=$$ SLURM_NODELIST=localhost RUN_OFFSET=0 bash "$script" || exit 1
done
echo "Submitted batch job $$"
"""
FAKE_SRUN = """#!/bin/bash
# srun [options] launch_pickled_pipeline EXECUTOR: run the command here
while [[ $# -gt 0 && "$1" != launch_pickled_pipeline ]]; do shift; done
exec "$@"
"""


@pytest.mark.subprocess
def test_the_slurm_executor_builds_what_the_local_one_builds(sources, tmp_path):
    fake = tmp_path / "bin"
    fake.mkdir()
    for name, text in {"sbatch": FAKE_SBATCH, "srun": FAKE_SRUN, "scontrol": "#!/bin/bash\necho localhost\n"}.items():
        (fake / name).write_text(text)
        (fake / name).chmod(0o755)
    root = tmp_path / "mixture"
    data = spec(sources, root, shard_episodes=2, slurm={"partition": "cpu", "qos": ""})  # one shard per source
    (tmp_path / "mixture.yaml").write_text(yaml.safe_dump(data))
    env = {**ENV, "PATH": f"{fake}:{ENV['PATH']}", "FAKE_SLURM_LOG": str(tmp_path / "sbatch.log"),
           "FAKE_SLURM_DIR": str(tmp_path)}
    result = subprocess.run([str(BIN / "vlact-build-mixture"), str(tmp_path / "mixture.yaml"), "--executor", "slurm",
                             "--workers", "2", "--time", "00:30:00", "--cpus-per-task", "2", "--mem-per-cpu-gb", "3"],
                            env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "submitted SLURM job" in result.stdout
    scripts = [p.read_text() for p in sorted(tmp_path.glob("job_*.slurm"))]
    shards = next(s for s in scripts if "--job-name=local_mixture_shards" in s)
    for line in ("--partition=cpu", "--time=00:30:00", "--cpus-per-task=2", "--mem-per-cpu=3G", "--array=0-1%2"):
        assert f"#SBATCH {line}" in shards, line
    assert "--qos" not in shards
    assert "--dependency=afterok:" in (tmp_path / "sbatch.log").read_text()  # the finish waits for the shards
    local = tmp_path / "local"
    build_mixture({**data, "root": str(local)})
    assert_same_mixture(local, root)


class FakeHub:
    """`snapshot_download` served from local dataset folders (no network): files matching
    `allow_patterns` are copied into the snapshot `cache_dir/datasets--owner--name/snapshots/<revision>`,
    as huggingface_hub lays it out; every call is recorded."""

    def __init__(self, datasets: dict[str, Path]):
        self.datasets, self.calls = datasets, []

    def snapshot_download(self, repo_id, *, repo_type, revision, cache_dir, allow_patterns=None, **_):
        from fnmatch import fnmatch

        assert repo_type == "dataset"
        patterns = [allow_patterns] if isinstance(allow_patterns, str) else list(allow_patterns or ["*"])
        patterns = [p + "*" if p.endswith("/") else p for p in patterns]  # huggingface_hub's folder rule
        self.calls.append((repo_id, revision, patterns))
        source = self.datasets[repo_id]
        snapshot = Path(cache_dir) / f"datasets--{repo_id.replace('/', '--')}" / "snapshots" / revision
        for path in source.rglob("*"):
            name = str(path.relative_to(source))
            if path.is_file() and any(fnmatch(name, p) for p in patterns):
                (snapshot / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, snapshot / name)
        return str(snapshot)


@pytest.fixture
def fake_hub(tmp_path, monkeypatch):
    """LeRobot's and the builder's Hub downloads served by a `FakeHub`; nothing is under LeRobot's home."""
    import huggingface_hub
    from lerobot.datasets import dataset_metadata

    hub = FakeHub({})
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HOME", tmp_path / "home")  # no local copy under the repo id
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HUB_CACHE", tmp_path / "hub")
    monkeypatch.setattr(dataset_metadata, "get_safe_version", lambda repo_id, version, **_: version)
    monkeypatch.setattr(dataset_metadata, "snapshot_download", hub.snapshot_download)
    monkeypatch.setattr(huggingface_hub, "snapshot_download", hub.snapshot_download)
    return hub


def hub_source(repo_id: str, revision: str | None = None) -> dict:
    return {"repo_id": repo_id, "revision": revision, "embodiment": "agilex", "weight": 1.0,
            "cameras": dict(AGILEX_CAMERAS)}


def test_a_hub_source_at_a_revision_builds_what_its_local_copy_builds(sources, tmp_path, fake_hub):
    fake_hub.datasets["someone/agilex"] = sources[1]
    local = spec(sources, tmp_path / "local")
    local["sources"][1].update(repo_id="someone/agilex")
    from_hub = spec(sources, tmp_path / "from_hub")
    from_hub["sources"][1] = hub_source("someone/agilex", "v3.0")
    build_mixture(local)
    assert fake_hub.calls == []
    build_mixture(from_hub)

    assert_same_mixture(tmp_path / "local", tmp_path / "from_hub")
    metadata, data = fake_hub.calls[:2]
    assert metadata == ("someone/agilex", "v3.0", ["meta/*"]) and data == ("someone/agilex", "v3.0", ["data/*"])
    videos = sorted({p for _, _, patterns in fake_hub.calls[2:] for p in patterns})  # fetched by the shards
    assert videos and all(p.startswith("videos/") for p in videos)
    assert {p.split("/")[1] for p in videos} == set(AGILEX_CAMERAS)  # the mapped cameras only, not cam_right_wrist


def test_a_hub_source_already_at_the_target_size_keeps_its_streams(tmp_path, fake_hub, decoded):
    libero = libero_like(tmp_path / "libero", steps=12)
    fake_hub.datasets["someone/agilex"] = agilex_like(tmp_path / "agilex", tasks=("fold the towel",), steps=12,
                                                      size=(64, 64))
    data = spec((libero, None), tmp_path / "mixture", image_size=[64, 64])
    data["sources"][1] = hub_source("someone/agilex")
    info = build_mixture(data)
    assert decoded == [] and fake_hub.calls[0][1] == "v3.0"  # LeRobot's codebase version when none is given
    assert info["report"]["someone/agilex"]["written"]["streams_copied"] == {"observation.images.cam0": 1,
                                                                            "observation.images.cam1": 1}


def test_a_hub_file_that_differs_from_its_recorded_stream_info_is_decoded(tmp_path, fake_hub, decoded):
    libero = libero_like(tmp_path / "libero", steps=12)
    agilex = agilex_like(tmp_path / "agilex", tasks=("fold the towel",), steps=12, size=(48, 64))
    info_path = agilex / "meta" / "info.json"
    recorded = json.loads(info_path.read_text())
    for key in AGILEX_CAMERAS:  # metadata that claims the mixture's size, over files that are 48x64
        recorded["features"][key]["info"].update({"video.height": 64, "video.width": 64})
    info_path.write_text(json.dumps(recorded))
    fake_hub.datasets["someone/agilex"] = agilex
    data = spec((libero, None), tmp_path / "mixture", image_size=[64, 64])
    data["sources"][1] = hub_source("someone/agilex")
    info = build_mixture(data)
    assert len(decoded) == 2 and info["report"]["someone/agilex"]["written"]["streams_copied"] == {}


def test_a_source_named_by_repo_id_that_lerobot_has_locally_is_not_fetched(sources, tmp_path, fake_hub):
    from lerobot.datasets import dataset_metadata

    shutil.copytree(sources[1], dataset_metadata.HF_LEROBOT_HOME / "someone" / "agilex")  # as lerobot-record leaves it
    data = spec(sources, tmp_path / "mixture")
    data["sources"][1] = hub_source("someone/agilex")
    info = build_mixture(data)
    assert fake_hub.calls == [] and info["report"]["someone/agilex"]["written"]["frames"] == 24
