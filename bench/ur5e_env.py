"""Steps per second of the UR5e task environments (`ur5e:TASK`, deploy/ur5e_env.py) against
Meta-World's own environment of the same task, measured in the same process, with the scripted
expert acting (the policy's own cost is left out of neither: both call the same expert).

Prints one JSON line: per task, ground-truth UR5e steps per CPU second of this process (resets
included; records without "clock" used wall seconds), the camera-perception variant
(`--camera`), Meta-World's steps/s, their ratio, and where a UR5e step's time goes (profile of
the servo cycle's parts: IK, driver/physics, safety). Issue 20's target:
>= 100 policy steps/s per core with ground truth.

Usage: python bench/ur5e_env.py [--steps 600] [--tasks push-v3,hammer-v3] [--camera]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import time
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from ecd_robot.config import code_commit
from ecd_robot.deploy.policies import scripted_policy
from ecd_robot.deploy.ur5e_env import UR5eTaskEnv
from ecd_robot.envs.metaworld_env import ContinualWorldEnv

PARTS = {  # the servo cycle's parts, by the function that is each (cumulative time)
    "ik": ("control.py", "_ik_step"),
    "driver_and_physics": ("mujoco_driver.py", "servo_joint"),
    "safety_command": ("safety.py", "guard_command"),
    "safety_state": ("safety.py", "check_state"),
}


def steps_per_s(env, act, steps: int) -> float:
    """Steps per second of this process's CPU time: what "per core" means, and steadier than
    wall time on a shared machine (time stolen by other processes is not counted)."""
    obs = env.reset()
    started = time.process_time()
    for _ in range(steps):
        step = env.step(act(obs))
        obs = step.obs
        if step.terminated or step.truncated:
            obs = env.reset()
    return steps / (time.process_time() - started)


def cycle_shares(env, act, steps: int) -> dict[str, float]:
    profile = cProfile.Profile()
    profile.enable()
    steps_per_s(env, act, steps)
    profile.disable()
    stats = pstats.Stats(profile).stats
    found = {}
    for (path, _, name), (_, _, _, cumulative, _) in stats.items():
        for part, where in PARTS.items():
            if (os.path.basename(path), name) == where:
                found[part] = cumulative
    step_total = next(
        (c for (p, _, n), (_, _, _, c, _) in stats.items() if n == "step" and "ur5e_env" in p),
        None,
    )
    if not step_total:
        return {}
    return {part: round(seconds / step_total, 3) for part, seconds in found.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--tasks", default="push-v3,push-wall-v3,shelf-place-v3,hammer-v3")
    parser.add_argument("--camera", action="store_true", help="also time camera perception")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message="Constant.*may be too high")
    rows = {}
    for task in args.tasks.split(","):
        expert = scripted_policy(task)
        mw = ContinualWorldEnv(task, seed=0)
        ur5e = UR5eTaskEnv(f"ur5e:{task}", seed=0)
        steps_per_s(ur5e, expert, 50)  # warm-up: the first reset drives the arm to its start
        row = {
            "ur5e_truth_steps_s": round(steps_per_s(ur5e, expert, args.steps), 1),
            "metaworld_steps_s": round(steps_per_s(mw, expert, args.steps), 1),
        }
        row["ur5e_over_metaworld"] = round(row["ur5e_truth_steps_s"] / row["metaworld_steps_s"], 3)
        row["ur5e_step_shares"] = cycle_shares(ur5e, expert, min(args.steps, 200))
        if args.camera:
            camera = UR5eTaskEnv(f"ur5e:{task}", seed=0, perception="camera")
            row["ur5e_camera_steps_s"] = round(steps_per_s(camera, expert, args.steps // 3), 1)
            camera.close()
        rows[task] = row
    commit = code_commit()
    truth = [r["ur5e_truth_steps_s"] for r in rows.values()]
    print(json.dumps({
        "bench": "ur5e_env", "clock": "process_time", "commit": commit,
        "machine": f"{platform.machine()} {os.cpu_count()} cpus",
        "steps": args.steps, "tasks": rows,
        "ur5e_truth_steps_s_mean": round(float(np.mean(truth)), 1), "target_steps_s": 100,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
