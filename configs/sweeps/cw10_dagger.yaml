# CW10 learned from demonstrations (configs/cw10_dagger_ecd.yaml), every registered method that
# applies to a cloning learner, 3 seeds. One process per run, two runs at a time on 2 cores.
#   ecd sweep configs/sweeps/cw10_dagger.yaml        # again: resumes (finished runs skipped)
#   ecd report runs/sweeps/cw10-dagger --out results/cw10-dagger
name: cw10-dagger
out: runs/sweeps/cw10-dagger
base:
  sequence: cw10
  learner: dagger
  steps_per_task: 5000
  eval_every: 2500
  eval_episodes: 10
  eval_workers: 0
  checkpoint_every: 2500
  demo: {demos: 50, dagger_rounds: 4, dagger_episodes: 10}
  replay: {memory_size: 1000, distill_iterations: 100, distill_init: subset}
grid:
  method: [ecd, pd, finetune, full, pd_krr, coreset, icarl, agem, perfect_memory]
  seed: [0, 1, 2]
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
