# CW10 learned from demonstrations: each task's head is cloned from 50 scripted-expert episodes
# and four DAgger rounds (the current policy acts, the expert labels), and the paper's method
# (1000 KRR + Frechet distilled pairs per task, replayed through the KL) protects the old tasks.
# ecd train --config configs/cw10_dagger_ecd.yaml --seed 0 --out runs/cw10-dagger-ecd-s0
sequence: cw10
method: ecd
learner: dagger
steps_per_task: 5000       # cloning steps (batch 128) per task
eval_every: 2500           # 2 evaluations per task: mid-task and its end
eval_episodes: 10          # + 1 deterministic, every task (Continual World's protocol)
eval_workers: 0
checkpoint_every: 2500
sac:
  # The committed results/cw10-dagger table and policies/cw10-ecd were trained with torch's
  # network constants and the per-row KRR mean; kept here so this file reproduces them.
  # Continual World's constants (the defaults) are slope 0.2, epsilon 1e-3, init glorot.
  leaky_slope: 0.01
  layer_norm_eps: 1.0e-5
  network_init: torch
demo:
  demos: 50                # scripted expert episodes per task, action noise 0.1
  dagger_rounds: 4
  dagger_episodes: 10
replay:
  memory_size: 1000
  distill_iterations: 100
  distill_init: subset     # the measured better initialisation (results/distill-fidelity)
  krr_reduction: mean      # as the committed runs distilled (the paper's Eq. 1 is "sum")
