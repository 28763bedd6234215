"""Count the host synchronisations a piece of code asks for, on any device (CPU included).

On a GPU each of these waits for the device to finish its queue: `Tensor.item`, `.tolist`,
`.cpu`, `.numpy`, and `bool`/`int`/`float` of a tensor (an `if tensor:` too). The counter
patches those methods for the duration of a `with` block and records where each call came from
(the first frame outside torch), so a test can assert on the calls made by a given part of the
code. On CUDA `torch.cuda.set_sync_debug_mode` catches the same and more (blocking copies).

    with HostSyncs() as syncs:
        policy.predict_action_chunk(batch)
    print(syncs.count, syncs.calls)
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import torch

METHODS = ("item", "tolist", "cpu", "numpy", "__bool__", "__int__", "__float__")


def _caller() -> str:
    """file:line of the first frame outside torch and this module."""
    frame = sys._getframe(2)
    while frame is not None:
        path = frame.f_code.co_filename
        if f"{__name__.replace('.', '/')}.py" not in path and "/torch/" not in path:
            return f"{path}:{frame.f_lineno}"
        frame = frame.f_back
    return "?"


@dataclass
class HostSyncs:
    """Records (method, caller) for every counted call inside the block."""

    calls: list[tuple[str, str]] = field(default_factory=list)

    @property
    def count(self) -> int:
        return len(self.calls)

    def mark(self) -> int:
        """The number of calls so far (to split the record into phases)."""
        return len(self.calls)

    def __enter__(self) -> HostSyncs:
        self._saved = {name: getattr(torch.Tensor, name) for name in METHODS}
        for name, original in self._saved.items():
            setattr(torch.Tensor, name, self._counting(name, original))
        return self

    def __exit__(self, *exc) -> None:
        for name, original in self._saved.items():
            setattr(torch.Tensor, name, original)

    def _counting(self, name: str, original):
        def counted(tensor, *args, **kwargs):
            self.calls.append((name, _caller()))
            return original(tensor, *args, **kwargs)

        return counted
