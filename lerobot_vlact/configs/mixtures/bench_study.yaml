# The pre-training mixture of the head-transfer benchmark (docs/benchmarks.md, "The head-transfer
# study"): LIBERO-Object tasks 1-4 and ALOHA transfer-cube, so that the downstream task (LIBERO-Object
# task 0, configs/studies/bench_libero_task0.yaml) is not in pre-training. Dual-arm : single-arm = 1 : 2
# as in the paper. Roots are relative to where the command runs.
repo_id: local/bench_study_mixture
root: outputs/bench_study/mixture
image_size: [128, 128]
chunk_size: 10
cameras: [observation.images.cam0, observation.images.cam1]
sources:
  - root: outputs/bench_study/libero_t1234
    repo_id: local/libero_t1234
    embodiment: franka_libero
    weight: 2
    cameras: {observation.images.image: observation.images.cam0, observation.images.image2: observation.images.cam1}
  - root: outputs/bench_study/aloha4
    repo_id: local/aloha4
    embodiment: aloha
    weight: 1
    cameras: {observation.images.top: observation.images.cam0}
