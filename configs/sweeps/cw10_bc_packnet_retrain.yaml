# Does PackNet lose hammer on the CW10 continual-BC proxy for want of retraining? Its rows in
# cw10_bc_cw_methods.yaml retrain the kept weights for Continual World's 0.1 of a task's steps:
# 150 updates on this proxy, and hammer (pruned to its largest tenth) fell 1.0 -> 0.0 at its
# first pruning in seeds 0 and 1. Here a whole task's steps (1500). The same base, sweep
# directory and records folder.
#   ecd sweep configs/sweeps/cw10_bc_packnet_retrain.yaml
#   ecd report results/cw10-bc --out results/cw10-bc/report
name: cw10-bc
out: runs/sweeps/cw10-bc
records: results/cw10-bc
base:
  sequence: cw10
  learner: bc
  method: packnet
  steps_per_task: 1500
  eval_every: 1500
  eval_episodes: 10
  eval_workers: 0
  checkpoint_every: 1500
  demo: {demos: 50}
  replay: {distill_iterations: 100, distill_init: subset, memory_size: 1000}
grid:
  seed: [0, 1]
  reg.packnet_retrain_fraction: [1.0]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
