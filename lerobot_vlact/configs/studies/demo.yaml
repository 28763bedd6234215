# The head-transfer study on the demo's data (README, "The head-transfer study"): does head-diverse
# pre-training help a fresh head of either kind, against no pre-training? Rows: the pre-training
# head sets ([] = from scratch); columns: the fine-tuning heads. Paths are relative to where the
# command runs (the demo's working folder). `vlact-head-transfer configs/studies/demo.yaml`.
output_dir: outputs/demo/study
backbone: Qwen/Qwen3-VL-4B-Instruct
pretrain:
  dataset: {repo_id: local/vlact_demo_mixture, root: outputs/demo/mixture}
  head_sets: [[], [oft, pi, gr00t]]
  flags: [--policy.freeze_vision_encoder=true, --policy.freeze_llm_layers=0.5]
finetune:
  dataset: {repo_id: local/libero_demo, root: outputs/demo/libero_demo}
  heads: [oft, pi]
  eval_split: 0.1
  flags:
    - --steps=20000
    - --policy.oft_use_state=true
eval:
  - --env.type=libero
  - --env.task=libero_object
  - --env.task_ids=[0]
  - --eval.n_episodes=10
# LIBERO's cameras as the pre-trained policy names them (the recipe's step 3); the from-scratch row keeps LIBERO's
rename_map: {observation.images.image: observation.images.cam0, observation.images.image2: observation.images.cam1}
