# Issue 19's methods (and the paper's finetune and full) on the cheap CW10 continual-BC proxy of
# cw10_bc_fig6.yaml, 3 seeds: its base at 1000 pairs per task, so fig6's ecd and pd runs at
# memory 1000 are the same table's rows. The same sweep directory and records folder.
#   ecd sweep configs/sweeps/cw10_bc_cw_methods.yaml
#   ecd report results/cw10-bc --out results/cw10-bc/report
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
  method: [finetune, full, clonex, ofss, mtt, packnet, ewc, l2, gpm]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
