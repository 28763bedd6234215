"""MIXTURE.yaml for `vlact-build-mixture`, parsed and checked before anything is read or written.

    repo_id: local/vlact_mixture
    root: outputs/mixture           # must not exist yet
    image_size: [224, 224]          # every camera is resized to this
    chunk_size: 50                  # the policy's chunk, for the chunk-discard rule
    max_discard: 0.5                # optional: a source losing more of its frames is an error
    cameras: [observation.images.cam0, observation.images.cam1]
    shard_episodes: 64              # optional: episodes per shard (the unit of parallel work and of resume)
    video_codec: libsvtav1          # optional: LeRobot's encoder for every camera (h264, hevc, libsvtav1, libaom-av1)
    video_preset: 12                # optional: its speed preset (h264/hevc: ultrafast ... placebo; default LeRobot's)
    slurm:                          # optional: for `--executor slurm` (flags override these)
      partition: cpu
      time: "04:00:00"
      cpus_per_task: 4
      mem_per_cpu_gb: 2
      qos: normal                   # optional; "" leaves it out of the sbatch script
    sources:
      - root: /data/libero          # and/or repo_id (+ revision) of a Hub dataset
        repo_id: HuggingFaceVLA/libero
        embodiment: franka_libero   # a built-in name or alias, or an embodiment file
        units: [0.05, 0.05, 0.05, 0.5, 0.5, 0.5, 1]   # optional: overrides the embodiment's units
        gripper_range: [-1, 1]      # optional: overrides its (open, closed) values
        fps: 20                     # optional: the rate of its actions if the dataset's label differs
        weight: 2
        max_discard: 0.8            # optional, per source
        cameras: {observation.images.image: observation.images.cam0, observation.images.image2: observation.images.cam1}

A source maps any non-empty subset of the mixture's `cameras` (ALOHA's one `top` camera beside
LIBERO's two): a sample's prompt then holds only the images its frame has, and the columns of the
cameras it lacks hold a constant placeholder frame and a 0 in the frame's camera-present flag
(data/mixture/format.py). Two sources of one embodiment may map different cameras (a Franka
dataset with a wrist view beside one without): the flag is per frame.

Every error names the file and the field (`sources[1].embodiment`), what was expected and what
was found.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot_vlact.embodiments import Embodiment, get_embodiment

TOP_FIELDS = {"repo_id", "root", "image_size", "chunk_size", "max_discard", "cameras", "sources", "shard_episodes",
              "slurm", "video_codec", "video_preset"}
SLURM_FIELDS = {"partition", "time", "cpus_per_task", "mem_per_cpu_gb", "qos"}
SOURCE_FIELDS = {"repo_id", "root", "revision", "embodiment", "units", "gripper_range", "fps", "weight",
                 "max_discard", "cameras"}


@dataclass(frozen=True)
class SourceSpec:
    index: int
    repo_id: str
    root: Path | None
    revision: str | None
    embodiment: Embodiment  # with the source's own units / gripper range
    weight: float
    max_discard: float
    cameras: dict[str, str]  # source camera key -> mixture camera key (a non-empty subset of the mixture's)
    fps: float | None = None  # the actions' control rate when the dataset's fps label is wrong

    @property
    def where(self) -> str:
        return f"sources[{self.index}] ({self.repo_id})"

    def has_cameras(self, mixture_cameras: list[str]) -> list[str]:
        """The mixture cameras this source maps, in the mixture's order (a non-empty subset)."""
        return [c for c in mixture_cameras if c in self.cameras.values()]


@dataclass(frozen=True)
class SlurmSpec:
    """The SLURM resources of one shard task (datatrove's SlurmPipelineExecutor arguments)."""

    partition: str | None = None
    time: str = "04:00:00"
    cpus_per_task: int = 4
    mem_per_cpu_gb: int = 2
    qos: str = "normal"


@dataclass(frozen=True)
class MixtureSpec:
    repo_id: str
    root: Path
    image_size: tuple[int, int]
    chunk_size: int
    cameras: list[str]
    sources: list[SourceSpec]
    shard_episodes: int = 64
    slurm: SlurmSpec = SlurmSpec()
    video_codec: str = "libsvtav1"  # LeRobot's `VideoEncoderConfig.vcodec` for every camera (`parse_video_codec`)
    video_preset: int | str | None = None  # its `preset`; None: LeRobot's default for the codec


def _fraction(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise ValueError(f"{where}: expected a fraction in [0, 1], found {value!r}")
    return float(value)


def _source(entry, index: int, cameras: list[str], default_discard: float, where: str) -> SourceSpec:
    field = f"{where}: sources[{index}]"
    if not isinstance(entry, dict):
        raise ValueError(f"{field}: expected a mapping, found {entry!r}")
    unknown = sorted(set(entry) - SOURCE_FIELDS)
    if unknown:
        raise ValueError(f"{field}: unknown fields {unknown}; expected among {sorted(SOURCE_FIELDS)}")
    if "repo_id" not in entry and "root" not in entry:
        raise ValueError(f"{field}: expected 'repo_id' and/or 'root', found {sorted(entry)}")
    root = Path(entry["root"]).expanduser() if entry.get("root") else None
    if root is not None and not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{field}.root: expected a LeRobot dataset folder (with meta/info.json), found {str(root)!r}")
    repo_id = str(entry.get("repo_id") or f"local/{root.name}")
    if not entry.get("embodiment"):
        raise ValueError(f"{field}.embodiment: expected a built-in embodiment name or an embodiment file, found none")
    base = get_embodiment(str(entry["embodiment"]), field=f"{field}.embodiment")
    overrides = {k: tuple(entry[k]) if isinstance(entry.get(k), list) else entry.get(k) for k in ("units", "gripper_range")}
    embodiment = base.with_overrides(f"{field} (embodiment '{base.name}')", **overrides)
    weight = entry.get("weight", 1.0)
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not weight > 0:
        raise ValueError(f"{field}.weight: expected a number > 0, found {weight!r}")
    mapping = entry.get("cameras")
    if not isinstance(mapping, dict) or not mapping:
        raise ValueError(f"{field}.cameras: expected a mapping of one or more source cameras to the mixture's "
                         f"cameras {cameras}, found {mapping!r}")
    strays = sorted(t for t in mapping.values() if t not in cameras)
    if strays:
        raise KeyError(f"{field}.cameras: targets {strays} are not among the mixture's cameras {cameras}")
    twice = sorted({t for t in mapping.values() if list(mapping.values()).count(t) > 1})
    if twice:
        raise KeyError(f"{field}.cameras: expected each mixture camera mapped at most once, found {twice} mapped "
                       f"from {sorted(k for k, t in mapping.items() if t in twice)}")
    discard = _fraction(entry.get("max_discard", default_discard), f"{field}.max_discard")
    fps = entry.get("fps")
    if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0):
        raise ValueError(f"{field}.fps: expected a positive number (the actions' control rate), found {fps!r}")
    return SourceSpec(index, repo_id, root, entry.get("revision"), embodiment, float(weight), discard, dict(mapping),
                      None if fps is None else float(fps))


def _positive_int(value, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{where}: expected an integer >= 1, found {value!r}")
    return value


def parse_slurm(entry, where: str) -> SlurmSpec:
    """The `slurm` block; each value may still be overridden by a command-line flag."""
    if entry is None:
        return SlurmSpec()
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: 'slurm': expected a mapping with {sorted(SLURM_FIELDS)}, found {entry!r}")
    unknown = sorted(set(entry) - SLURM_FIELDS)
    if unknown:
        raise ValueError(f"{where}: 'slurm': unknown fields {unknown}; expected among {sorted(SLURM_FIELDS)}")
    for key in ("partition", "time", "qos"):
        if key in entry and not isinstance(entry[key], str):
            raise ValueError(f"{where}: 'slurm.{key}': expected a string, found {entry[key]!r}")
    time = entry.get("time", SlurmSpec.time)
    parts = time.replace("-", ":").split(":")
    if not all(p.isdigit() for p in parts) or not 1 <= len(parts) <= 4:
        raise ValueError(f"{where}: 'slurm.time': expected a SLURM time limit such as '04:00:00', found {time!r}")
    cpus = _positive_int(entry.get("cpus_per_task", SlurmSpec.cpus_per_task), f"{where}: 'slurm.cpus_per_task'")
    memory = _positive_int(entry.get("mem_per_cpu_gb", SlurmSpec.mem_per_cpu_gb), f"{where}: 'slurm.mem_per_cpu_gb'")
    return SlurmSpec(entry.get("partition"), time, cpus, memory, entry.get("qos", SlurmSpec.qos))


X26X_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower", "veryslow",
                "placebo")  # x264's and x265's preset names (FFmpeg passes them on unchecked)


def parse_video_preset(value, codec: str, where: str) -> int | str | None:
    """`video_preset`: the codec's speed preset, checked by LeRobot (numeric ranges) and against x264/x265's names."""
    from lerobot.configs.video import RGBEncoderConfig

    if value is None:
        return None
    if codec in ("h264", "hevc") and value not in X26X_PRESETS:
        raise ValueError(f"{where}: 'video_preset': expected one of {list(X26X_PRESETS)} for {codec}, found {value!r}")
    try:
        RGBEncoderConfig(vcodec=codec, preset=value)
    except ValueError as error:
        raise ValueError(f"{where}: 'video_preset': expected a preset {codec} takes, found {value!r} "
                         f"({error})") from None
    return value


def parse_video_codec(value, where: str) -> str:
    """`video_codec`: a software codec LeRobot's `VideoEncoderConfig` accepts and this machine's PyAV can encode.

    LeRobot's recording default (libsvtav1) when absent. "auto" and the hardware codecs are refused:
    they resolve per machine, and every shard of a mixture must write the same stream."""
    from lerobot.configs.video import HW_VIDEO_CODECS, VALID_VIDEO_CODECS, VIDEO_CODECS_ALIASES, RGBEncoderConfig

    if value is None:
        return MixtureSpec.video_codec
    expected = sorted(VALID_VIDEO_CODECS - {"auto", *HW_VIDEO_CODECS})
    codec = VIDEO_CODECS_ALIASES.get(value, value) if isinstance(value, str) else value
    if codec not in expected:
        raise ValueError(f"{where}: 'video_codec': expected one of {expected}, found {value!r}")
    try:
        RGBEncoderConfig(vcodec=codec)  # LeRobot's own checks: the encoder exists in PyAV and takes its options
    except ValueError as error:
        raise ValueError(f"{where}: 'video_codec': expected a codec this machine's PyAV can encode, found {value!r} "
                         f"({error})") from None
    return codec


def parse_mixture_spec(data, where: str = "mixture file") -> MixtureSpec:
    """Check every value of the mixture file; nothing is opened or written here."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping with {sorted(TOP_FIELDS)}, found {type(data).__name__}")
    unknown = sorted(set(data) - TOP_FIELDS)
    if unknown:
        raise ValueError(f"{where}: unknown fields {unknown}; expected among {sorted(TOP_FIELDS)}")
    for key in ("repo_id", "root"):
        if not data.get(key) or not isinstance(data[key], str):
            raise ValueError(f"{where}: '{key}': expected a string, found {data.get(key)!r}")
    size = data.get("image_size", [224, 224])
    if (not isinstance(size, (list, tuple)) or len(size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 32 and s % 32 == 0 for s in size)):
        raise ValueError(f"{where}: 'image_size': expected [height, width], each a multiple of 32, found {size!r}")
    chunk = data.get("chunk_size", 50)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"{where}: 'chunk_size': expected an integer >= 1, found {chunk!r}")
    cameras = data.get("cameras")
    if not isinstance(cameras, list) or not cameras or len(set(cameras)) != len(cameras):
        raise ValueError(f"{where}: 'cameras': expected a non-empty list of distinct camera keys, found {cameras!r}")
    bad = [c for c in cameras if not str(c).startswith("observation.images.")]
    if bad:
        raise ValueError(f"{where}: 'cameras': expected keys starting 'observation.images.', found {bad}")
    entries = data.get("sources")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{where}: 'sources': expected a non-empty list, found {entries!r}")
    default_discard = _fraction(data.get("max_discard", 0.5), f"{where}: 'max_discard'")
    sources = [_source(e, i, list(cameras), default_discard, where) for i, e in enumerate(entries)]
    unmapped = [c for c in cameras if not any(c in s.cameras.values() for s in sources)]
    if unmapped:
        raise ValueError(f"{where}: 'cameras': expected each mixture camera mapped by at least one source, found "
                         f"{unmapped} mapped by none (remove it from 'cameras' or map a source camera to it)")
    by_name: dict[str, SourceSpec] = {}
    for source in sources:
        first = by_name.setdefault(source.embodiment.name, source)
        if first.embodiment != source.embodiment:
            raise ValueError(
                f"{where}: {first.where} and {source.where} both declare embodiment '{source.embodiment.name}' "
                f"with different fields ({first.embodiment.spec()} vs {source.embodiment.spec()}); give one of them "
                "its own embodiment (a file with another name)"
            )
    shard_episodes = _positive_int(data.get("shard_episodes", 64), f"{where}: 'shard_episodes'")
    codec = parse_video_codec(data.get("video_codec"), where)
    return MixtureSpec(data["repo_id"], Path(data["root"]).expanduser(), (size[0], size[1]), chunk, list(cameras), sources,
                       shard_episodes, parse_slurm(data.get("slurm"), where),
                       codec, parse_video_preset(data.get("video_preset"), codec, where))
