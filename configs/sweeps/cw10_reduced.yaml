# The reduced CW10 comparison committed in results/cw10-reduced/ (the paper's Tables I-III methods).
# Scale: 5k steps per task (the paper: 1M), 2 seeds (the paper: 3); sized to finish in about
# 2.5 hours on the 2-core CPU box with two runs at a time.
#   ecd sweep configs/sweeps/cw10_reduced.yaml
#   ecd report runs/sweeps/cw10-reduced --out results/cw10-reduced
name: cw10-reduced
out: runs/sweeps/cw10-reduced
base:
  sequence: cw10
  steps_per_task: 5000
  eval_every: 1250           # 4 evaluations per task window
  eval_episodes: 5           # + 1 deterministic, every task
  eval_workers: 0            # one process per run: two runs share the two cores
  checkpoint_every: 5000
  sac:
    start_steps: 1000        # CW: 10k uniform-random steps, a fifth of a 5k task here
    update_after: 1000
    update_backend: compiled
  replay:
    distill_iterations: 200
    distill_init: subset     # the measured better initialisation (results/distill-fidelity)
grid:
  method: [perfect_memory, ecd, finetune, full, pd, pd_krr]  # the order the runs went
  seed: [0, 1]
resources: {cpus: 1, gpus: 0}
