"""Built-in embodiments and lookup by name, alias (case-insensitive) or YAML/JSON file.

Conventions of the built-ins (facts from the public datasets and simulators):
- franka: the paper's single-arm Franka with delta end-effector actions already in metres and
  radians per step (DROID-derived deltas), gripper 0 open .. 1 closed.
- franka_libero: LIBERO's Franka (robot_type "panda"): robosuite OSC_POSE commands in [-1, 1] at
  20 Hz; gripper -1 open .. +1 closed. robosuite 1.4.0 (controllers/config/osc_pose.json) asks for
  `output_max` = 0.05 m / 0.5 rad per step per unit, but the controller re-aims from the current
  pose every step and moves the end effector about a quarter of that: 0.0125 m and 0.12 rad per
  step per unit, measured in the simulator (bench/libero_expert.py, docs/benchmarks.md). The
  cleaning rule's limits are physical speeds, so the units are the measured motion.
- agilex: the paper's bimanual AgileX (RoboTwin 2.0 / InternData-A1 layout): left 6 joints, left
  gripper, right 6 joints, right gripper; joints in radians, grippers 1 open .. 0 closed.
- aloha: gym-aloha 0.1.5's simulated ViperX pair (`lerobot-eval --env.type=aloha`, robot_type
  "aloha"): the same 14 dims in the same order (gym_aloha/constants.py ACTIONS), joint targets in
  radians (tasks/sim.py: "absolute joint position"), grippers normalised 0 closed .. 1 open
  (constants.py; `normalize_puppet_gripper_position`, 0 = 0.01844 m, 1 = 0.058 m finger opening).
"""

from __future__ import annotations

import json
from pathlib import Path

from .embodiment import Embodiment

SINGLE_ARM_SLOTS = tuple(range(12, 19))
SINGLE_ARM_KINDS = ("eef",) * 6 + ("gripper",)
LIBERO_OSC_UNITS = (0.0125,) * 3 + (0.12,) * 3 + (1.0,)  # metres / radians moved per step per unit command

BUILTIN = (
    Embodiment("franka", SINGLE_ARM_SLOTS, SINGLE_ARM_KINDS, gripper_range=(0.0, 1.0), aliases=("franka_panda", "droid")),
    Embodiment("franka_libero", SINGLE_ARM_SLOTS, SINGLE_ARM_KINDS, gripper_range=(-1.0, 1.0),
               units=LIBERO_OSC_UNITS, aliases=("panda", "libero")),
    Embodiment("agilex", (*range(0, 6), 18, *range(6, 12), 19), ("joint",) * 6 + ("gripper",) + ("joint",) * 6 + ("gripper",),
               gripper_range=(1.0, 0.0), aliases=("aloha_agilex", "aloha-agilex")),
    Embodiment("aloha", (*range(0, 6), 18, *range(6, 12), 19), ("joint",) * 6 + ("gripper",) + ("joint",) * 6 + ("gripper",),
               gripper_range=(1.0, 0.0), aliases=("gym_aloha", "aloha_sim")),
)
FILE_SUFFIXES = (".yaml", ".yml", ".json")


def list_embodiments() -> list[str]:
    return [e.name for e in BUILTIN]


def read_embodiment_file(path: str | Path) -> Embodiment:
    """An embodiment defined by a YAML/JSON file; every error names the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"embodiment file {path} does not exist")
    text = path.read_text()
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as error:  # yaml.YAMLError / json.JSONDecodeError: both name a line
        raise ValueError(f"embodiment file {path}: not valid {path.suffix[1:].upper()}: {error}") from None
    return Embodiment.from_spec(data, f"embodiment file {path}")


def find_embodiment(table, name: str | None) -> int | None:
    """Index of the entry of `table` (Embodiments) called `name` or one of its aliases, compared
    case-insensitively; None if none is. The one name lookup of the package."""
    wanted = str(name or "").strip().lower()
    for index, embodiment in enumerate(table):
        if wanted in (n.lower() for n in embodiment.names):
            return index
    return None


def get_embodiment(name_or_file: str, field: str = "--policy.embodiment", known=()) -> Embodiment:
    """An embodiment by name or alias, looked up in `known` (a checkpoint's own table) first, then
    among the built-ins, or one defined by a YAML/JSON file."""
    key = str(name_or_file or "").strip()
    for table in (tuple(known), BUILTIN):
        index = find_embodiment(table, key)
        if index is not None:
            return table[index]
    if key.endswith(FILE_SUFFIXES):
        try:
            return read_embodiment_file(key)
        except (FileNotFoundError, ValueError) as error:
            raise type(error)(f"{field}: {error}") from None
    own = f"one of the checkpoint's embodiments {[n for e in known for n in e.names]}, " if known else ""
    raise ValueError(
        f"{field}: unknown embodiment {key!r}; expected {own}one of {list_embodiments()} (or their aliases "
        f"{[a for e in BUILTIN for a in e.aliases]}) or a YAML/JSON file declaring slots and kinds"
    )


def is_embodiment_file(name_or_file: str | None) -> bool:
    """Whether `--policy.embodiment` names a file (its suffix) rather than a robot."""
    return str(name_or_file or "").strip().endswith(FILE_SUFFIXES)
