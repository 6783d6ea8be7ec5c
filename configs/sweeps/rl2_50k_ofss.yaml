# OFSS as distill/unrolled.py runs it from d92aa04 on: its inner network carried through 15
# iterations (replay.ofss_reset_every 15, networks of 20-300 steps). rl2_50k_cw_methods.yaml's
# ofss rows ran the rule before (a fresh network every iteration: recorded as 1). Branches from
# rl2_50k.yaml's finetune trunks, in the same sweep directory.
#   ecd sweep configs/sweeps/rl2_50k_ofss.yaml
#   ecd report results/rl2-50k --out results/rl2-50k/report
name: rl2-50k
out: runs/sweeps/rl2-50k
records: results/rl2-50k
base:
  sequence: handle-press-side-v3,window-close-v3
  method: ofss
  steps_per_task: 50000
  eval_every: 5000
  eval_episodes: 10
  eval_workers: 1
  checkpoint_every: 10000
  replay:
    distill_init: subset
grid:
  seed: [0, 1, 2]
  replay.ofss_reset_every: [15]
share_first_task: finetune  # rl2_50k.yaml's finetune runs of the same seed
resources: {cpus: 1, gpus: 0}
max_concurrent: 2
