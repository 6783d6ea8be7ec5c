# The paper's Fig. 7 on the CW10 continual-BC proxy (issue 18): ecd with Frechet weights 0.1,
# 10, 100 and 1000 (the paper's grid; weight 1 is Fig. 6's 1000-pair runs, in the same sweep
# directory), 1000 distilled pairs per task, 3 seeds, at the library's defaults (the paper's
# Eq. 1 as a sum, so the weight balances Eq. 5 as the paper's does).
#   ecd sweep configs/sweeps/cw10_dagger_fig7.yaml    # after or beside fig6: same directory
#   ecd report runs/sweeps/cw10-dagger-fig67/runs --out results/cw10-dagger-fig67/report
name: cw10-dagger-fig67
out: runs/sweeps/cw10-dagger-fig67
base:
  sequence: cw10
  method: ecd
  learner: dagger
  steps_per_task: 5000
  eval_every: 2500
  eval_episodes: 10
  eval_workers: 0
  checkpoint_every: 2500
  demo: {demos: 50, dagger_rounds: 4, dagger_episodes: 10}
  replay: {memory_size: 1000, distill_iterations: 100, distill_init: subset}
grid:
  replay.frechet_weight: [0.1, 1000, 10, 100]
  seed: [0, 1, 2]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
