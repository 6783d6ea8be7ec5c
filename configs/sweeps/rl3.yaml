# The pure-RL continual comparison at a scale where SAC learns (issue 18, item 3): the paper's
# protocol (SAC from scratch, no demonstrations) on three CW10 tasks in their CW10 order, each of
# which this SAC learns within 30-60k steps alone (results/single-task-50k,
# results/window-close-single, results/finetune-3task), at the library's defaults (Continual
# World's SAC and network, the paper's Eq. 1 as a sum) except the distillation's measured better
# initialisation. Seeds outermost, so every method's seed 0 finishes before any seed 1.
#   ecd sweep configs/sweeps/rl3.yaml              # again, on any machine: resumes; runs whose
#                                                  # records are committed in results/rl3 are done
#   ecd sweep configs/sweeps/rl3_references.yaml   # single-task references (forward transfer)
#   ecd report results/rl3 --out results/rl3/report
name: rl3
out: runs/sweeps/rl3
records: results/rl3
base:
  sequence: faucet-close-v3,handle-press-side-v3,window-close-v3
  steps_per_task: 70000      # faucet-close, the slowest, reached 0.8 at 50-60k alone (seed 0)
  eval_every: 5000
  eval_episodes: 10          # + 1 deterministic, every task
  eval_workers: 1            # beside the training, at niceness +10
  checkpoint_every: 10000
  replay:
    distill_init: subset     # the measured better initialisation (results/distill-fidelity)
grid:
  seed: [0, 1, 2]
  method: [finetune, ecd, pd, pd_krr, full, perfect_memory, agem]
resources: {cpus: 1, gpus: 0}
max_concurrent: 1            # one lane of the 2 cores; --max-concurrent 2 on a free machine
