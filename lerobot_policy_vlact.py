"""The module LeRobot's plugin discovery imports (it imports the distribution name).

Importing it registers the `vlact` policy config and VLAct's processor steps.
"""

import lerobot_vlact.policies.vlact  # noqa: F401
