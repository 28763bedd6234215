"""Which embodiment a single-robot layout run acts as, kept whole in its checkpoint.

`--policy.embodiment` names it: a name or alias of the checkpoint's own table (its
`embodiment_spec`, or a mixture checkpoint's `mixture_embodiments` when a run fine-tunes it on
one robot), else a built-in name or alias, else a YAML/JSON file. The chosen embodiment's full
spec goes to `config.embodiment_spec`, and a file's path is replaced by the embodiment's name:
config.json (and the prompt) never refer to the file again, so a checkpoint loads and acts the
same after the file is gone, from any folder.
"""

from __future__ import annotations

from lerobot_vlact.embodiments import Embodiment, get_embodiment, is_embodiment_file


def checkpoint_table(config) -> list[Embodiment]:
    """The embodiments the config already holds (a mixture's table, or the one stored spec)."""
    if config.mixture_embodiments:
        return [Embodiment.from_spec(s, "mixture_embodiments") for s in config.mixture_embodiments]
    return [Embodiment.from_spec(config.embodiment_spec, "embodiment_spec")] if config.embodiment_spec else []


def settle_embodiment(config, known: list[Embodiment] | None = None) -> Embodiment:
    """The acting embodiment of a single-robot layout run, looked up in `known` (default: the
    config's own table) first; stores its spec and, for a file, its name in the config."""
    given = config.embodiment
    embodiment = get_embodiment(given, known=checkpoint_table(config) if known is None else known)
    config.embodiment_spec = embodiment.spec()
    if is_embodiment_file(given):
        config.embodiment = embodiment.name
        config.read_embodiment_file = given  # not a field: reported once when training starts
    return embodiment


def file_note(config) -> list[str]:
    """The training log's line for an embodiment given as a file (LeRobot sets up logging only
    after the config is parsed, so it is said when training starts)."""
    given = getattr(config, "read_embodiment_file", None)
    if given is None:
        return []
    return [f"--policy.embodiment={given}: embodiment '{config.embodiment_spec['name']}' read from the file; the "
            "20-dim action layout is on (a file only has meaning for the layout), its spec is kept in the checkpoint "
            f"(embodiment_spec) and the prompt holds its name '{config.embodiment_spec['name']}'"]


def file_turns_layout_on(config) -> None:
    """An embodiment file only has meaning for the 20-dim layout: giving one turns the layout on
    (see `file_note`). A built-in name without the layout stays a native-mode prompt name."""
    if not config.mixture_embodiments and is_embodiment_file(config.embodiment):
        config.action_layout = True
