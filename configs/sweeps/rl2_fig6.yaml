# The paper's Fig. 6 on the pure-RL sequence of rl2.yaml (issue 18, item 4, "where compute
# allows"): ecd with 100 and 500 distilled pairs per task (1000 is rl2.yaml's ecd),
# seed 0 first; the same base and records folder as rl2.yaml, so `ecd report results/rl2`
# draws the figure from them and rl2's ecd runs. rl2_fig6.yaml and rl2_fig7.yaml share one sweep
# directory (one driver at a time).
#   ecd sweep configs/sweeps/rl2_fig6.yaml
name: rl2-fig67
out: runs/sweeps/rl2-fig67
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
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
