# The pure-RL continual comparison at a scale where SAC learns (issue 18, item 3): the paper's
# protocol (SAC from scratch, no demonstrations) on two CW10 tasks in their CW10 order, each
# learned by this SAC within 30k steps (results/single-task-50k: handle-press-side 0.9 at 20k,
# 1.0 from 30k; results/finetune-3task: window-close 1.0 within 10k steps of its window after
# another task), at the library's defaults (Continual World's SAC and network, the paper's Eq. 1
# as a sum) except the distillation's measured better initialisation. Sized for a slow 2-core
# CPU (about 20 SAC updates/s per core): 50-70 min a run. Seeds outermost, so every method's
# seed 0 finishes before any seed 1.
#   ecd sweep configs/sweeps/rl2.yaml              # again, on any machine: resumes; runs whose
#                                                  # records are committed in results/rl2 are done
#   ecd sweep configs/sweeps/rl2_references.yaml   # single-task references (forward transfer)
#   ecd report results/rl2 --out results/rl2/report
name: rl2
out: runs/sweeps/rl2
records: results/rl2
base:
  sequence: handle-press-side-v3,window-close-v3
  steps_per_task: 30000
  eval_every: 3000           # 10 evaluations per task window
  eval_episodes: 10          # + 1 deterministic, every task
  eval_workers: 1            # beside the training
  checkpoint_every: 6000
  replay:
    distill_init: subset     # the measured better initialisation (results/distill-fidelity)
grid:
  # Seed 0 only from 2026-12-21: seeds 1-2's finetune learned handle-press-side to 0.6 and 0.2 by
  # the end of its 30k window (results/rl2/README.md): the comparison moved to rl2_50k.yaml, and
  # this sweep is its one-seed pilot. Their finished finetune records stay in results/rl2.
  seed: [0]
  method: [finetune, ecd, pd, full, pd_krr, perfect_memory, agem]
# Each seed's first task is learned once, by its finetune run, which keeps it; every other
# method's new run that can (not perfect_memory: larger batches from the start) branches from
# there and equals its from-scratch run bit for bit (ecd_robot/continual/branching.py).
share_first_task: finetune
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
