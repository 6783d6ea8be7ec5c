# The paper's Fig. 7 on the cheap CW10 continual-BC proxy of cw10_bc_fig6.yaml (issue 18, item
# 4): ecd at 1000 pairs with Frechet weights 0.1 / 10 / 100 / 1000 (weight 1 is fig6's), 3
# seeds; the same sweep directory and records folder.
#   ecd sweep configs/sweeps/cw10_bc_fig7.yaml
name: cw10-bc
out: runs/sweeps/cw10-bc
records: results/cw10-bc
base:
  sequence: cw10
  learner: bc
  method: ecd
  steps_per_task: 1500
  eval_every: 1500
  eval_episodes: 10
  eval_workers: 0
  checkpoint_every: 1500
  demo: {demos: 50}
  replay: {distill_iterations: 100, distill_init: subset, memory_size: 1000}
grid:
  seed: [0, 1, 2]
  replay.frechet_weight: [0.1, 10.0, 100.0, 1000.0]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
