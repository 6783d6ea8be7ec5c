# The paper's Fig. 6 on the pure-RL sequence of rl2.yaml (issue 18, item 4, "where compute
# allows"): ecd with 100 and 500 distilled pairs per task (1000 is rl2.yaml's ecd),
# seed 0 first; the same base and records folder as rl2.yaml, so `ecd report results/rl2`
# draws the figure from them and rl2's ecd runs. rl2_fig6.yaml and rl2_fig7.yaml are the same
# sweep as rl2.yaml (its name and directory, one driver at a time): their runs branch from rl2's
# finetune runs of the same seed, which keep their first task.
#   ecd sweep configs/sweeps/rl2_fig6.yaml
name: rl2
out: runs/sweeps/rl2
records: results/rl2
base:
  sequence: handle-press-side-v3,window-close-v3
  method: ecd
  steps_per_task: 30000
  eval_every: 3000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 6000
  replay:
    distill_init: subset
grid:
  seed: [0, 1, 2]
  replay.memory_size: [100, 500]
share_first_task: finetune  # rl2.yaml's finetune runs of the same seed
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
