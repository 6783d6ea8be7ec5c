# OFSS on the CW10 continual-BC proxy as distill/unrolled.py runs it from d92aa04 on: its inner
# network carried through 15 iterations (replay.ofss_reset_every 15, networks of 20-300 steps).
# cw10_bc_cw_methods.yaml's ofss rows ran the rule before (a fresh network every iteration:
# recorded as 1). The same base, sweep directory and records folder.
#   ecd sweep configs/sweeps/cw10_bc_ofss.yaml
#   ecd report results/cw10-bc --out results/cw10-bc/report
name: cw10-bc
out: runs/sweeps/cw10-bc
records: results/cw10-bc
base:
  sequence: cw10
  learner: bc
  method: ofss
  steps_per_task: 1500
  eval_every: 1500
  eval_episodes: 10
  eval_workers: 0
  checkpoint_every: 1500
  demo: {demos: 50}
  replay: {distill_iterations: 100, distill_init: subset, memory_size: 1000}
grid:
  seed: [0, 1, 2]
  replay.ofss_reset_every: [15]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
