"""Embodiments and the paper's partially unified 20-dim action layout."""

from .embodiment import Embodiment
from .layout import LAYOUT_DIM, SLOT_KIND, SLOT_NAMES, wrap_angle
from .registry import find_embodiment, get_embodiment, is_embodiment_file, list_embodiments, read_embodiment_file
from .transform import LayoutTransform

__all__ = ["LAYOUT_DIM", "SLOT_KIND", "SLOT_NAMES", "Embodiment", "LayoutTransform", "find_embodiment",
           "get_embodiment", "is_embodiment_file", "list_embodiments", "read_embodiment_file", "wrap_angle"]
