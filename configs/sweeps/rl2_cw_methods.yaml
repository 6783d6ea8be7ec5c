# Issue 19's methods in the pure-RL comparison of rl2.yaml (same base, same records folder, so
# `ecd report results/rl2` puts them in one table): GPM, OFSS, MTT, PackNet, EWC, L2 and ClonEx,
# seed 0 first. The same sweep as rl2.yaml (its name and directory) with more methods: its
# finetune runs are rl2's, whose kept first tasks these runs branch from where they can; run it
# after rl2.yaml (one driver per sweep directory).
#   ecd sweep configs/sweeps/rl2_cw_methods.yaml
name: rl2
out: runs/sweeps/rl2
records: results/rl2
base:
  sequence: handle-press-side-v3,window-close-v3
  steps_per_task: 30000
  eval_every: 3000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 6000
  replay:
    distill_init: subset
grid:
  seed: [0, 1, 2]
  method: [finetune, clonex, packnet, ofss, mtt, gpm, ewc, l2]
share_first_task: finetune
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
