# A single-arm robot with absolute joint actions (5 joints + gripper), placed in the left-arm
# joint slots and the shared gripper slot of the 20-dim layout. LeRobot's SO-100 datasets record
# joint positions in degrees: `units` converts each native dim to radians (pi / 180), the
# gripper's native opening runs from 0 (closed) to 100 (open).
name: so100_joints
slots: [0, 1, 2, 3, 4, 18]
kinds: [joint, joint, joint, joint, joint, gripper]
units: [0.017453292519943295, 0.017453292519943295, 0.017453292519943295, 0.017453292519943295, 0.017453292519943295, 1.0]
gripper_range: [100.0, 0.0]
aliases: [so100, so100_follower]
