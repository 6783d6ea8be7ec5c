# rl2_cw_methods.yaml at 50,000 steps per task, for rl2_50k.yaml (its records, and where it says so
# its sweep directory, whose finetune runs it branches from). See rl2_cw_methods.yaml for what it runs.
#   ecd sweep configs/sweeps/rl2_50k_cw_methods.yaml
name: rl2-50k
out: runs/sweeps/rl2-50k
records: results/rl2-50k
base:
  sequence: handle-press-side-v3,window-close-v3
  steps_per_task: 50000
  eval_every: 5000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 10000
  replay:
    distill_init: subset
grid:
  seed: [0, 1, 2]
  method: [finetune, clonex, packnet, ofss, mtt, gpm, ewc, l2]
share_first_task: finetune
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
