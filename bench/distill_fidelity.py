"""Distillation fidelity (issue 3's offline benchmark): how well does a small memory stand in
for a task's full expert data?

For each task: collect scripted-expert transitions (with action noise), hold out 20% of the
episodes, build memories of each size with each selection/distillation rule, train a freshly
initialised CW policy network by behaviour cloning on the memory alone, and measure success in
the environment and action error on held-out states. The same network trained on the full data
is the reference. One JSON line per (task, method, size, seed), then a summary line.

Usage: python bench/distill_fidelity.py --tasks window-close-v3,push-v3 --sizes 100,1000 \
           --seeds 0 --episodes 500 --distill-iterations 100 --out results/distill_fidelity.jsonl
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
from ecd_robot.distill.selection import SELECTION_RULES, select_memory
from ecd_robot.distill.unrolled import UNROLLED_RULES, UnrolledConfig, distill_unrolled
from ecd_robot.envs.expert import load_or_collect
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec

METHODS = ("random", "herding", "kcenter", "krr", "krr_frechet", "mtt", "ofss")


def build_memory(method, obs, action, size, seed, iterations, init="random", krr_reduction="sum"):
    if method in SELECTION_RULES:
        idx = select_memory(method, obs, action, size, np.random.default_rng(seed))
        return obs[idx], action[idx]
    if method in UNROLLED_RULES:
        cfg = UnrolledConfig(rule=method, size=size, iterations=iterations, seed=seed, init=init)
        result = distill_unrolled(obs, action, cfg)
        return result.obs, result.action
    weight = 1.0 if method == "krr_frechet" else 0.0
    cfg = DistillConfig(
        size=size, frechet_weight=weight, iterations=iterations, seed=seed, init=init,
        krr_reduction=krr_reduction,
    )  # fmt: skip
    result = distill_experience(obs, action, cfg)
    return result.obs, result.action


def behaviour_clone(obs, action, seed, steps, batch=256):
    torch.manual_seed(seed)
    actor = MultiHeadActor(NetworkSpec(obs.shape[1], 4, 1))
    optimizer = torch.optim.Adam(actor.parameters(), lr=1e-3)
    x, y = torch.from_numpy(obs), torch.from_numpy(action)
    head = torch.zeros(min(batch, len(x)), dtype=torch.long)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(x), (len(head),), generator=gen)
        mu, _ = actor(x[idx], head)
        loss = (torch.tanh(mu) - y[idx]).square().sum(-1).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return actor


def success_rate(actor, task, episodes, seed):
    """Deterministic (tanh mu) success over `episodes` fresh initialisations."""
    evaluator = Evaluator((task,), "cw12", n_stochastic=0, n_deterministic=episodes, workers=0)
    return evaluator.evaluate(actor, seed)[0].success_deterministic


@torch.no_grad()
def action_error(actor, obs, action):
    mu, _ = actor(torch.from_numpy(obs), torch.zeros(len(obs), dtype=torch.long))
    return float((torch.tanh(mu) - torch.from_numpy(action)).square().sum(-1).mean())


def bench_task(task: str, args, sizes: list[int], seeds: list[int], done: set, emit) -> None:
    """Every (seed, size, method) row of one task not already in `done`."""
    data = load_or_collect(task, args.episodes, args.noise, args.cache)
    held_out = data.episode >= int(0.8 * args.episodes)
    train_obs, train_act = data.obs[~held_out], data.action[~held_out]
    test_obs, test_act = data.obs[held_out], data.action[held_out]

    def measure(method, size, seed, mem_obs, mem_act, build_s, started):
        actor = behaviour_clone(mem_obs, mem_act, seed, args.bc_steps)
        emit(
            {
                "task": task, "method": method, "size": size, "seed": seed,
                "init": args.init if method.startswith("krr") or method in UNROLLED_RULES else None,
                "krr_reduction": args.krr_reduction if method.startswith("krr") else None,
                "success": success_rate(actor, task, args.eval_episodes, seed),
                "action_mse": action_error(actor, test_obs, test_act),
                "build_s": round(build_s, 1),
                "total_s": round(time.perf_counter() - started, 1),
                "expert_success": data.success_rate,
            }
        )  # fmt: skip

    for seed in seeds:
        if (task, "full", "all", seed) not in done:
            t = time.perf_counter()
            measure("full", len(train_obs), seed, train_obs, train_act, 0.0, t)
        for size in sizes:
            for method in args.methods.split(","):
                if (task, method, size, seed) in done:
                    continue
                t = time.perf_counter()
                mem_obs, mem_act = build_memory(
                    method, train_obs, train_act, size, seed, args.distill_iterations, args.init,
                    args.krr_reduction,
                )  # fmt: skip
                measure(method, size, seed, mem_obs, mem_act, time.perf_counter() - t, t)


def row_key(row: dict) -> tuple:
    size = "all" if row["method"] == "full" else row["size"]
    return row["task"], row["method"], size, row["seed"]


def finished_rows(path: Path) -> list[dict]:
    """Rows already in `path` (a truncated last line from a kill is dropped)."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return [r for r in rows if "task" in r]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="window-close-v3,push-v3,faucet-close-v3,hammer-v3")
    parser.add_argument("--sizes", default="100,500,1000")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--episodes", type=int, default=500)  # 1e5 transitions
    parser.add_argument("--noise", type=float, default=0.1)
    parser.add_argument("--distill-iterations", type=int, default=300)
    parser.add_argument("--init", default="random", help="distillation init: random | subset")
    parser.add_argument("--krr-reduction", default="sum", help="Eq. 1 over the rows: sum | mean")
    parser.add_argument("--bc-steps", type=int, default=3000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--cache", type=Path, default=Path("data"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    sizes = [int(s) for s in args.sizes.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = finished_rows(args.out)  # an interrupted benchmark resumes: finished rows are kept
    done = {row_key(row) for row in rows}
    with args.out.open("a") as sink:

        def emit(row):
            rows.append(row)
            sink.write(json.dumps(row) + "\n")
            sink.flush()
            print(json.dumps(row), flush=True)

        for task in args.tasks.split(","):
            bench_task(task, args, sizes, seeds, done, emit)
    summary: dict[str, dict[str, float]] = {}
    for row in rows:
        key = f"{row['method']}@{row['size'] if row['method'] != 'full' else 'all'}"
        entry = summary.setdefault(key, {"success": [], "action_mse": []})
        entry["success"].append(row["success"])
        entry["action_mse"].append(row["action_mse"])
    print(
        json.dumps(
            {
                "bench": "distill_fidelity",
                "args": {k: str(v) for k, v in vars(args).items()},
                "mean": {
                    k: {m: round(float(np.mean(v[m])), 4) for m in v} for k, v in summary.items()
                },
            }
        )
    )


if __name__ == "__main__":
    main()
