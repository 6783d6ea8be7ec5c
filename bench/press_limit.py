"""The control stack's press limit on the simulated UR5e: each episode seed run twice, without
and with `ControlConfig.press_limit`, through the full pipeline (camera, ArUco, policy, IK,
safety, MuJoCo arm). Prints, per task and setting, success, protective stops and the largest
net contact force on the gripper (what the controller's 150 N stop tests), one JSON line per
episode and a summary line per task and setting.

Usage: python bench/press_limit.py --policy cw10-ecd --tasks push-v3,hammer-v3 --seeds 7000-7009
       [--limit 40] [--ground-truth-calibration]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from trace_episode import ForceProbe  # the episode tracer's driver, in bench/ beside this

from ecd_robot.deploy.policies import open_policy
from ecd_robot.deploy.randomize import driver_options
from ecd_robot.deploy.sim import SimDeployment, calibrated_camera

DEPLOYED_TASKS = ("push-v3", "push-back-v3", "push-wall-v3", "shelf-place-v3", "hammer-v3")


def seed_range(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def run(task: str, policy: str, seeds: list[int], limit: float | None, truth: bool) -> dict:
    camera = None if truth else calibrated_camera(task)
    deployment = SimDeployment(task, open_policy(policy).head(task), calibration=camera,
                               press_limit=limit)  # fmt: skip
    # A fresh probe each episode: its peak is the episode's largest net force on the gripper.
    deployment._new_driver = lambda draw=None: ForceProbe(
        model=deployment.model, gripper_speed=deployment.gripper_speed,
        grip_force=deployment.scene.grip_force, **driver_options(draw),
    )  # fmt: skip
    rows = []
    try:
        for seed in seeds:
            result = deployment.run_episode(seed)
            driver = deployment.driver
            row = {"task": task, "press_limit": limit, "seed": seed, "success": result.success,
                   "ended_by": result.ended_by, "steps": result.steps,
                   "peak_force_n": round(driver.peak, 1),
                   "stop_reason": driver.protective_stop_reason,
                   "yielded": any(e.rule == "press_limit" for e in result.events)}  # fmt: skip
            print(json.dumps(row), flush=True)
            rows.append(row)
    finally:
        deployment.close()
    n = len(rows)
    return {"task": task, "press_limit": limit, "episodes": n,
            "success": sum(r["success"] for r in rows) / n,
            "protective_stops": sum(bool(r["stop_reason"]) for r in rows),
            "yielded": sum(r["yielded"] for r in rows),
            "median_peak_force_n": sorted(r["peak_force_n"] for r in rows)[n // 2],
            "max_peak_force_n": max(r["peak_force_n"] for r in rows)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="scripted", help="'scripted' or a policy reference")
    parser.add_argument("--tasks", default=",".join(DEPLOYED_TASKS))
    parser.add_argument("--seeds", default="7000-7009", help="FIRST-LAST episode seeds")
    parser.add_argument("--limit", type=float, default=40.0, help="the press limit tried, N")
    parser.add_argument("--ground-truth-calibration", action="store_true")
    args = parser.parse_args()
    seeds = seed_range(args.seeds)
    for task in args.tasks.split(","):
        for limit in (None, args.limit):
            summary = run(task, args.policy, seeds, limit, args.ground_truth_calibration)
            print(json.dumps({"summary": summary}), flush=True)


if __name__ == "__main__":
    main()
