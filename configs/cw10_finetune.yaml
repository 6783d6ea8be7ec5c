# Continual World CW10 at the benchmark's scale: 1M steps per task, evaluation every 20k steps.
# ecd train --config configs/cw10_finetune.yaml --seed 0 --out runs/cw10-finetune-s0
sequence: cw10
method: finetune
steps_per_task: 1000000
eval_every: 20000
eval_episodes: 10
checkpoint_every: 100000
sac:
  update_backend: compiled  # autograd's gradients, ~1.5x the updates/s; compiles once (~20 s)
