# The demo's two-robot pre-training mixture (scripts/demo.sh, README "The recipe, step by step"):
# the LIBERO recording (single-arm Franka, OSC commands, two cameras) and the ALOHA recording
# (bimanual joint positions, one camera), mixed dual-arm : single-arm = 1 : 2 as in the paper.
# ALOHA has only its `top` view: its frames hold cam0 alone (a source maps the cameras it has).
# Roots are relative to where the command runs.
repo_id: local/vlact_demo_mixture
root: outputs/demo/mixture
image_size: [128, 128]
chunk_size: 10
cameras: [observation.images.cam0, observation.images.cam1]
sources:
  - root: outputs/demo/libero_demo
    repo_id: local/libero_demo
    embodiment: franka_libero
    weight: 2
    cameras: {observation.images.image: observation.images.cam0, observation.images.image2: observation.images.cam1}
  - root: outputs/demo/aloha_demo
    repo_id: local/aloha_demo
    embodiment: aloha
    weight: 1
    cameras: {observation.images.top: observation.images.cam0}
