# The pure-RL continual comparison of issue 18, item 3, at 50,000 steps per task: rl2.yaml's
# sequence and settings (handle-press-side then window-close, SAC from scratch, the library's
# defaults, distill_init subset) with a window long enough for each task's own success to reach
# 0.8: at 30k, finetune's seeds 1-2 learned handle-press-side to 0.6 and 0.2 only
# (results/rl2/README.md). Each seed's first task is learned once, by its finetune run, and
# every method that can branches from it (bit-identical to its own run; README, "Learning the
# first task once"). Measured: a trunk took 26 min beside a second training on a 2-core AMD EPYC
# (2026-12-24, ~60-100 steps/s per training); rl2's slower 2-core machine ran 10-13 steps/s.
#   ecd sweep configs/sweeps/rl2_50k.yaml
#   ecd report results/rl2-50k --out results/rl2-50k/report
name: rl2-50k
out: runs/sweeps/rl2-50k
records: results/rl2-50k
base:
  sequence: handle-press-side-v3,window-close-v3
  steps_per_task: 50000
  eval_every: 5000           # 10 evaluations per task window
  eval_episodes: 10          # + 1 deterministic, every task
  eval_workers: 1            # beside the training
  checkpoint_every: 10000
  replay:
    distill_init: subset     # the measured better initialisation (results/distill-fidelity)
grid:
  seed: [0, 1, 2]
  method: [finetune, ecd, pd, full, pd_krr, perfect_memory, agem]
# Each seed's first task is learned once, by its finetune run, which keeps it; every other
# method's new run that can (not perfect_memory: larger batches from the start) branches from
# there and equals its from-scratch run bit for bit (ecd_robot/continual/branching.py).
share_first_task: finetune
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
