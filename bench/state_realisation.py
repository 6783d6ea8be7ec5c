"""How close tuple completion gets to a task's own states (issue 18, item 5).

Distillation methods (ecd, pd_krr, ofss, mtt) keep the states their realisation reaches, not the
states they distilled: the KL replays the old head at those. This bench realises states the
task really visits (scripted-expert episodes) with `StateSetter` and prints, per task, the
median realisation error, the share beyond the 1 cm tolerance (the "fallbacks" in a run's
memory_stats) and the median error of the hand, object and goal slots.

    python bench/state_realisation.py --tasks faucet-close-v3,handle-press-side-v3 --states 100

Compare two versions of the code in one window by running the same script with PYTHONPATH set
to a worktree of the other commit.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from ecd_robot.config import provenance
from ecd_robot.envs import CW10
from ecd_robot.envs.expert import load_or_collect
from ecd_robot.envs.metaworld_env import OBS12_INDICES
from ecd_robot.envs.state_setting import StateSetter

SLOTS = {"hand": slice(0, 3), "objects": slice(3, 9), "goal": slice(9, 12)}
TOLERANCE_M = 0.01  # complete_tuples' fallback threshold


def task_states(task: str, episodes: int, cache: Path, seed: int) -> np.ndarray:
    """12-D states of scripted-expert episodes (the task's own distribution)."""
    data = load_or_collect(task, episodes, noise=0.1, cache=cache, seed=seed)
    obs = np.asarray(data.obs)
    return obs if obs.shape[1] == 12 else obs[:, OBS12_INDICES]


def measure(task: str, states: np.ndarray, pool: int, seed: int) -> dict:
    t0 = time.perf_counter()
    setter = StateSetter(task, seed=seed, pool_size=pool)
    build_s = time.perf_counter() - t0
    errors, parts = [], {k: [] for k in SLOTS}
    t0 = time.perf_counter()
    for target in states:
        reached = setter.realise(target)
        errors.append(reached.error)
        for name, slot in SLOTS.items():
            parts[name].append(float(np.linalg.norm(reached.obs[slot] - target[slot])))
    errors_arr = np.asarray(errors)
    return {
        "task": task,
        "states": len(states),
        "median_error_mm": round(1000 * float(np.median(errors_arr)), 2),
        "beyond_1cm": round(float(np.mean(errors_arr > TOLERANCE_M)), 3),
        **{f"median_{k}_mm": round(1000 * float(np.median(v)), 2) for k, v in parts.items()},
        "pool": pool,
        "pool_build_s": round(build_s, 2),
        "realise_ms": round(1000 * (time.perf_counter() - t0) / len(states), 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default=",".join(CW10), help="comma-separated task names")
    parser.add_argument("--states", type=int, default=100, help="random states per task")
    parser.add_argument("--episodes", type=int, default=10, help="expert episodes to draw from")
    parser.add_argument("--pool", type=int, default=300, help="resets searched (state_pool)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", default=None, help="demo cache (default: a temporary one)")
    parser.add_argument("--out", default=None, help="append the rows to this .jsonl file")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    commit = provenance()["git_commit"][:7]
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(args.cache or tmp)
        for task in args.tasks.split(","):
            states = task_states(task, args.episodes, cache, args.seed)
            picked = states[rng.choice(len(states), min(args.states, len(states)), replace=False)]
            row = {"bench": "state_realisation", **measure(task, picked, args.pool, args.seed + 1),
                   "code_commit": commit}  # fmt: skip
            print(json.dumps(row), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
