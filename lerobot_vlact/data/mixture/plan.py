"""Pass 1 of a mixture build: every source through the cleaning rules, the per-frame weights, the shards.

A per-frame weight needs every source's kept-frame count, so this pass covers all sources before
any shard is written. It reads only the action columns (vectorised per episode, `cleaning`). A
source that keeps nothing or loses more than `max_discard` is an error naming it, raised here,
before anything is written. The result is the *plan* (JSON, `plan.json` in the build folder):
the mixture's features, per source its embodiment, gripper fit, frame weight, cameras and the
mixture cameras it lacks (written as placeholder frames, see `format`), and the shards, groups of
up to `shard_episodes` kept episodes of one source in dataset order. A shard recomputes its
episodes' cleaning from the same action column and the stored gripper fit (the rules are
deterministic) and writes the stored weight.

`fingerprint` covers the plan, the sources' metadata files and data files (size, mtime) and the
library versions: a build folder whose plan has another fingerprint is never resumed.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import asdict, dataclass
from importlib.metadata import version
from pathlib import Path

from lerobot_vlact.embodiments import LAYOUT_DIM, Embodiment

from .cleaning import RULES, GripperFit, clean_episode, is_valid_task
from .format import CAMERAS_PRESENT_COLUMN, EMBODIMENT_COLUMN, WEIGHT_COLUMN, cameras_present_feature, embodiment_feature
from .sources import OpenedSource, episode_table
from .spec import MixtureSpec

WARN_DISCARD = 0.2
PLAN_VERSION = 1


@dataclass
class CleanedSource:
    opened: OpenedSource
    episodes: list[dict]  # kept-task episodes: episode_index, task, length, kept (frames whose chunk is valid)
    gripper: GripperFit | None
    report: dict

    @property
    def kept(self) -> int:
        return self.report["frames_kept"]


def source_fps(opened: OpenedSource) -> float:
    """The rate of a source's actions: its `fps` field, else the dataset's label."""
    return opened.spec.fps or opened.meta.fps


def clean_source(opened: OpenedSource, chunk: int) -> CleanedSource:
    """Every episode of one source through the cleaning rules, vectorised over its action column."""
    source, actions = opened.spec, opened.actions
    grippers = [i for i, k in enumerate(source.embodiment.kinds) if k == "gripper"]
    gripper = GripperFit.fit(actions[:, grippers].reshape(-1), source.embodiment.gripper_range) if grippers else None
    counts: Counter = Counter()
    episodes = []
    fps = source_fps(opened)
    for row in episode_table(opened.meta, ["episode_index", "tasks", "dataset_from_index", "dataset_to_index"]):
        start, stop, task = int(row["dataset_from_index"]), int(row["dataset_to_index"]), str(row["tasks"][0])
        if not is_valid_task(task):
            counts["episodes_dropped_task"] += 1
            counts["frames_discarded_task"] += stop - start
            continue
        _, valid, rule_counts = clean_episode(actions[start:stop], source.embodiment, fps, chunk, gripper)
        counts.update(rule_counts)
        episodes.append({"episode_index": int(row["episode_index"]), "task": task, "length": stop - start,
                         "kept": int(valid.sum())})
    total = len(actions)
    kept = sum(e["kept"] for e in episodes)
    report = {"frames": total, "frames_kept": kept, "episodes_kept": len(episodes), **dict(counts),
              "discarded_fraction": round(1 - kept / max(total, 1), 4), "fps": fps}
    if gripper is not None:
        report["gripper_fit"] = {"open": gripper.open_value, "closed": gripper.closed_value,
                                 "fences": [gripper.fence_low, gripper.fence_high]}
    return CleanedSource(opened, episodes, gripper, report)


def check_losses(cleaned: CleanedSource) -> list[str]:
    """Warnings for rules that remove more than 20% of a source's frames; an error past max_discard."""
    source, report = cleaned.opened.spec, cleaned.report
    frames = max(report["frames"], 1)
    culprits = {rule: report.get(f"frames_discarded_{rule}", 0) / frames for rule in (*RULES, "task")}
    warnings = [f"{source.where}: the {rule} rule removes {share:.0%} of its frames" + _hint(rule)
                for rule, share in sorted(culprits.items(), key=lambda kv: -kv[1]) if share > WARN_DISCARD]
    if cleaned.kept == 0 or report["discarded_fraction"] > source.max_discard:
        raise ValueError(
            f"{source.where}: keeps {cleaned.kept} of {report['frames']} frames (discards "
            f"{report['discarded_fraction']:.0%}, more than max_discard={source.max_discard:.0%}); "
            + ("; ".join(warnings) or f"report {report}")
            + ". Nothing was written; fix the source or raise max_discard in the mixture file"
        )
    return warnings


def _hint(rule: str) -> str:
    if rule == "eef_velocity":
        return (" (delta end-effector speed above 0.5 m/s or 1.0 rad/s: declare the source's `units`, "
                "metres / radians per step for each native dim, if its actions are not physical)")
    if rule == "joint_range":
        return " (joints outside [-2pi, 2pi]: declare `units` if the joints are not in radians)"
    return ""


def embodiment_table(cleaned: list[CleanedSource]) -> list[Embodiment]:
    table: list[Embodiment] = []
    for source in cleaned:
        if source.opened.spec.embodiment not in table:
            table.append(source.opened.spec.embodiment)
    return table


def embodiment_cameras(spec: MixtureSpec, table: list[Embodiment]) -> list[list[str]]:
    """Per table entry, the mixture cameras any of its sources maps, in the mixture's order: the
    cameras the policy reads when it acts as that robot (a frame's own are in its flag)."""
    mapped = [{c for s in spec.sources if s.embodiment == e for c in s.has_cameras(spec.cameras)} for e in table]
    return [[c for c in spec.cameras if c in cameras] for cameras in mapped]


def mixture_features(image_size: tuple[int, int], cameras: list[str], state_dim: int, table: list[Embodiment],
                     has_cameras: list[list[str]]) -> dict:
    """The mixture's LeRobot features: cameras as video, the 20-dim action, padded state, the three VLAct
    columns (the embodiment column's entry also holds the table and each entry's cameras, which LeRobot's
    dataset tools carry)."""
    height, width = image_size
    features = {cam: {"dtype": "video", "shape": (height, width, 3), "names": ["height", "width", "channels"]}
                for cam in cameras}
    features["action"] = {"dtype": "float32", "shape": (LAYOUT_DIM,), "names": None}
    if state_dim:
        features["observation.state"] = {"dtype": "float32", "shape": (state_dim,), "names": None}
    features[EMBODIMENT_COLUMN] = embodiment_feature(table, has_cameras)
    features[WEIGHT_COLUMN] = {"dtype": "float32", "shape": (1,), "names": None}
    features[CAMERAS_PRESENT_COLUMN] = cameras_present_feature(cameras)
    return features


def _camera_report(source, cameras: list[str]) -> dict:
    """The report's lines on a source's cameras: the mixture cameras it has and those it lacks."""
    has = source.has_cameras(cameras)
    return {"cameras": has, "placeholder_cameras": [c for c in cameras if c not in has]}


def _shards(index: int, episodes: list[dict], size: int) -> list[dict]:
    groups = [episodes[i:i + size] for i in range(0, len(episodes), size)]
    return [{"source": index, "frames": sum(e["length"] for e in group),
             "episodes": [{k: e[k] for k in ("episode_index", "task", "length")} for e in group]} for group in groups]


def make_plan(spec: MixtureSpec, cleaned: list[CleanedSource], warnings: list[str]) -> dict:
    """The JSON-able plan of a build (see the module)."""
    table = embodiment_table(cleaned)
    total_weight = sum(c.opened.spec.weight for c in cleaned)
    total_kept = sum(c.kept for c in cleaned)
    sources, shards = [], []
    for index, c in enumerate(cleaned):
        source = c.opened.spec
        gripper = c.gripper
        sources.append({
            "name": source.repo_id, "root": str(c.opened.root), "hub": c.opened.from_hub,
            "revision": c.opened.meta.revision if c.opened.from_hub else None,
            "embodiment": source.embodiment.spec(), "embodiment_id": table.index(source.embodiment),
            "weight": source.weight, "fps": source_fps(c.opened),
            "frame_weight": source.weight / total_weight * total_kept / c.kept,
            "gripper": None if gripper is None else [gripper.fence_low, gripper.fence_high, gripper.open_value,
                                                    gripper.closed_value],
            "cameras": [asdict(camera) for camera in c.opened.cameras], "state_dim": c.opened.state_dim,
            "placeholder_cameras": _camera_report(source, spec.cameras)["placeholder_cameras"],
        })
        shards.extend(_shards(index, c.episodes, spec.shard_episodes))
    state_dim = max(c.opened.state_dim for c in cleaned)
    plan = {
        "version": PLAN_VERSION, "repo_id": spec.repo_id, "root": str(spec.root.absolute()),
        "fps": cleaned[0].opened.meta.fps,
        "image_size": list(spec.image_size), "chunk_size": spec.chunk_size, "cameras": spec.cameras,
        "video_codec": spec.video_codec, "video_preset": spec.video_preset,
        "features": mixture_features(spec.image_size, spec.cameras, state_dim, table, embodiment_cameras(spec, table)),
        "embodiments": [e.spec() for e in table], "sources": sources, "shards": shards,
        "report": {c.opened.spec.repo_id: {**c.report, **_camera_report(c.opened.spec, spec.cameras)} for c in cleaned},
        "warnings": warnings,
        "versions": {name: version(name) for name in ("lerobot", "datatrove", "av")},
    }
    plan = json.loads(json.dumps(plan))  # tuples -> lists: the plan compares equal to its file
    plan["fingerprint"] = _fingerprint(plan, cleaned)
    return plan


def _fingerprint(plan: dict, cleaned: list[CleanedSource]) -> str:
    digest = hashlib.sha256(json.dumps(plan, sort_keys=True).encode())
    for c in cleaned:
        root = c.opened.root
        for path in sorted((root / "meta").rglob("*")):
            if path.is_file():
                digest.update(str(path.relative_to(root)).encode() + path.read_bytes())
        for path in sorted((root / "data").rglob("*.parquet")):
            stat = path.stat()
            digest.update(f"{path.relative_to(root)}:{stat.st_size}:{stat.st_mtime_ns}".encode())
    return digest.hexdigest()


def read_plan(folder: Path) -> dict | None:
    path = Path(folder) / "plan.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None  # a plan cut short by a kill: the folder is rebuilt
