"""The on-disk format of a VLAct mixture dataset: the one module both the builder and the policy read.

A mixture is a LeRobot dataset whose
- `action` is the 20-dim layout (NaN where a slot or a cleaned step is unsupervised);
- `observation.vlact_embodiment` (1,) float holds the frame's index into the embodiment table;
- `observation.vlact_sample_weight` (1,) float holds its mixture weight (0 for a discarded chunk);
- `observation.vlact_cameras_present` (C,) float holds, per mixture camera (the feature's
  `names`, in the mixture's camera order), 1 where the frame has that camera and 0 where the
  column holds a placeholder (the per-frame camera-present flag);
- `meta/vlact_mixture.json` holds {"embodiments": [Embodiment.spec()...], "sources": [...],
  "report": {...}, "report_of": ...}: the cleaning report describes the build itself;
- the embodiment column's entry in `meta/info.json` features also holds the table (`TABLE_KEY`)
  and, per table entry, the mixture cameras any of that embodiment's frames has (`CAMERAS_KEY`, in
  the mixture's camera order): what the policy reads when it acts as that robot.
Every frame holds every camera column (LeRobot's dataset needs every feature on every frame): a
camera the frame lacks holds `PLACEHOLDER_VALUE` in every pixel (a black frame, which the video
encoder reduces to almost nothing) and a 0 in its flag, and the policy never gives it to the
backbone: each sample's prompt has the images of the cameras its flag marks present. Two sources
of one robot may so map different cameras. A mixture built before the flag (or the camera
lists) was kept has its embodiment's cameras (or every camera) on every frame. The camera's image
statistics include placeholder frames; the policy does not normalise images with them.
The per-frame columns start with `observation.` so LeRobot passes them to the policy; the
policy removes them from its input features, so they are never normalised.

`lerobot-edit-dataset` (delete_episodes, split, merge) writes a fresh `meta/` without the JSON
file but copies the features with their extra keys (a merge requires them equal, so only
mixtures with the same table merge), and every frame keeps its id and weight: the table is read
back from the features then, without sources or report. Mixtures built before the table was
kept in the features have only the file; it still reads as before.
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_vlact.embodiments import Embodiment

MIXTURE_FILE = "vlact_mixture.json"
COLUMN_PREFIX = "observation.vlact_"
EMBODIMENT_COLUMN = "observation.vlact_embodiment"
WEIGHT_COLUMN = "observation.vlact_sample_weight"
CAMERAS_PRESENT_COLUMN = "observation.vlact_cameras_present"
TABLE_KEY = "vlact_embodiments"
CAMERAS_KEY = "vlact_embodiment_cameras"
PLACEHOLDER_VALUE = 0  # uint8, every pixel of an absent camera's frame
REPORT_OF = ("the build by vlact-build-mixture; a copy edited by lerobot-edit-dataset keeps the embodiment table "
             "(in meta/info.json) but not this file, so this report describes the original build")


def metadata_path(root: str | Path) -> Path:
    return Path(root) / "meta" / MIXTURE_FILE


def has_mixture_columns(features) -> bool:
    return any(str(key).startswith(COLUMN_PREFIX) for key in features)


def embodiment_feature(table: list[Embodiment], cameras: list[list[str]]) -> dict:
    """The LeRobot feature of `EMBODIMENT_COLUMN`, (1,) float32, carrying the table's specs and, per
    entry, the mixture cameras that embodiment has."""
    return {"dtype": "float32", "shape": (1,), "names": None, TABLE_KEY: [e.spec() for e in table],
            CAMERAS_KEY: [list(c) for c in cameras]}


def cameras_present_feature(cameras: list[str]) -> dict:
    """The LeRobot feature of `CAMERAS_PRESENT_COLUMN`: (C,) float32 named by the mixture's cameras."""
    return {"dtype": "float32", "shape": (len(cameras),), "names": list(cameras)}


def _camera_kinds(features: dict) -> list[str]:
    return [k for k, f in features.items() if isinstance(f, dict) and f.get("dtype") in ("video", "image")]


def _flag_cameras(features: dict, where: str) -> list[str] | None:
    """The cameras the per-frame flag names, in its order (None: a mixture built before the flag)."""
    entry = features.get(CAMERAS_PRESENT_COLUMN) if isinstance(features, dict) else None
    if entry is None:
        return None
    names = entry.get("names") if isinstance(entry, dict) else None
    known = _camera_kinds(features)
    if not isinstance(names, list) or not names or any(n not in known for n in names):
        raise ValueError(f"{where}['{CAMERAS_PRESENT_COLUMN}']['names']: expected the dataset's cameras {known} the "
                         f"flag's entries stand for, found {names!r}")
    return list(names)


def _embodiment_cameras(entry, features: dict, table: list[dict], where: str) -> list[list[str]] | None:
    """The per-embodiment camera lists carried in the features, checked against the table and the
    dataset's camera features; None when the mixture has none (every embodiment has every camera)."""
    lists = entry.get(CAMERAS_KEY) if isinstance(entry, dict) else None
    if lists is None:
        return None
    where = f"{where}['{CAMERAS_KEY}']"
    known = _camera_kinds(features)
    if not isinstance(lists, list) or len(lists) != len(table):
        found = f"{len(lists)} entries" if isinstance(lists, list) else type(lists).__name__
        raise ValueError(f"{where}: expected one camera list per embodiment {_names(table)}, found {found}")
    for name, cameras in zip(_names(table), lists):
        if not isinstance(cameras, list) or not cameras or any(c not in known for c in cameras):
            raise ValueError(f"{where}: embodiment '{name}': expected a non-empty list among the dataset's cameras "
                             f"{known}, found {cameras!r}")
    return [list(c) for c in lists]


def _table(specs, where: str) -> list[dict]:
    if not isinstance(specs, list):
        raise ValueError(f"{where}: expected a list of embodiments, found {type(specs).__name__}")
    return [Embodiment.from_spec(s, f"{where}[{i}]").spec() for i, s in enumerate(specs)]


def _names(table: list[dict]) -> list[str]:
    return [e["name"] for e in table]


def read_mixture_metadata(root: str | Path | None, features=()) -> dict | None:
    """The mixture metadata of a dataset root, None for a plain dataset.

    From `meta/vlact_mixture.json` when present, else the table carried in `features` (then
    `sources` and `report` are None: see the module). `embodiment_cameras` is read from
    `features` (None for a mixture built before it was kept: every camera on every embodiment),
    and `flag_cameras`, the cameras of the per-frame flag, too (None for a mixture without it).
    A dataset with `observation.vlact_*` columns and neither is refused, never trained as is.
    """
    if root is None:
        return None
    path = metadata_path(root)
    entry = features.get(EMBODIMENT_COLUMN) if isinstance(features, dict) else None
    carried = entry.get(TABLE_KEY) if isinstance(entry, dict) else None
    column = f"dataset {root}: meta/info.json features['{EMBODIMENT_COLUMN}']"
    carried = None if carried is None else _table(carried, f"{column}['{TABLE_KEY}']")
    cameras = None if carried is None else _embodiment_cameras(entry, features, carried, column)
    flagged = None if carried is None else _flag_cameras(features, f"dataset {root}: meta/info.json features")
    if not path.is_file():
        if carried is not None:
            return {"embodiments": carried, "embodiment_cameras": cameras, "flag_cameras": flagged,
                    "sources": None, "report": None,
                    "report_of": f"none: an edited copy (lerobot-edit-dataset does not carry meta/{MIXTURE_FILE}, "
                                 f"which holds the original build's cleaning report)"}
        if has_mixture_columns(features):
            raise ValueError(_missing_table(root, features))
        return None
    try:
        data = json.loads(path.read_text())
        data["embodiments"] = _table(data["embodiments"], f"{path} embodiments")
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise ValueError(f"{path}: expected JSON with an 'embodiments' list, found an unreadable file ({error})") from None
    if carried is not None and carried != data["embodiments"]:
        raise ValueError(f"dataset {root}: {MIXTURE_FILE} has the embodiment table {_names(data['embodiments'])} but "
                         f"meta/info.json (which the frames' ids index) has {_names(carried)}: the file belongs to "
                         f"another mixture; remove it or copy in this mixture's own")
    data["embodiment_cameras"] = cameras
    data["flag_cameras"] = flagged
    return data


def _missing_table(root, features) -> str:
    columns = sorted(k for k in features if str(k).startswith(COLUMN_PREFIX))
    found = f"dataset {root}: has VLAct mixture columns {columns} but no embodiment table"
    if EMBODIMENT_COLUMN not in features:
        return (f"{found}: '{EMBODIMENT_COLUMN}' is gone (lerobot-edit-dataset --operation.type=remove_feature drops "
                f"it and the table it carries, and the frames no longer say their robot); edit the original mixture "
                f"again without removing it, or rebuild it with vlact-build-mixture")
    return (f"{found} (neither meta/{MIXTURE_FILE} nor features['{EMBODIMENT_COLUMN}']['{TABLE_KEY}'] in "
            f"meta/info.json). Either an incomplete mixture build: rebuild it with vlact-build-mixture. Or a copy "
            f"made by lerobot-edit-dataset (delete_episodes, split, merge) of a mixture built before the table was "
            f"kept in meta/info.json: copy the original mixture's meta/{MIXTURE_FILE} into {Path(root) / 'meta'} "
            f"(after a merge, only if every merged mixture's file has the same 'embodiments' list)")


def write_mixture_metadata(root: str | Path, table: list[Embodiment], sources: list[dict], report: dict) -> Path:
    path = metadata_path(root)
    info = {"embodiments": [e.spec() for e in table], "sources": sources, "report": report, "report_of": REPORT_OF}
    path.write_text(json.dumps(info, indent=2))
    return path
