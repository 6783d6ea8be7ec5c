# Issue 18, item 5 on the cheap CW10 continual-BC proxy of cw10_bc_fig6.yaml: does the KL's
# weight move ecd against random replay? ecd and pd at 1000 pairs with the cloning KL weighted
# 0.1 / 10 (1 is fig6's), 3 seeds; the same sweep directory and records folder. The scale
# (1e5 transitions, 200 iterations) and Eq. 1's mean are cw10_bc_scale.yaml and
# cw10_bc_mean.yaml.
#   ecd sweep configs/sweeps/cw10_bc_item5.yaml
name: cw10-bc
out: runs/sweeps/cw10-bc
records: results/cw10-bc
base:
  sequence: cw10
  learner: bc
  steps_per_task: 1500
  eval_every: 1500
  eval_episodes: 10
  eval_workers: 0
  checkpoint_every: 1500
  demo: {demos: 50}
  replay: {distill_iterations: 100, distill_init: subset, memory_size: 1000}
grid:
  seed: [0, 1, 2]
  method: [ecd, pd]
  demo.bc_kl_weight: [0.1, 10.0]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
