"""Continual behaviour cloning on a task sequence (issue 3's second offline benchmark).

The multi-head CW policy network learns the tasks in order from scripted-expert data (one head
per task, behaviour cloning on tanh(mu)); after each task, the method's memory of it is built
and, while later tasks are learned, replayed through the same KL policy distillation the RL
methods use (--kl-weight, default 1: the BC loss is O(0.1), not SAC's scale, so not 1e4).
After every task all tasks are evaluated in the environment.
One JSON line per (method, task finished) with the per-task success, then a summary line with
each method's final average success and forgetting (Continual World's definitions, on the
after-each-task evaluations).

Usage: python bench/continual_bc.py --sequence cw10 --methods finetune,random,kcenter,krr,ecd,full \
           --episodes 100 --bc-steps 1500 --out results/continual-bc/rows.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch

from ecd_robot.continual.evaluation import Evaluator
from ecd_robot.distill.experience import DistillConfig, distill_experience
from ecd_robot.distill.policy_distillation import distillation_loss
from ecd_robot.distill.selection import SELECTION_RULES, select_memory
from ecd_robot.envs import resolve_sequence
from ecd_robot.envs.expert import load_or_collect
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec


def memory_states(method, data, size, seed, iterations, init="random") -> np.ndarray:
    if method == "full":
        return data.obs
    if method in SELECTION_RULES:
        idx = select_memory(method, data.obs, data.action, size, np.random.default_rng(seed))
        return data.obs[idx]
    weight = 1.0 if method == "ecd" else 0.0  # "krr": no Frechet term
    cfg = DistillConfig(
        size=size, frechet_weight=weight, iterations=iterations, seed=seed, init=init
    )
    return distill_experience(data.obs, data.action, cfg).obs


def evaluate(actor, tasks, episodes, seed) -> list[float]:
    """Deterministic (tanh mu) success of every head on its task."""
    evaluator = Evaluator(tasks, "cw12", n_stochastic=0, n_deterministic=episodes, workers=0)
    return [r.success_deterministic for r in evaluator.evaluate(actor, seed)]


def run_method(method, tasks, datasets, args) -> list[list[float]]:
    torch.manual_seed(args.seed)
    actor = MultiHeadActor(NetworkSpec(12, 4, len(tasks)))
    gen = torch.Generator().manual_seed(args.seed)
    memories: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]] = []
    after_each: list[list[float]] = []
    for i, data in enumerate(datasets):
        optimizer = torch.optim.Adam(actor.parameters(), lr=1e-3)  # reset per task, as in CW
        x, y = torch.from_numpy(data.obs), torch.from_numpy(data.action)
        head = torch.full((args.batch,), i, dtype=torch.long)
        if memories:
            m_obs = torch.cat([m[0] for m in memories])
            m_task = torch.cat([m[1] for m in memories])
            m_mu = torch.cat([m[2] for m in memories])
            m_ls = torch.cat([m[3] for m in memories])
        for _ in range(args.bc_steps):
            idx = torch.randint(0, len(x), (args.batch,), generator=gen)
            mu, _ = actor(x[idx], head)
            loss = (torch.tanh(mu) - y[idx]).square().sum(-1).mean()
            if memories and method != "finetune":
                j = torch.randint(0, len(m_obs), (args.batch,), generator=gen)
                kl = distillation_loss(actor, m_obs[j], m_task[j], m_mu[j], m_ls[j])
                loss = loss + args.kl_weight * kl
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        started = time.perf_counter()
        if method != "finetune":
            states = memory_states(
                method, data, args.size, args.seed + i, args.distill_iterations, args.init
            )
            s = torch.from_numpy(np.asarray(states, dtype=np.float32))
            t = torch.full((len(s),), i, dtype=torch.long)
            with torch.no_grad():
                mu, log_std = actor(s, t)
            memories.append((s, t, mu, log_std))
        build = time.perf_counter() - started
        success = evaluate(actor, tasks, args.eval_episodes, args.seed)
        after_each.append(success)
        row = {"method": method, "finished_task": i, "task": tasks[i], "success": success,
               "memory_build_s": round(build, 1)}  # fmt: skip
        print(json.dumps(row), flush=True)
        with args.out.open("a") as sink:
            sink.write(json.dumps(row) + "\n")
    return after_each


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequence", default="cw10")
    parser.add_argument("--methods", default="finetune,random,kcenter,krr,ecd,full")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--noise", type=float, default=0.1)
    parser.add_argument("--size", type=int, default=1000)
    parser.add_argument("--bc-steps", type=int, default=1500)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--kl-weight", type=float, default=1.0)
    parser.add_argument("--distill-iterations", type=int, default=100)
    parser.add_argument("--init", default="random", help="distillation init: random | subset")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", type=Path, default=Path("data"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tasks = resolve_sequence(args.sequence)
    started = time.perf_counter()
    datasets = [load_or_collect(task, args.episodes, args.noise, args.cache) for task in tasks]
    summary = {}
    for method in args.methods.split(","):
        t = time.perf_counter()
        after = np.array(run_method(method, tasks, datasets, args))
        final = after[-1]
        forgetting = [after[i, i] - final[i] for i in range(len(tasks))]
        summary[method] = {
            "average_success": round(float(final.mean()), 3),
            "forgetting": round(float(np.mean(forgetting)), 3),
            "seconds": round(time.perf_counter() - t, 1),
        }
    print(
        json.dumps(
            {
                "bench": "continual_bc",
                "args": {k: str(v) for k, v in vars(args).items()},
                "expert_success": [round(d.success_rate, 2) for d in datasets],
                "summary": summary,
                "total_s": round(time.perf_counter() - started, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
