"""Trace simulated UR5e episodes step by step: what the policy saw against the simulator's truth.

One JSON line per policy step: the markers detected, the observation's hand and first object
and the object's true position (all Meta-World frame), its true orientation (wxyz, base frame),
the action, the finger opening and the largest net contact force on the gripper since the last
step; then one line per episode with its outcome and the driver's protective-stop reason. It is
how every hammer failure in results/deploy-sim/README.md was traced (a grasp stop: the force
climbs while the hand moves; a perception stop: the markers drop out; a height swing: obs z
against truth z).

Usage: python bench/trace_episode.py --task hammer-v3 --seeds 5002,5016 [--policy scripted]
       [--ground-truth-calibration]   (default: the rig's calibration, as `ecd eval` uses it)
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from ecd_robot.deploy import loop
from ecd_robot.deploy.policies import open_policy
from ecd_robot.deploy.randomize import driver_options
from ecd_robot.deploy.sim import SimDeployment, calibrated_camera
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.world.frames import base_to_mw


class ForceProbe(MujocoUR5eDriver):
    """The simulated driver, also keeping the largest net contact force on the gripper (what
    its 150 N protective stop tests) since `peak` was last reset: it taps the contact scan
    its collision check runs every physics step."""

    peak = 0.0

    def contact_scan(self) -> tuple[np.ndarray, int | None, int | None]:
        scan = super().contact_scan()
        self.peak = max(self.peak, float(np.linalg.norm(scan[0])))
        return scan


def rounded(values, digits: int = 4) -> list[float]:
    return [round(float(v), digits) for v in values]


def trace(task: str, seeds: list[int], policy: str, ground_truth: bool) -> None:
    act = open_policy(policy).head(task)
    camera = None if ground_truth else calibrated_camera(task)
    deployment = SimDeployment(task, act, calibration=camera)
    deployment._new_driver = lambda draw=None: ForceProbe(
        model=deployment.model, gripper_speed=deployment.gripper_speed,
        grip_force=deployment.scene.grip_force, **driver_options(draw),
    )  # fmt: skip
    thing = deployment.scene.objects[0].name
    steps = []

    class TracedDetector(MarkerDetector):
        """The loop's detector, noting the truth beside each frame's detections."""

        def detect(self, image, cam):
            found = super().detect(image, cam)
            data, driver = deployment.driver.data, deployment.driver
            truth = base_to_mw(data.body(thing).xpos)
            steps.append({"seen": sorted(found), "truth": rounded(truth),
                          "truth_quat": rounded(data.body(thing).xquat),
                          "opening_mm": round(1000 * driver.finger_opening(), 1),
                          "peak_force_n": round(driver.peak, 1)})  # fmt: skip
            driver.peak = 0.0
            return found

    def traced_policy(obs):
        action = act(obs)
        steps[-1].update(hand=rounded(obs[0:3]), obj=rounded(obs[3:6]), action=rounded(action, 3))
        return action

    loop.MarkerDetector = TracedDetector  # what run_deployment_episode builds per episode
    deployment.policy = traced_policy
    try:
        for seed in seeds:
            steps.clear()
            result = deployment.run_episode(seed)
            for i, step in enumerate(steps):
                print(json.dumps({"seed": seed, "step": i, **step}))
            end = {
                "seed": seed,
                "success": result.success,
                "ended_by": result.ended_by,
                "steps": result.steps,
                "stop_reason": deployment.driver.protective_stop_reason,
                "events": [f"{e.rule} {e.action}: {e.detail}" for e in result.events[-5:]],
            }
            print(json.dumps(end))
    finally:
        deployment.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--seeds", required=True, help="comma-separated episode seeds")
    parser.add_argument("--policy", default="scripted", help="'scripted' or a policy reference")
    parser.add_argument("--ground-truth-calibration", action="store_true")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    trace(args.task, seeds, args.policy, args.ground_truth_calibration)


if __name__ == "__main__":
    main()
