# The head-transfer benchmark on 2 CPU cores (docs/benchmarks.md, "The head-transfer study"): the
# paper's "same-head adaptation" row for OFT at toy scale. Rows: no pre-training, single-head (OFT)
# and head-diverse (OFT + PI + GR00T) pre-training on LIBERO-Object tasks 1-4 + ALOHA
# (configs/mixtures/bench_study.yaml); column: a fresh OFT head (reading the robot state) fine-tuned
# on 20 demonstrations of LIBERO-Object task 0, the learning benchmark's scale where success moves
# (bench/learning.py's VLAct flags). The backbone is the tiny random one (vlact-make-tiny-backbone):
# nothing in it is worth protecting, so pre-training freezes nothing. Paths are relative to where the
# command runs.
output_dir: outputs/bench_study/study
backbone: outputs/bench_study/tiny_backbone
pretrain:
  dataset: {repo_id: local/bench_study_mixture, root: outputs/bench_study/mixture}
  head_sets: [[], [oft], [oft, pi, gr00t]]
  flags:
    - '--steps=3000'
    - '--save_freq=3000'
    - '--policy.scheduler_decay_steps=3000'
    - '--batch_size=8'
    - '--num_workers=1'
    - '--log_freq=50'
    - '--policy.device=cpu'
    - '--policy.dtype=float32'
    - '--policy.image_size=[128,128]'
    - '--policy.chunk_size=10'
    - '--policy.n_action_steps=10'
    - '--policy.oft_hidden_dim=128'
    - '--policy.pi_width=64'
    - '--policy.pi_depth=2'
    - '--policy.pi_heads=4'
    - '--policy.pi_kv_heads=2'
    - '--policy.pi_head_dim=16'
    - '--policy.pi_mlp_dim=128'
    - '--policy.gr00t_width=64'
    - '--policy.gr00t_depth=2'
    - '--policy.gr00t_heads=4'
    - '--policy.optimizer_lr=1e-3'
    - '--policy.optimizer_lr_backbone=1e-4'
    - '--policy.scheduler_warmup_steps=50'
finetune:
  dataset: {repo_id: local/libero_t0, root: outputs/bench_study/libero_t0}
  heads: [oft]
  eval_split: 0.1
  flags:
    - '--steps=1000'
    - '--save_freq=1000'
    - '--policy.scheduler_decay_steps=1000'
    - '--batch_size=8'
    - '--num_workers=1'
    - '--log_freq=50'
    - '--policy.device=cpu'
    - '--policy.dtype=float32'
    - '--policy.image_size=[128,128]'
    - '--policy.chunk_size=10'
    - '--policy.n_action_steps=10'
    - '--policy.oft_hidden_dim=128'
    - '--policy.oft_use_state=true'
    - '--policy.optimizer_lr=1e-3'
    - '--policy.optimizer_lr_backbone=1e-4'
    - '--policy.scheduler_warmup_steps=50'
eval:
  - '--env.type=libero'
  - '--env.task=libero_object'
  - '--env.task_ids=[0]'
  - '--env.observation_height=128'
  - '--env.observation_width=128'
  - '--env.episode_length=280'
  - '--eval.n_episodes=10'
  - '--eval.batch_size=2'
  - '--policy.device=cpu'
rename_map: {observation.images.image: observation.images.cam0, observation.images.image2: observation.images.cam1}
