"""Which cameras each sample's prompt holds: its embodiment's own cameras in a mixture, else all of the policy's.

A mixture may mix robots with different cameras: `config.mixture_cameras` lists, per entry of the
embodiment table, the cameras that embodiment has (from the dataset's metadata, see
data/mixture/format.py). A camera an embodiment lacks holds placeholder frames in the dataset,
and they never reach the backbone: the sample's prompt has one image run per camera its
embodiment has, in the policy's camera order (the paper's recipe: nothing is invented for a
missing view). The choice is made on the host from the samples' embodiment indices, which the
prompt step (processors/prompt.py) copies into a list before the device step: no device read per
batch. Every other run (a single robot's dataset, an old mixture, inference on a plain robot)
reads every camera of the policy; a mixture policy acting as one of its embodiments reads that
embodiment's cameras.
"""

from __future__ import annotations


class CameraSets:
    """The policy's cameras (`camera_keys`, prompt order) and, in a mixture, each embodiment's subset."""

    def __init__(self, camera_keys: list[str], names: list[str], mixture_cameras: list[list[str]] | None):
        self.keys = list(camera_keys)
        self.per_embodiment: list[tuple[int, ...]] | None = None
        if mixture_cameras is None:
            return
        if len(mixture_cameras) != len(names):
            raise ValueError(f"mixture_cameras: expected one camera list per embodiment {names}, "
                             f"found {len(mixture_cameras)}")
        per_embodiment = []
        for name, cameras in zip(names, mixture_cameras):
            indices = tuple(i for i, key in enumerate(self.keys) if key in cameras)
            if not indices:
                raise ValueError(f"mixture_cameras: embodiment '{name}' has the cameras {list(cameras)}, none of them "
                                 f"among the policy's cameras {self.keys}; map them onto those names with --rename_map")
            per_embodiment.append(indices)
        if any(len(indices) < len(self.keys) for indices in per_embodiment):
            self.per_embodiment = per_embodiment

    def for_samples(self, embodiments: list[int]) -> tuple[list[str], list[tuple[int, ...]] | None]:
        """(the cameras the batch reads, per sample the indices into those its prompt holds); the
        second is None when every sample holds every one of them (the one-camera-set batch)."""
        if self.per_embodiment is None:
            return self.keys, None
        chosen = [self.per_embodiment[i] for i in embodiments]
        used = sorted(set().union(*chosen))
        keys = [self.keys[i] for i in used]
        if all(len(indices) == len(used) for indices in chosen):
            return keys, None
        position = {camera: k for k, camera in enumerate(used)}
        return keys, [tuple(position[i] for i in indices) for indices in chosen]
