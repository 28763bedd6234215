"""The image-token states a head may read beside the queries (`HeadInputs.image_states`)."""

from __future__ import annotations

from torch import Tensor


def image_token_states(z: Tensor, index: Tensor, keys: list[str], camera_keys: list[str]) -> Tensor:
    """(B, C, T, D) states of z (B, L, D) at each of the policy's C cameras' T image tokens (in
    `camera_keys` order), zero where a sample's prompt lacks the camera. `index` (B, len(keys), T):
    the positions of the tokens of the batch's cameras `keys` (-1: absent), from the backbone. Gathers
    on the device, with no host sync."""
    batch, _, tokens = index.shape
    width = z.shape[-1]
    gathered = z.gather(1, index.clamp_min(0).flatten(1)[..., None].expand(-1, -1, width))
    gathered = gathered.view(batch, len(keys), tokens, width) * (index >= 0)[..., None].to(z.dtype)
    states = z.new_zeros(batch, len(camera_keys), tokens, width)
    states[:, [camera_keys.index(key) for key in keys]] = gathered
    return states
