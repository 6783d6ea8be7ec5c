"""How far a run's memories lie from real states (issue 18, item 5: do distilled states that lie
off the data manifold mislead the KL?).

For each task with a memory in RUN/memories: the distance from each memory state to its nearest
state of the task's demonstrations (the run's own, from the demo cache; DAgger states are not
kept), against the same distance for held-out real states (the demonstrations of another run
seed, same expert, same noise). Distances are Euclidean in the 12-D observation, and also in the
observation scaled per dimension by the demonstrations' standard deviation (so the gripper and
the positions count alike). A memory state counts as off the manifold when it is farther than the
99th percentile of the held-out states' distances. Per task also the Frechet distance between
Gaussian fits of the memory's states and the demonstrations' (is the memory distributed like the
task's states?), beside the held-out states' (other episodes: not a sampling baseline).

Prints one JSON line per task and one summary line.

Usage: python bench/memory_distance.py RUN --demos data/demos [--heldout-seed 1]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ecd_robot.config import TrainConfig, code_commit
from ecd_robot.envs.demos import DEMO_SEED_STREAM
from ecd_robot.envs.expert import ExpertDataset
from ecd_robot.envs.seeding import episode_seed


def demo_states(demos: Path, task: str, run_seed: int, index: int, config: TrainConfig):
    seed = episode_seed(run_seed, DEMO_SEED_STREAM, index, 0) % 2**31
    d = config.demo
    path = demos / f"{task}-{config.obs_layout}-e{d.demos}-n{d.demo_noise}-s{seed}.npz"
    if not path.is_file():
        raise SystemExit(f"no demonstrations at {path} (run seed {run_seed}): collect them first")
    return ExpertDataset.load(path).obs


def nearest(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Each point's distance to its nearest reference point (exact, in blocks)."""
    out = np.empty(len(points))
    ref_sq = (reference**2).sum(axis=1)
    for start in range(0, len(points), 256):
        block = points[start : start + 256]
        sq = (block**2).sum(axis=1)[:, None] + ref_sq[None, :] - 2 * block @ reference.T
        out[start : start + 256] = np.sqrt(np.maximum(sq.min(axis=1), 0.0))
    return out


def _sqrt_psd(matrix: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eigh(matrix)
    return (vectors * np.sqrt(np.clip(values, 0.0, None))) @ vectors.T


def frechet(a: np.ndarray, b: np.ndarray) -> float:
    """The Frechet distance between Gaussian fits of two state sets (Eq. 4 in state space).

    Exact, not `distill.kernels.frechet_distance`: that one floors small eigenvalues so its
    gradient stays finite, which shifts the value where dimensions are constant (zero padding).
    """
    mean_a, mean_b = a.mean(axis=0), b.mean(axis=0)
    cov_a, cov_b = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    root_a = _sqrt_psd(cov_a)
    middle = _sqrt_psd(root_a @ cov_b @ root_a)
    return float(((mean_a - mean_b) ** 2).sum() + np.trace(cov_a + cov_b - 2.0 * middle))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--demos", type=Path, default=Path("data/demos"))
    parser.add_argument("--heldout-seed", type=int, default=1)
    args = parser.parse_args()
    record = json.loads((args.run / "config.json").read_text())
    config = TrainConfig.from_dict(record["config"])
    rows = []
    for index, task in enumerate(record["tasks"]):
        memory_path = args.run / "memories" / f"task-{index:02d}-{task}.npz"
        if not memory_path.is_file():
            continue
        memory = np.load(memory_path)["obs"].astype(float)
        real = demo_states(args.demos, task, config.seed, index, config).astype(float)
        heldout = demo_states(args.demos, task, args.heldout_seed, index, config).astype(float)
        heldout = heldout[np.random.default_rng(0).choice(len(heldout), len(memory), False)]
        scale = np.maximum(real.std(axis=0), 1e-6)
        row = {"task": task, "memory": len(memory), "real": len(real)}
        for name, s in (("raw", np.ones(real.shape[1])), ("scaled", scale)):
            d_memory = nearest(memory / s, real / s)
            d_heldout = nearest(heldout / s, real / s)
            threshold = float(np.percentile(d_heldout, 99))
            row[name] = {
                "memory_median": round(float(np.median(d_memory)), 4),
                "memory_p90": round(float(np.percentile(d_memory, 90)), 4),
                "heldout_median": round(float(np.median(d_heldout)), 4),
                "heldout_p90": round(float(np.percentile(d_heldout, 90)), 4),
                "off_manifold": round(float((d_memory > threshold).mean()), 3),
                # Distributed like the task's states? A random memory (a subsample) is near 0;
                # the held-out states, other episodes with other start states, lie further.
                "frechet_memory": round(frechet(memory / s, real / s), 4),
                "frechet_heldout": round(frechet(heldout / s, real / s), 4),
            }
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps({
        "bench": "memory_distance", "run": str(args.run), "method": config.method,
        "run_seed": config.seed, "heldout_seed": args.heldout_seed, "commit": code_commit(),
        "run_commit": record.get("git_commit", "")[:7],
        "off_manifold_mean_scaled": round(float(np.mean([r["scaled"]["off_manifold"]
                                                          for r in rows])), 3),
        "frechet_memory_mean_scaled": round(float(np.mean([r["scaled"]["frechet_memory"]
                                                            for r in rows])), 4),
        "frechet_heldout_mean_scaled": round(float(np.mean([r["scaled"]["frechet_heldout"]
                                                             for r in rows])), 4),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
