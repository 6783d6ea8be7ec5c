# rl2_fig6.yaml at 50,000 steps per task, for rl2_50k.yaml (its records, and where it says so
# its sweep directory, whose finetune runs it branches from). See rl2_fig6.yaml for what it runs.
#   ecd sweep configs/sweeps/rl2_50k_fig6.yaml
name: rl2-50k
out: runs/sweeps/rl2-50k
records: results/rl2-50k
base:
  sequence: handle-press-side-v3,window-close-v3
  method: ecd
  steps_per_task: 50000
  eval_every: 5000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 10000
  replay:
    distill_init: subset
grid:
  seed: [0, 1, 2]
  replay.memory_size: [100, 500]
share_first_task: finetune  # rl2_50k.yaml's finetune runs of the same seed
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
