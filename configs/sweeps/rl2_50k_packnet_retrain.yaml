# Does PackNet keep its first task under RL when its kept weights are retrained for a whole
# task's steps? In rl2_50k_cw_methods.yaml it retrains for Continual World's 0.1 of a task
# (5,000 steps here), and seed 2 lost handle-press-side at its pruning (0.7 -> 0.0-0.3); on the
# continual-BC proxy a whole task's retraining lifted PackNet from 0.63 to 0.74
# (cw10_bc_packnet_retrain.yaml). Here 50,000 steps (reg.packnet_retrain_fraction 1.0). PackNet
# needs the autograd backend, so it learns both tasks itself (no branch from the trunk).
#   ecd sweep configs/sweeps/rl2_50k_packnet_retrain.yaml
#   ecd report results/rl2-50k --out results/rl2-50k/report
name: rl2-50k
out: runs/sweeps/rl2-50k
records: results/rl2-50k
base:
  sequence: handle-press-side-v3,window-close-v3
  method: packnet
  steps_per_task: 50000
  eval_every: 5000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 10000
  replay:
    distill_init: subset
grid:
  seed: [0, 1, 2]
  reg.packnet_retrain_fraction: [1.0]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
