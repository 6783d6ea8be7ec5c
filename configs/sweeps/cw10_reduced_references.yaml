# Single-task reference runs at the scale of cw10_reduced.yaml, for its forward transfer.
#   ecd sweep configs/sweeps/cw10_reduced_references.yaml
#   ecd report runs/sweeps/cw10-reduced runs/sweeps/cw10-reduced-references --out results/cw10-reduced
# (At the paper's scale: `ecd sweep cw10-references`, 1M steps, 3 seeds.)
name: cw10-reduced-references
out: runs/sweeps/cw10-reduced-references
base:
  method: finetune
  steps_per_task: 5000
  eval_every: 1250
  eval_episodes: 5
  eval_workers: 0
  checkpoint_every: 5000
  sac:
    start_steps: 1000
    update_after: 1000
    update_backend: compiled
grid:
  sequence: [single:hammer-v3, single:push-wall-v3, single:faucet-close-v3, single:push-back-v3,
             single:stick-pull-v3, single:handle-press-side-v3, single:push-v3,
             single:shelf-place-v3, single:window-close-v3, single:peg-unplug-side-v3]
  seed: [0, 1]
resources: {cpus: 1, gpus: 0}
