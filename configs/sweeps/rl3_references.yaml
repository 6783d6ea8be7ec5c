# Single-task references for results/rl3 (issue 18, item 3): each task of the rl3 sequence
# alone, with the same SAC and steps, 3 seeds: the baseline of forward transfer in `ecd report`.
#   ecd sweep configs/sweeps/rl3_references.yaml
#   ecd report results/rl3 --out results/rl3/report   # the references sit beside the runs
name: rl3-references
out: runs/sweeps/rl3-references
records: results/rl3
base:
  method: finetune
  steps_per_task: 70000
  eval_every: 5000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 10000
grid:
  seed: [0, 1, 2]
  sequence: [single:faucet-close-v3, single:handle-press-side-v3, single:window-close-v3]
resources: {cpus: 1, gpus: 0}
max_concurrent: 1
