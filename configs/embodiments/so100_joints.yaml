# A single-arm robot with absolute joint actions (5 joints + gripper), placed in the left-arm
# joint slots and the shared gripper slot of the 20-dim layout. Gripper range in native units.
name: so100_joints
slots: [0, 1, 2, 3, 4, 18]
kinds: [joint, joint, joint, joint, joint, gripper]
gripper_range: [0.0, 100.0]
