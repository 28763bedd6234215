"""VLAct for LeRobot. Importing `lerobot_vlact.policies.vlact` registers the `vlact` policy type and
VLAct's processor steps; LeRobot's plugin discovery does it through `lerobot_policy_vlact`. The
names below load it on first use, so a command that needs no policy (`vlact-build-mixture`) does
not import LeRobot's policy stack."""

from lerobot_vlact.video_decoder import shorten_torchcodec_fallback_warning

shorten_torchcodec_fallback_warning()  # before LeRobot first picks a video decoder (see video_decoder)

__all__ = ["VLActConfig", "VLActPolicy", "make_vlact_pre_post_processors"]


def __getattr__(name: str):
    if name in __all__:
        from lerobot_vlact.policies import vlact

        return getattr(vlact, name)
    raise AttributeError(f"module 'lerobot_vlact' has no attribute {name!r}")
