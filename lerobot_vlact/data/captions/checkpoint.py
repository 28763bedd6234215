"""The caption stream's position in a checkpoint: `caption_stream.json` next to the model weights.

LeRobot saves the policy (`save_pretrained`) into every checkpoint's pretrained_model folder on
the main process, and on `--resume` (or `--policy.path`) the policy's `config.pretrained_path` is
that folder. All ranks draw the same number of samples per step, so the main process's position
is every rank's. A saved position is restored only when it belongs to the same caption source,
size and seed; otherwise the stream starts afresh and says why.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

STATE_FILE = "caption_stream.json"

logger = logging.getLogger(__name__)


def save_caption_state(stream, folder: str | Path) -> None:
    """Writes `stream`'s position into `folder` (nothing when no caption batch was drawn yet)."""
    if stream is not None:
        (Path(folder) / STATE_FILE).write_text(json.dumps(stream.state_dict(), indent=2) + "\n")


def restore_caption_state(stream, folder: str | Path | None) -> bool:
    """Restores `stream` from `folder`'s saved position if there is one for its source; True if restored."""
    path = Path(folder) / STATE_FILE if folder is not None else None
    if path is None or not path.is_file():
        return False
    try:
        state = json.loads(path.read_text())
        if not isinstance(state, dict):
            raise ValueError(f"expected a JSON object, found {type(state).__name__}")
    except ValueError as error:
        raise ValueError(f"{path}: expected the caption stream's saved position, found unreadable JSON ({error})") from None
    theirs = {k: state.get(k) for k in stream.identity()}
    if theirs != stream.identity():
        logger.warning("caption stream: %s is for %s, not %s; starting from the first sample", path, theirs,
                       stream.identity())
        return False
    stream.load_state_dict(state)
    if state.get("world_size") != stream.world_size:
        logger.warning("caption stream: %s was saved with %s ranks, now %s; the position is scaled, not sample-exact",
                       path, state.get("world_size"), stream.world_size)
    logger.info("caption stream: resumed after %d samples per rank from %s", stream.samples_drawn, path)
    return True
