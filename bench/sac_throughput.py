"""SAC throughput on this machine, against the compute-bound ceiling measured in the same run.

Prints one JSON line:
- update_per_s: SAC updates/s with the Continual World network (4x256, 10 heads) at batch 128;
- flops_per_update: counted by torch's FlopCounterMode (GEMMs) for one real update;
- gemm_gflops: the measured rate of the update's dominant GEMM (128x256 @ 256x256);
- ceiling_updates_per_s = gemm rate / flops per update; ratio = update_per_s / ceiling;
- env_steps_per_s: Meta-World v3 steps (random actions) through ContinualWorldEnv;
- eval_episodes_per_s: 200-step evaluation episodes through the real Evaluator (workers given).

Usage: python bench/sac_throughput.py [--threads 1] [--updates 300] [--eval-workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from ecd_robot.config import SACConfig
from ecd_robot.continual.evaluation import Evaluator
from ecd_robot.envs import ContinualWorldEnv
from ecd_robot.rl.networks import NetworkSpec
from ecd_robot.rl.replay import ReplayBuffer
from ecd_robot.rl.sac import SAC


def gemm_rate(repeats: int = 3000) -> float:
    a, b = torch.randn(128, 256), torch.randn(256, 256)
    for _ in range(50):
        a @ b
    best = 0.0
    for _ in range(3):  # best of three: the ceiling is what the hardware can do
        t = time.perf_counter()
        for _ in range(repeats):
            a @ b
        best = max(best, 2 * 128 * 256 * 256 * repeats / (time.perf_counter() - t))
    return best


def filled_buffer(rng: np.random.Generator) -> ReplayBuffer:
    buf = ReplayBuffer(12, 4, 20_000)
    for _ in range(20_000):
        buf.add(rng.normal(size=12), rng.uniform(-1, 1, 4), rng.normal(), rng.normal(size=12), 0, 3)
    return buf


def update_rate(updates: int) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    sac = SAC(NetworkSpec(12, 4, 10), SACConfig())
    buf = filled_buffer(rng)
    with FlopCounterMode(display=False) as counter:
        sac.update(buf.sample(rng, 128, sac.device))
    for _ in range(30):
        sac.update(buf.sample(rng, 128, sac.device))
    t = time.perf_counter()
    for _ in range(updates):
        sac.update(buf.sample(rng, 128, sac.device))
    return updates / (time.perf_counter() - t), float(counter.get_total_flops())


def env_rate(steps: int) -> float:
    env = ContinualWorldEnv("push-v3", seed=0)
    rng = np.random.default_rng(0)
    env.reset()
    t = time.perf_counter()
    for _ in range(steps):
        if env.step(rng.uniform(-1, 1, 4)).truncated:
            env.reset()
    return steps / (time.perf_counter() - t)


def eval_rate(workers: int) -> float:
    tasks = ("push-v3", "window-close-v3", "faucet-close-v3", "hammer-v3")
    evaluator = Evaluator(tasks, "cw12", 10, 1, workers)
    sac = SAC(NetworkSpec(12, 4, len(tasks)), SACConfig())
    evaluator.evaluate(sac.actor, seed=0)  # warm-up: worker start and env construction
    t = time.perf_counter()
    evaluator.evaluate(sac.actor, seed=1)
    elapsed = time.perf_counter() - t
    evaluator.close()
    return len(tasks) * 11 / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--env-steps", type=int, default=4000)
    parser.add_argument("--eval-workers", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    gemm = gemm_rate()
    updates_per_s, flops = update_rate(args.updates)
    ceiling = gemm / flops
    print(
        json.dumps(
            {
                "bench": "sac_throughput",
                "torch_threads": args.threads,
                "update_per_s": round(updates_per_s, 1),
                "flops_per_update": flops,
                "gemm_gflops": round(gemm / 1e9, 1),
                "ceiling_updates_per_s": round(ceiling, 1),
                "ratio_to_ceiling": round(updates_per_s / ceiling, 3),
                "env_steps_per_s": round(env_rate(args.env_steps), 1),
                "eval_workers": args.eval_workers,
                "eval_episodes_per_s": round(eval_rate(args.eval_workers), 2),
                "torch": torch.__version__,
                "cpu_count": os.cpu_count(),
                "machine": platform.machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
