"""Which cameras each sample's prompt holds: those its frame has in a mixture, else all of the policy's.

A mixture may mix robots, and sources, with different cameras (data/mixture/format.py). Each
frame carries a camera-present flag over the cameras `config.mixture_flag_cameras` names, and
`config.mixture_cameras` lists per entry of the embodiment table the cameras that embodiment has.
A camera a frame lacks holds placeholder frames in the dataset, and they never reach the backbone:
the sample's prompt has one image run per camera its flag marks present, in the policy's camera
order (the paper's recipe: nothing is invented for a missing view). A mixture built before the
flag falls back on the embodiment's cameras. The choice is made on the host from lists that the
prompt step (processors/prompt.py) copies out of the batch before the device step: no device read
per batch. Every other run (a single robot's dataset, inference on a plain robot) reads every
camera of the policy; a mixture policy acting as one of its embodiments reads that embodiment's.
"""

from __future__ import annotations


class CameraSets:
    """The policy's cameras (`camera_keys`, prompt order) and, in a mixture, each embodiment's subset
    and the flag's cameras."""

    def __init__(self, camera_keys: list[str], names: list[str], mixture_cameras: list[list[str]] | None,
                 flag_cameras: list[str] | None = None):
        self.keys = list(camera_keys)
        self.per_embodiment: list[tuple[int, ...]] | None = None
        self.flag_cameras = list(flag_cameras) if flag_cameras else None
        if mixture_cameras is None:
            return
        if len(mixture_cameras) != len(names):
            raise ValueError(f"mixture_cameras: expected one camera list per embodiment {names}, "
                             f"found {len(mixture_cameras)}")
        per_embodiment = []
        for name, cameras in zip(names, mixture_cameras):
            indices = self._indices(cameras)
            if not indices:
                raise ValueError(f"mixture_cameras: embodiment '{name}' has the cameras {list(cameras)}, none of them "
                                 f"among the policy's cameras {self.keys}; map them onto those names with --rename_map")
            per_embodiment.append(indices)
        if any(len(indices) < len(self.keys) for indices in per_embodiment):
            self.per_embodiment = per_embodiment

    def _indices(self, cameras) -> tuple[int, ...]:
        return tuple(i for i, key in enumerate(self.keys) if key in cameras)

    def _flagged(self, present: list[list[float]]) -> list[tuple[int, ...]]:
        """Per sample, the indices into the policy's cameras that its frame's flag marks present."""
        chosen = []
        for sample, flags in enumerate(present):
            if len(flags) != len(self.flag_cameras):
                raise ValueError(f"camera-present flag of sample {sample}: expected {len(self.flag_cameras)} entries "
                                 f"for {self.flag_cameras}, found {len(flags)}")
            indices = self._indices([c for c, flag in zip(self.flag_cameras, flags) if flag])
            if not indices:
                raise ValueError(f"camera-present flag of sample {sample}: expected at least one of the policy's "
                                 f"cameras {self.keys} present, found {list(flags)} over {self.flag_cameras}")
            chosen.append(indices)
        return chosen

    def for_samples(self, embodiments: list[int], present: list[list[float]] | None = None,
                    ) -> tuple[list[str], list[tuple[int, ...]] | None]:
        """(the cameras the batch reads, per sample the indices into those its prompt holds); the
        second is None when every sample holds every one of them (the one-camera-set batch).
        `present`: per sample its frame's camera-present flag (a mixture batch), else the
        embodiments' cameras decide."""
        if present is not None and self.flag_cameras is not None:
            chosen = self._flagged(present)
        elif self.per_embodiment is not None:
            chosen = [self.per_embodiment[i] for i in embodiments]
        else:
            return self.keys, None
        used = sorted(set().union(*chosen))
        keys = [self.keys[i] for i in used]
        if all(len(indices) == len(used) for indices in chosen):
            return keys, None
        position = {camera: k for k, camera in enumerate(used)}
        return keys, [tuple(position[i] for i in indices) for indices in chosen]
