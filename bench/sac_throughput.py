"""SAC throughput on this machine, against the compute-bound ceiling measured in the same run.

Prints one JSON line. Per SACConfig.update_backend (`backends`, all in one process):
- update_per_s: SAC updates/s with the Continual World network (4x256, 10 heads) at batch 128;
- flops_per_update: the GEMM FLOPs of one update as that backend computes it (torch's
  FlopCounterMode; autograd computes all ten heads' outputs, the others only the batch's head);
- ceiling_updates_per_s = GEMM rate / FLOPs per update, with the GEMM rate that of the
  update's dominant GEMM (128x256 @ 256x256, best of three, `gemm_gflops`);
- ratio_to_ceiling = update_per_s / ceiling (issue 2's target: >= 0.6), median over rounds;
  each round times the GEMM and then every backend, so drifting load hits both sides alike;
- update_per_s_with_kl, kl_overhead: the same with the `pd` KL term (memory batch 128) added.
And: compiled_gemm_only_ms_per_update, the compiled update's own GEMMs (same shapes and
transpositions) replayed alone, and its share of the update's time;
- env_steps_per_s: Meta-World v3 steps (random actions) through ContinualWorldEnv;
- eval_episodes_per_s: 200-step evaluation episodes through the real Evaluator (workers given).

Usage: python bench/sac_throughput.py [--threads 1] [--updates 300] [--rounds 10] [--eval-workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

from ecd_robot.config import SACConfig, TrainConfig
from ecd_robot.continual.evaluation import Evaluator
from ecd_robot.continual.memory import TaskMemory
from ecd_robot.continual.replay_methods import PolicyDistillation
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


class _RecordGemms(TorchDispatchMode):
    """Records every mm/addmm of one update with its operands' shapes and strides."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in (torch.ops.aten.mm.default, torch.ops.aten.addmm.default):
            layout = [(a.shape, a.stride()) for a in args if isinstance(a, torch.Tensor)]
            self.calls.append((func, layout))
        return func(*args, **(kwargs or {}))


def gemm_only_seconds(sac: SAC, buf: ReplayBuffer, rng, repeats: int = 20) -> float:
    """Time of the update's own GEMMs alone (same shapes and transpositions), per update."""
    with _RecordGemms() as recorder:
        sac.update(buf.sample(rng, 128, sac.device))
    operands = [
        (func, [torch.empty_strided(shape, stride).normal_() for shape, stride in layout])
        for func, layout in recorder.calls
    ]
    for func, tensors in operands:
        func(*tensors)
    t = time.perf_counter()
    for _ in range(repeats):
        for func, tensors in operands:
            func(*tensors)
    return (time.perf_counter() - t) / repeats


def filled_buffer(rng: np.random.Generator) -> ReplayBuffer:
    buf = ReplayBuffer(12, 4, 20_000)
    for _ in range(20_000):
        buf.add(rng.normal(size=12), rng.uniform(-1, 1, 4), rng.normal(), rng.normal(size=12), 0, 3)
    return buf


def kl_hooks(rng: np.random.Generator, sac: SAC) -> PolicyDistillation:
    """The `pd` method's hooks holding one old task's memory of 1000 (as after task 1)."""
    method = PolicyDistillation(TrainConfig(sequence="cw10", method="pd"), 10)
    n = 1000
    with torch.no_grad():
        obs = torch.randn(n, 12)
        mu, log_std = sac.actor(obs, torch.zeros(n, dtype=torch.long))
    arrays = {"obs": obs.numpy(), "next_obs": obs.numpy(), "mu_old": mu.numpy()}
    arrays["log_std_old"] = log_std.numpy()
    arrays["action"] = np.zeros((n, 4), np.float32)
    arrays["reward"] = arrays["done"] = np.zeros(n, np.float32)
    method.bank.add(TaskMemory(task_index=0, task_name="hammer-v3", **arrays))
    method._rng = rng
    return method


BACKENDS = ("autograd", "manual", "compiled")
TARGET_RATIO = 0.6  # issue 2: updates/s at least 0.6 of the compute-bound ceiling


def update_flops(sac: SAC, batch) -> float:
    """GEMM FLOPs of one update as this backend computes it. The compiled graph's GEMMs are C++
    calls the counter cannot see; it computes exactly the manual backend's, so count those."""
    if sac.config.update_backend == "compiled":
        sac = SAC(sac.spec, replace(sac.config, update_backend="manual"))
    with FlopCounterMode(display=False) as counter:
        sac.update(batch)
    return float(counter.get_total_flops())


def update_rates(updates: int, rounds: int) -> tuple[dict[str, dict[str, object]], float, float]:
    """Per update backend: updates/s without and with the pd KL term, its FLOPs per update, and
    its ratio to the ceiling; and the median GEMM rate and the compiled update's GEMM-only time.
    Each round times the reference GEMM and then every backend, so a machine that slows down
    during the run slows ceiling and updates alike; figures are the medians over rounds."""
    rng = np.random.default_rng(0)
    sacs = {
        b: SAC(NetworkSpec(12, 4, 10), replace(SACConfig(), update_backend=b)) for b in BACKENDS
    }
    buf = filled_buffer(rng)
    hooks = {b: kl_hooks(rng, sac) for b, sac in sacs.items()}
    flops = {b: update_flops(sac, buf.sample(rng, 128, sac.device)) for b, sac in sacs.items()}
    for b, sac in sacs.items():  # warm-up, and compilation for "compiled"
        for _ in range(30):
            sac.update(buf.sample(rng, 128, sac.device), hooks[b])
            sac.update(buf.sample(rng, 128, sac.device))
    per_round = max(1, updates // rounds)
    gemm, rate = [], {(b, kl): [] for b in BACKENDS for kl in (False, True)}
    for _ in range(rounds):
        gemm.append(gemm_rate(repeats=300))
        for b, sac in sacs.items():
            for use_kl in (False, True):
                t = time.perf_counter()
                for _ in range(per_round):
                    sac.update(buf.sample(rng, 128, sac.device), hooks[b] if use_kl else None)
                rate[b, use_kl].append(per_round / (time.perf_counter() - t))
    out: dict[str, dict[str, object]] = {}
    for b in BACKENDS:
        ratios = [r * flops[b] / g for r, g in zip(rate[b, False], gemm, strict=True)]
        plain, with_kl = statistics.median(rate[b, False]), statistics.median(rate[b, True])
        out[b] = {
            "update_per_s": round(plain, 1),
            "flops_per_update": flops[b],
            "ceiling_updates_per_s": round(statistics.median(gemm) / flops[b], 1),
            "ratio_to_ceiling": round(statistics.median(ratios), 3),
            "ratio_min_max": [round(min(ratios), 3), round(max(ratios), 3)],
            "update_per_s_with_kl": round(with_kl, 1),
            "kl_overhead": round(plain / with_kl - 1.0, 3),
        }
    # The compiled graph's GEMMs are C++ calls a dispatch mode cannot record; the manual
    # backend makes the same ones.
    gemm_only_s = gemm_only_seconds(sacs["manual"], buf, rng)
    return out, statistics.median(gemm), gemm_only_s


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
    parser.add_argument("--updates", type=int, default=300, help="per backend, over all rounds")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--env-steps", type=int, default=4000)
    parser.add_argument("--eval-workers", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rates, gemm, gemm_only_s = update_rates(args.updates, args.rounds)
    gemm_ms = round(gemm_only_s * 1e3, 2)
    best = max(BACKENDS, key=lambda b: rates[b]["ratio_to_ceiling"])
    print(
        json.dumps(
            {
                "bench": "sac_throughput",
                "torch_threads": args.threads,
                "rounds": args.rounds,
                "gemm_gflops": round(gemm / 1e9, 1),
                "backends": rates,
                "best_backend": best,
                "target_ratio": TARGET_RATIO,
                "target_met": rates[best]["ratio_to_ceiling"] >= TARGET_RATIO,
                "compiled_gemm_only_ms_per_update": gemm_ms,
                "compiled_gemm_share_of_update": round(
                    gemm_ms * rates["compiled"]["update_per_s"] / 1e3, 3
                ),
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
