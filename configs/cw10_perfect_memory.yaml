# Continual World's "Perfect Memory" (reservoir) baseline: every transition kept, batch 512.
# ecd train --config configs/cw10_perfect_memory.yaml --seed 0 --out runs/cw10-pm-s0
sequence: cw10
method: perfect_memory
steps_per_task: 1000000
perfect_memory_batch_size: 512
sac:
  update_backend: compiled  # autograd's gradients, ~1.5x the updates/s; compiles once (~20 s)
