# Issue 18, item 5 on the cheap CW10 continual-BC proxy of cw10_bc_fig6.yaml, at the
# distillation-fidelity benchmark's scale (results/distill-fidelity: KRR's fidelity win was
# measured there): 500 demonstrations per task (1e5 transitions) and 200 distillation
# iterations, ecd against random replay (pd) at 1000 pairs, 3 seeds. Collecting the
# demonstrations costs 1e6 scripted steps once (kept in the demo cache).
#   ecd sweep configs/sweeps/cw10_bc_scale.yaml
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
  replay: {distill_iterations: 200, distill_init: subset, memory_size: 1000}
grid:
  seed: [0, 1, 2]
  method: [ecd, pd]
  demo.demos: [500]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
