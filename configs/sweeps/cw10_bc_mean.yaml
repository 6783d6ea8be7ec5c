# Issue 18, items 2 and 5 on the cheap CW10 continual-BC proxy of cw10_bc_fig6.yaml: ecd at
# 1000 pairs with Eq. 1's KRR term as the per-row mean (how runs before krr_reduction
# distilled) instead of the paper's sum (fig6's ecd), 3 seeds.
#   ecd sweep configs/sweeps/cw10_bc_mean.yaml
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
  method: ecd
  demo: {demos: 50}
  replay: {distill_iterations: 100, distill_init: subset, memory_size: 1000}
grid:
  seed: [0, 1, 2]
  replay.krr_reduction: [mean]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
