"""Experience distillation in float64 against a float32 variant: time per iteration and the
distilled set's quality, on the same data, variants interleaved (ratios hold on a loaded
machine; absolute times do not).

The float32 variant computes the KRR's Gram matrix, its prediction and the original rows'
Frechet statistics (mean, covariance) in float32, then solves and takes square roots in float64
as before. Every validation (held-out KRR error, Frechet distance under the fixed validation
networks) runs the library's float64 code, so both variants are scored alike. One JSON line per
run, then a summary line. An experiment: the library itself stays float64 (kernels.py).

Usage: python bench/distill_precision.py [--task window-close-v3] [--iterations 40] [--reps 2]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch

import ecd_robot.distill.experience as experience
import ecd_robot.distill.kernels as kernels
from ecd_robot.envs.expert import collect_expert_data

FLOAT64 = (kernels.krr_fit_predict, experience.gaussian_stats)


def krr_fit_predict_f32(phi_d, y_d, phi_o, ridge):
    """kernels.krr_fit_predict's dual form with the products in float32, the solve in float64."""
    n = phi_d.shape[0]
    k_dd = (phi_d.float() @ phi_d.float().T).double()
    lam = ridge * torch.diagonal(k_dd).sum() / n
    alpha = torch.linalg.solve(k_dd + lam * torch.eye(n, dtype=torch.float64), y_d.double())
    return (phi_o.float() @ (phi_d.float().T @ alpha.float())).double()


def gaussian_stats_f32(x):
    x = x.float()
    mean = x.mean(0)
    centred = x - mean
    return mean.double(), (centred.T @ centred / (x.shape[0] - 1)).double()


FLOAT32 = (krr_fit_predict_f32, gaussian_stats_f32)
_evaluate = experience._evaluate


def use(variant) -> None:
    kernels.krr_fit_predict, experience.gaussian_stats = variant


def evaluate_in_float64(*args, **kwargs):
    """The validation always in the library's float64, whichever variant optimises."""
    current = (kernels.krr_fit_predict, experience.gaussian_stats)
    use(FLOAT64)
    try:
        return _evaluate(*args, **kwargs)
    finally:
        use(current)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="window-close-v3")
    parser.add_argument("--iterations", type=int, default=40)
    parser.add_argument("--reps", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = collect_expert_data(args.task, 50, noise=0.1, seed=0)
    experience._evaluate = evaluate_in_float64
    rows = []
    for rep in range(args.reps):
        for name, variant in (("float64", FLOAT64), ("float32", FLOAT32)):
            use(variant)
            cfg = experience.DistillConfig(iterations=args.iterations, val_every=args.iterations)
            started = time.perf_counter()
            result = experience.distill_experience(data.obs, data.action, cfg)
            row = {
                "variant": name, "rep": rep, "task": args.task, "source_rows": len(data.obs),
                "iterations": args.iterations,
                "s_per_iteration": round((time.perf_counter() - started) / args.iterations, 3),
                "val_krr_initial": round(result.log["initial"]["val_krr"], 5),
                "val_krr": round(result.log["final"]["val_krr"], 5),
                "val_frechet": round(result.log["final"]["val_frechet"], 4),
            }  # fmt: skip
            print(json.dumps(row), flush=True)
            rows.append(row)
    use(FLOAT64)

    def mean(name: str, key: str) -> float:
        values = [r[key] for r in rows if r["variant"] == name]
        return sum(values) / len(values)

    print(json.dumps({"summary": {
        "time_ratio_float32_over_float64": round(
            mean("float32", "s_per_iteration") / mean("float64", "s_per_iteration"), 3),
        "val_krr_float64": round(mean("float64", "val_krr"), 5),
        "val_krr_float32": round(mean("float32", "val_krr"), 5),
        "val_frechet_float64": round(mean("float64", "val_frechet"), 4),
        "val_frechet_float32": round(mean("float32", "val_frechet"), 4),
    }}))  # fmt: skip


if __name__ == "__main__":
    main()
