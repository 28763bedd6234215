"""`vlact-head-transfer`: the paper's head-transfer study (Fig. 2 and the appendix tables "Head
diversity reduces decoder lock-in" and "Same-head adaptation") as one resumable command of stock
`lerobot-train` / `lerobot-eval` runs, locally or on SLURM."""
