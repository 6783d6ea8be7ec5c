"""Experience distillation speed at the default settings: N source transitions -> 1000 pairs.

Prints one JSON line: seconds per iteration (KRR term, Frechet term, both), the projected and
the measured total for the default 500 iterations, and, in the same run, the time of the
10-task-free baseline pieces (one float64 1000x1000 Cholesky, one 256x256 eigvalsh) so the
figures can be judged against this machine.

Usage: python bench/distill_speed.py [--source 1000000] [--iterations 500] [--threads 1]
The source is Meta-World expert data (window-close, 10% action noise) tiled up to --source rows:
distillation cost does not depend on where rows come from, only on their count and width.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch

from ecd_robot.distill.experience import DistillConfig, distill_experience
from ecd_robot.envs.expert import collect_expert_data


def baseline_pieces() -> dict[str, float]:
    a = torch.randn(1000, 1000, dtype=torch.float64)
    spd = a @ a.T + 1000 * torch.eye(1000, dtype=torch.float64)
    b = torch.randn(256, 256, dtype=torch.float64)
    sym = b @ b.T
    t = time.perf_counter()
    for _ in range(5):
        torch.linalg.cholesky(spd)
    chol = (time.perf_counter() - t) / 5
    t = time.perf_counter()
    for _ in range(5):
        torch.linalg.eigvalsh(sym)
    eig = (time.perf_counter() - t) / 5
    return {"cholesky_1000_s": round(chol, 4), "eigvalsh_256_s": round(eig, 4)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=int, default=1_000_000)
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = collect_expert_data("window-close-v3", 50, noise=0.1, seed=0)
    reps = -(-args.source // len(data))
    obs = np.tile(data.obs, (reps, 1))[: args.source]
    action = np.tile(data.action, (reps, 1))[: args.source]
    timings = {}
    for name, weight in (("krr_only", 0.0), ("krr_frechet", 1.0)):
        cfg = DistillConfig(iterations=20, frechet_weight=weight, val_every=10)
        t = time.perf_counter()
        distill_experience(obs, action, cfg)
        timings[f"{name}_s_per_iteration"] = round((time.perf_counter() - t) / 20, 4)
    cfg = DistillConfig(iterations=args.iterations)
    t = time.perf_counter()
    result = distill_experience(obs, action, cfg)
    total = time.perf_counter() - t
    print(
        json.dumps(
            {
                "bench": "distill_speed",
                "source_rows": args.source,
                "size": cfg.size,
                "iterations": args.iterations,
                "torch_threads": args.threads,
                **timings,
                "total_s": round(total, 1),
                "iterations_run": result.log["iterations_run"],
                "val_krr_initial": round(result.log["initial"]["val_krr"], 5),
                "val_krr_final": round(result.log["final"]["val_krr"], 5),
                **baseline_pieces(),
            }
        )
    )


if __name__ == "__main__":
    main()
