# vlact-build-mixture input: two robots into one pre-training dataset (paper: dual-arm : single-arm
# sampling mass 1 : 2). Paths are examples; each source needs repo_id and/or root.
repo_id: local/vlact_mixture
root: outputs/mixture
image_size: [224, 224]
chunk_size: 50
cameras: [observation.images.cam0, observation.images.cam1]
sources:
  - repo_id: local/libero_demo
    root: outputs/demo/libero_demo
    embodiment: franka
    weight: 2
    cameras: {observation.images.image: observation.images.cam0, observation.images.image2: observation.images.cam1}
  - repo_id: local/agilex_data
    root: /data/agilex_data
    embodiment: agilex
    weight: 1
    cameras: {observation.images.cam_high: observation.images.cam0, observation.images.cam_left_wrist: observation.images.cam1}
