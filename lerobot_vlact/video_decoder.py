"""LeRobot's torchcodec fallback warning, cut to one line; the import state stays Python's.

LeRobot 0.6.1 picks its video decoder in `lerobot.utils.import_utils.get_safe_default_video_backend`
each time a `DatasetConfig` or `LeRobotDataset` is made without `video_backend`: it imports
torchcodec, and on a machine without FFmpeg's shared libraries that import fails, so LeRobot logs
a warning holding the whole ~100-line import error, then decodes with pyav. Importing the plugin
adds a filter to that one logger (`lerobot.utils.import_utils`) that cuts this warning to its last
sentence; LeRobot still makes the choice and still retries torchcodec each time, as without the
plugin. Nothing is put in `sys.modules` (a failed import leaves no `torchcodec` entry there), so
`datasets`, which imports `torchcodec.decoders` when `"torchcodec" in sys.modules`, sees the
machine as it is. Where torchcodec loads, LeRobot logs nothing and nothing changes.
"""

from __future__ import annotations

import logging

LEROBOT_LOGGER = "lerobot.utils.import_utils"  # where get_safe_default_video_backend logs
FALLBACK = "'torchcodec' is installed but cannot be loaded (see the error above)."
SHORT = ("'torchcodec' is installed but cannot be loaded ({lines}-line import error left out; "
         "`python -c \"import torchcodec\"` prints it).")


class OneLineTorchcodecFallback(logging.Filter):
    """Cuts LeRobot's "error, then fallback sentence" torchcodec warning to the sentence, in one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        *error, last = message.splitlines() or [""]
        if error and last.startswith(FALLBACK):
            record.msg, record.args = last.replace(FALLBACK, SHORT.format(lines=len(error))), ()
        return True


def shorten_torchcodec_fallback_warning() -> None:
    """Adds the filter to LeRobot's import_utils logger once (importing the plugin again adds none)."""
    logger = logging.getLogger(LEROBOT_LOGGER)
    if not any(isinstance(existing, OneLineTorchcodecFallback) for existing in logger.filters):
        logger.addFilter(OneLineTorchcodecFallback())
