"""VLAct for LeRobot. Importing registers the `vlact` policy type and VLAct's processor steps."""

from lerobot_vlact.policies.vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors

__all__ = ["VLActConfig", "VLActPolicy", "make_vlact_pre_post_processors"]
