"""Action heads. A new head is one file here plus one entry in `build_head`."""

from .base import ActionHead
from .oft import OFTHead

__all__ = ["ActionHead", "OFTHead"]
