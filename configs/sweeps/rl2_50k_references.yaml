# rl2_references.yaml at 50,000 steps per task, for rl2_50k.yaml (its records, and where it says so
# its sweep directory, whose finetune runs it branches from). See rl2_references.yaml for what it runs.
#   ecd sweep configs/sweeps/rl2_50k_references.yaml
name: rl2-50k-references
out: runs/sweeps/rl2-50k-references
records: results/rl2-50k
base:
  method: finetune
  steps_per_task: 50000
  eval_every: 5000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 10000
grid:
  seed: [0, 1, 2]
  sequence: [single:handle-press-side-v3, single:window-close-v3]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
