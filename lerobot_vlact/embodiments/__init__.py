"""Embodiments and the paper's partially unified 20-dim action layout."""

from .embodiment import LAYOUT_DIM, SLOT_NAMES, Embodiment, get_embodiment, list_embodiments

__all__ = ["LAYOUT_DIM", "SLOT_NAMES", "Embodiment", "get_embodiment", "list_embodiments"]
