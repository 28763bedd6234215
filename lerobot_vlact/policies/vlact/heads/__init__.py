"""Action heads; the registry (`registry.py`) lists them, `spec.py` is the contract's entry."""

from .base import ActionHead, HeadInputs
from .gr00t import GR00THead
from .oft import OFTHead
from .pi import PIHead
from .registry import FLOW_HEADS, HEAD_NAMES, HEADS
from .spec import HeadFields, HeadSpec

__all__ = ["FLOW_HEADS", "HEADS", "HEAD_NAMES", "ActionHead", "GR00THead", "HeadFields", "HeadInputs", "HeadSpec",
           "OFTHead", "PIHead"]
