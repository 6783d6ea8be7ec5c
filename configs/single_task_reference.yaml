# A single-task reference run for forward transfer (same SAC, one head).
# ecd train --config configs/single_task_reference.yaml --sequence single:hammer-v3 --out runs/ref-hammer-s0
sequence: single:window-close-v3
method: finetune
steps_per_task: 1000000
sac:
  update_backend: compiled  # autograd's gradients, ~1.5x the updates/s; compiles once (~20 s)
