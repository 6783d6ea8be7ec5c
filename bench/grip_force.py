"""Scripted-expert episodes on the simulated UR5e with a task's grip force overridden: how the
puck's grip was chosen (results/deploy-sim/README.md). One line per episode: force, seed,
success, what ended it, steps.

Usage: python bench/grip_force.py --task push-v3 --force 80 --seeds 10000-10029
"""

from __future__ import annotations

import argparse
import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from ecd_robot.deploy.policies import scripted_policy
from ecd_robot.deploy.sim import SimDeployment, calibrated_camera
from ecd_robot.sim import scenes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="push-v3")
    parser.add_argument("--force", type=float, required=True, help="N on the driven finger")
    parser.add_argument("--seeds", required=True, help="FIRST-LAST")
    args = parser.parse_args()
    first, last = (int(v) for v in args.seeds.split("-"))
    scenes.TASKS[args.task] = dataclasses.replace(scenes.TASKS[args.task], grip_force=args.force)
    deployment = SimDeployment(
        args.task, scripted_policy(args.task), calibration=calibrated_camera(args.task)
    )
    try:
        for seed in range(first, last + 1):
            result = deployment.run_episode(seed)
            print(args.force, seed, result.success, result.ended_by, result.steps, flush=True)
    finally:
        deployment.close()


if __name__ == "__main__":
    main()
