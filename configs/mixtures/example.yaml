# vlact-build-mixture input at the paper's scale: a template (the roots are examples). DROID gives
# delta end-effector actions in metres / radians per step already (embodiment franka); LIBERO's
# OSC commands need its units (embodiment franka_libero) and, for the LeRobot ports labelled
# 10 fps, the 20 Hz rate of its controller; AgileX joints are radians. Dual-arm : single-arm
# sampling mass 1 : 2. Each source needs repo_id and/or root, and maps any non-empty subset of
# `cameras` (a robot with one camera maps one; its samples' prompts then hold only that image).
repo_id: local/vlact_mixture
root: outputs/mixture
image_size: [224, 224]
chunk_size: 50
cameras: [observation.images.cam0, observation.images.cam1]
sources:
  - root: /data/droid_delta_eef
    embodiment: franka
    weight: 1
    cameras: {observation.images.exterior_image_1_left: observation.images.cam0, observation.images.wrist_image_left: observation.images.cam1}
  - repo_id: HuggingFaceVLA/libero
    embodiment: franka_libero
    fps: 20
    weight: 1
    cameras: {observation.images.image: observation.images.cam0, observation.images.image2: observation.images.cam1}
  - root: /data/interna1_agilex
    embodiment: agilex
    weight: 1
    cameras: {observation.images.cam_high: observation.images.cam0, observation.images.cam_left_wrist: observation.images.cam1}
