# The paper's Fig. 6 on the cheap CW10 continual-BC proxy (issue 18, items 4 and 5): ecd and
# random replay (pd) with 100 / 500 / 1000 pairs per task, 3 seeds, seeds outermost. The proxy
# is the retired bench/continual_bc.py's scale in the trainer (results/continual-bc: 50
# scripted demonstrations per task, 1500 cloning steps, one evaluation per task, 100
# distillation iterations from a random subset), at the library's defaults otherwise
# (Continual World's network constants, the paper's Eq. 1 as a sum). Random replay at each
# size asks item 5's question where the memory is small enough to matter. The cw10_bc_*.yaml
# files share one sweep directory and one records folder. Not run yet (2026-12-21): what a run
# costs and how well the trainer's bc learner does at this scale are the first runs' to tell
# (the retired bench took ~5 min a method-run on a fast 2-core machine).
#   ecd sweep configs/sweeps/cw10_bc_fig6.yaml
#   ecd report results/cw10-bc --out results/cw10-bc/report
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
  replay.memory_size: [1000, 100, 500]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
