# vlact-build-mixture input for the paper's pre-training data (a template: the roots are examples).
# Sources as the paper's appendix and the authors' data loader (starVLA/VLAct,
# starVLA/dataloader/gr00t_lerobot/{mixtures,data_config}.py) name them: single-arm Franka from
# DROID (v1.0.0 and v1.0.1) and MolmoAct (household, tabletop), delta end-effector in metres /
# radians per step (embodiment franka); bimanual AgileX from InternData-A1 (split_aloha) and
# RoboCOIN, absolute joints in radians (embodiment agilex). No downstream benchmark (LIBERO,
# RoboTwin, ...) is pre-trained on.
# The DROID root below is v1.0.1; add v1.0.0 as two more sources the same way.
#
# Cameras: cam0 the third-person view (Franka exterior, AgileX head), cam1 the (left) wrist,
# cam2 AgileX's right wrist; a Franka sample's prompt holds two images, an AgileX one three. The
# authors feed each Franka dataset twice at half weight, once per exterior camera (exterior 1 +
# wrist, exterior 2 + wrist): two sources on one root, each with its own repo_id (the name the
# build report lists it under). Source camera keys follow the authors' modality names: check
# them against each dataset's meta/info.json.
#
# Weights are each source's share of the samples. Dual-arm : single-arm = 1 : 2 (the authors'
# "balance33_66": the Franka group's mass scaled to twice the AgileX group's). Within a group the
# authors weight each dataset by its frame count; the split below is equal per dataset, replace it
# by your datasets' frame counts. The authors also flip the sign of the third joint of each AgileX
# arm in both AgileX datasets (`flip_joint_indices = [2]`): the `units` below do it, for datasets
# whose action vector is left 6 joints, left gripper, right 6 joints, right gripper (the agilex
# embodiment's order; another order needs its own embodiment file).
repo_id: local/vlact_pretrain_mixture
root: outputs/pretrain_mixture
image_size: [224, 224]
chunk_size: 50
cameras: [observation.images.cam0, observation.images.cam1, observation.images.cam2]
sources:
  - root: /data/droid_1.0.1_delta_eef
    repo_id: local/droid_exterior1_wrist
    embodiment: franka
    weight: 0.5
    cameras: {observation.images.exterior_image_1_left: observation.images.cam0, observation.images.wrist_image_left: observation.images.cam1}
  - root: /data/droid_1.0.1_delta_eef
    repo_id: local/droid_exterior2_wrist
    embodiment: franka
    weight: 0.5
    cameras: {observation.images.exterior_image_2_left: observation.images.cam0, observation.images.wrist_image_left: observation.images.cam1}
  - root: /data/molmoact_household
    repo_id: local/molmoact_household_exterior1_wrist
    embodiment: franka
    weight: 0.25
    cameras: {observation.images.exterior_image_1: observation.images.cam0, observation.images.wrist_image: observation.images.cam1}
  - root: /data/molmoact_household
    repo_id: local/molmoact_household_exterior2_wrist
    embodiment: franka
    weight: 0.25
    cameras: {observation.images.exterior_image_2: observation.images.cam0, observation.images.wrist_image: observation.images.cam1}
  - root: /data/molmoact_tabletop
    repo_id: local/molmoact_tabletop_exterior1_wrist
    embodiment: franka
    weight: 0.25
    cameras: {observation.images.exterior_image_1: observation.images.cam0, observation.images.wrist_image: observation.images.cam1}
  - root: /data/molmoact_tabletop
    repo_id: local/molmoact_tabletop_exterior2_wrist
    embodiment: franka
    weight: 0.25
    cameras: {observation.images.exterior_image_2: observation.images.cam0, observation.images.wrist_image: observation.images.cam1}
  - root: /data/interndata_a1_split_aloha
    repo_id: local/interndata_a1_agilex
    embodiment: agilex
    units: [1, 1, -1, 1, 1, 1, 1, 1, 1, -1, 1, 1, 1, 1]
    weight: 0.5
    cameras: {observation.images.rgb_head: observation.images.cam0, observation.images.rgb_hand_left: observation.images.cam1, observation.images.rgb_hand_right: observation.images.cam2}
  - root: /data/robocoin_agilex
    repo_id: local/robocoin_agilex
    embodiment: agilex
    units: [1, 1, -1, 1, 1, 1, 1, 1, 1, -1, 1, 1, 1, 1]
    weight: 0.5
    cameras: {observation.images.cam_front_rgb: observation.images.cam0, observation.images.cam_left_wrist_rgb: observation.images.cam1, observation.images.cam_right_wrist_rgb: observation.images.cam2}
