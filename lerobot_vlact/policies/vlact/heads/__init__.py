"""Action heads; the registry (`registry.py`) lists them, `spec.py` is the contract's entry.

The contract's names are bound before the registry is imported: a plugin head's module, loaded
by the registry, imports them from this package while it is still initialising.
"""

from .base import ActionHead, HeadInputs
from .spec import HeadFields, HeadSpec

from .fast import FASTHead
from .gr00t import GR00THead  # after the contract's names (see above)
from .oft import OFTHead
from .pi import PIHead
from .pi_qwen3 import PIQwen3Head
from .registry import CONTINUOUS_HEADS, FLOW_HEADS, HEAD_NAMES, HEADS

__all__ = ["CONTINUOUS_HEADS", "FLOW_HEADS", "HEADS", "HEAD_NAMES", "ActionHead", "FASTHead", "GR00THead", "HeadFields", "HeadInputs", "HeadSpec",
           "OFTHead", "PIHead", "PIQwen3Head"]
