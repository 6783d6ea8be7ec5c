# Single-task references for results/rl2 (issue 18, item 3): each task of the rl2 sequence
# alone, with the same SAC and steps, 3 seeds: the baseline of forward transfer in `ecd report`.
#   ecd sweep configs/sweeps/rl2_references.yaml
#   ecd report results/rl2 --out results/rl2/report   # the references sit beside the runs
name: rl2-references
out: runs/sweeps/rl2-references
records: results/rl2
base:
  method: finetune
  steps_per_task: 30000
  eval_every: 3000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 6000
grid:
  seed: [0, 1, 2]
  sequence: [single:handle-press-side-v3, single:window-close-v3]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
