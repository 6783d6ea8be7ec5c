"""OFSS's inner horizon: the held-out cloning error of its memory with a fresh inner network
every iteration (`--resets 1`, 20-step networks only) against one carried through N
iterations (15: networks of 20 to 300 steps, the held-out score's horizon).

Each row distils one task's scripted demonstrations (the CW10 proxy's: 50 episodes, noise 0.1,
the 12-D observation; collected into --demos if missing) into --size pairs from a random subset,
and prints JSON: the held-out error at the start and at the best iteration, the curve, seconds.

Usage: python bench/ofss_horizon.py --tasks push-back-v3,shelf-place-v3 --resets 1,15
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from ecd_robot.distill.unrolled import UnrolledConfig, distill_unrolled
from ecd_robot.envs import resolve_sequence
from ecd_robot.envs.demos import DemoSource


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="hammer-v3,push-back-v3,shelf-place-v3")
    parser.add_argument("--resets", default="1,15", help="inner_reset_every values to compare")
    parser.add_argument("--demos", type=Path, default=Path("data/demos"), help="the demo cache")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--size", type=int, default=1000)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--val-every", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="the demonstrations' run seed")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cw10 = resolve_sequence("cw10")
    source = DemoSource(episodes=args.episodes, directory=None, noise=0.1, cache=args.demos,
                        obs_layout="cw12", run_seed=args.seed)  # fmt: skip
    for task in args.tasks.split(","):
        # The proxy's demonstrations of this task: its seed follows its place in CW10.
        data = source.load(task, cw10.index(task) if task in cw10 else 0)
        for reset in map(int, args.resets.split(",")):
            cfg = UnrolledConfig(rule="ofss", size=args.size, iterations=args.iterations,
                                 init="subset", inner_reset_every=reset,
                                 val_every=args.val_every, seed=args.seed)  # fmt: skip
            result = distill_unrolled(data.obs, data.action, cfg)
            log = result.log
            row = {
                "task": task, "inner_reset_every": reset, "rows": len(data.obs),
                "val_mse_initial": round(log["initial"]["val_mse"], 4),
                "val_mse_best": round(log["final"]["val_mse"], 4),
                "best_iteration": log["best_iteration"],
                "val_mse_last": round(log["curve"][-1]["val_mse"], 4),
                "seconds": log["seconds"],
                "curve": [(c["iteration"], round(c["val_mse"], 4)) for c in log["curve"]],
            }  # fmt: skip
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
