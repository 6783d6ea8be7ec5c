# The paper's Fig. 6 on the CW10 continual-BC proxy (issue 18): ecd with 100, 500 and 1000
# distilled pairs per task, 3 seeds, at the library's defaults (Continual World's network
# constants, the paper's Eq. 1 as a sum, so the Frechet weight has the paper's meaning; the
# committed results/cw10-dagger runs used torch's constants and the per-row mean).
# Fig. 7 (cw10_dagger_fig7.yaml) shares this sweep's directory and its 1000-pair runs.
#   ecd sweep configs/sweeps/cw10_dagger_fig6.yaml    # again: resumes (finished runs skipped)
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
  replay: {distill_iterations: 100, distill_init: subset, frechet_weight: 1.0}
grid:
  replay.memory_size: [1000, 100, 500]
  seed: [0, 1, 2]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
