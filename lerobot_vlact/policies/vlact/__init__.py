"""The `vlact` policy: config, model and processor factory (LeRobot finds them by these names)."""

from .configuration_vlact import VLActConfig
from .modeling_vlact import VLActPolicy
from .processor_vlact import make_vlact_pre_post_processors

__all__ = ["VLActConfig", "VLActPolicy", "make_vlact_pre_post_processors"]
