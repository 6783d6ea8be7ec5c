# Issue 18, item 5 on the cheap CW10 continual-BC proxy of cw10_bc_fig6.yaml: the KL term's
# direction. fig6's runs use the paper's KL(old || new), which divides by the new head's
# variance; its window means reached 354 and 7.6 in two pd runs, the second where a head was
# replaced (results/cw10-bc/README.md, "The KL term spikes"). KL(new || old) weighs errors by
# the old head's floored sigma instead. ecd and pd at 100 pairs (where the memory matters) and
# 1000 (the default), 3 seeds; the same sweep directory and records folder as fig6.
#   ecd sweep configs/sweeps/cw10_bc_kl_direction.yaml
name: cw10-bc
out: runs/sweeps/cw10-bc
records: results/cw10-bc
base:
  sequence: cw10
  learner: bc
  steps_per_task: 1500
  eval_every: 1500
  eval_episodes: 10
  eval_workers: 0
  checkpoint_every: 1500
  demo: {demos: 50}
  replay: {distill_iterations: 100, distill_init: subset}
grid:
  seed: [0, 1, 2]
  method: [ecd, pd]
  replay.memory_size: [100, 1000]
  replay.kl_direction: [new_old]   # a grid axis, so the runs' names differ from fig6's
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
