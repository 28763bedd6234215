"""VLAct for LeRobot. Importing registers the `vlact` policy type and VLAct's processor steps."""

from lerobot_vlact.video_decoder import shorten_torchcodec_fallback_warning

shorten_torchcodec_fallback_warning()  # before LeRobot first picks a video decoder (see video_decoder)

from lerobot_vlact.policies.vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors  # noqa: E402

__all__ = ["VLActConfig", "VLActPolicy", "make_vlact_pre_post_processors"]
