"""Deployment on the simulated UR5e, and Table IV: the closed loop (`deploy.loop`) on a MuJoCo
scene, one fresh simulated robot per episode, scored by Meta-World's success test.

The policy sees only what a real deployment would: the robot's measured TCP and marker poses
from camera images. Ground truth is used for one thing, scoring success with Meta-World's test.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ecd_robot.control.control import ControlConfig, ControlStack
from ecd_robot.control.safety import SafetyEvent, SafetyLayer
from ecd_robot.deploy.loop import run_deployment_episode
from ecd_robot.deploy.policies import ActionFn
from ecd_robot.deploy.randomize import (
    EpisodePerturbation,
    NominalModel,
    driver_options,
    place_episode,
)
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.perception.calibration import load_calibration
from ecd_robot.perception.camera import CameraModel
from ecd_robot.sim.camera import SimCamera, sim_camera_truth
from ecd_robot.sim.scenes import build_scene, task_success
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH, sample_task_state, task_scene


@dataclass
class EpisodeResult:
    task: str
    seed: int
    success: bool
    steps: int
    final_distance: float  # object to goal at the end (m, ground truth); hammer: nail to go
    ended_by: str  # "success" | "steps" | "perception" | "calibration" | "safety"
    events: list[SafetyEvent] = field(default_factory=list)
    perception_ms: float = 0.0  # median per frame: detection + observation
    observations: list[np.ndarray] = field(default_factory=list)  # what the policy saw
    randomization: dict | None = None  # the episode's draw (`deploy.randomize`), if any


@dataclass
class SimDeployment:
    task: str
    policy: ActionFn
    max_steps: int = 200  # policy steps per episode (Continual World's episode length)
    policy_hz: float = 10.0
    stop_at_success: bool = True
    calibration: CameraModel | None = None  # the calibrated camera; None: the sim's truth
    gripper_speed: float = 0.02  # m/s per finger
    record_dir: Path | None = None  # each episode to <record_dir>/<task>-seed<NNN>.mcap
    policy_info: dict = field(default_factory=dict)  # what the recording says of the policy
    last_recording_dropped: int = 0  # messages the last episode's recording could not keep
    # Perturbations {name: magnitude} (`deploy.randomize`), drawn per episode from its seed.
    randomize: dict[str, float] = field(default_factory=dict)
    # N the tool may press down before the stack yields (`ControlConfig.press_limit`); None: off.
    press_limit: float | None = None

    def __post_init__(self) -> None:
        self.scene = task_scene(self.task)
        self.model = build_scene(self.task)
        self.nominal = NominalModel.of(self.model, self.scene)
        self.driver = self._new_driver()
        self.camera = SimCamera(self.model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)

    def _new_driver(self, draw: EpisodePerturbation | None = None) -> MujocoUR5eDriver:
        return MujocoUR5eDriver(
            model=self.model,
            gripper_speed=self.gripper_speed,
            grip_force=self.scene.grip_force,
            **driver_options(draw),
        )

    def close(self) -> None:
        self.camera.close()

    def recording_path(self, seed: int) -> Path | None:
        return (
            None
            if self.record_dir is None
            else self.record_dir / f"{self.task}-seed{seed:03d}.mcap"
        )

    def camera_model(self) -> CameraModel:
        """Ground-truth calibration (simulation only): the camera exactly as simulated."""
        return sim_camera_truth(
            self.model, self.driver.data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT
        )

    def run_episode(self, seed: int) -> EpisodeResult:
        rng = np.random.default_rng(seed)
        draw = EpisodePerturbation.draw(self.randomize, seed) if self.randomize else None
        if draw is not None:
            draw.apply_to_model(self.model, self.nominal)
        # Every episode is a fresh simulated robot at its home keyframe: a protective stop in
        # one episode is that episode's failure, never cleared on a person's behalf.
        self.driver = self._new_driver(draw)
        self.driver.connect()
        state = sample_task_state(self.scene, rng)
        state = place_episode(self.model, self.driver.data, self.scene, state, draw)
        camera = self.calibration if self.calibration is not None else self.camera_model()
        if draw is not None:
            camera = draw.calibration(camera)
        control = ControlConfig(policy_hz=self.policy_hz, press_limit=self.press_limit)
        stack = ControlStack(self.driver, SafetyLayer(), control)
        info = {
            "task": self.task, "seed": seed, "robot": "ur5e-sim", "policy_hz": self.policy_hz,
            "press_limit": self.press_limit,
            "max_steps": self.max_steps, "camera_rig": self.scene.camera.describe(),
            "calibration": "ground truth" if self.calibration is None else "calibrated",
            "object_mw": state.obj, "goal_mw": state.goal, **self.policy_info,
        }  # fmt: skip
        if draw is not None:
            info["randomization"] = draw.describe()

        def grab_frame() -> np.ndarray:
            frame = self.camera.render(self.driver.data)
            return frame if draw is None else draw.delayed(draw.frame(frame), self.policy_hz)

        def progress() -> tuple[bool, float]:
            return task_success(self.model, self.driver.data, self.scene, state)

        outcome, stats = run_deployment_episode(
            stack, self.scene, grab_frame, camera,
            self.policy, max_steps=self.max_steps, policy_hz=self.policy_hz, go_to_start=True,
            recording=self.recording_path(seed), info=info, succeeded=lambda: progress()[0],
            stop_at_success=self.stop_at_success,
            final_metadata=lambda: {"final_distance_m": progress()[1]},
            detector=None if draw is None else draw.detector,
        )  # fmt: skip
        if stats is not None:
            self.last_recording_dropped = stats.dropped
        return EpisodeResult(
            self.task, seed, outcome.succeeded, outcome.steps, progress()[1], outcome.ended_by,
            outcome.events, outcome.perception_ms, outcome.observations,
            None if draw is None else draw.describe(),
        )  # fmt: skip


def metaworld_success(
    task: str, policy: ActionFn, seeds: list[int], max_steps: int = 200
) -> list[bool]:
    """The same policy in Meta-World itself (12-D observations, same episode length), for the
    'Meta-World' row next to the UR5e row."""
    from ecd_robot.envs.metaworld_env import ContinualWorldEnv

    results = []
    for seed in seeds:
        env = ContinualWorldEnv(task, seed=seed, obs_layout="cw12")
        obs, succeeded = env.reset(), False
        for _ in range(max_steps):
            step = env.step(np.clip(policy(obs), -1.0, 1.0))
            obs, succeeded = step.obs, succeeded or step.success
            if succeeded:
                break
        env.close()
        results.append(succeeded)
    return results


def calibrated_camera(task: str, path: Path | None = None) -> CameraModel:
    """The task's scene camera as calibrated by `ecd calibrate` (default: its rig's file,
    `CameraRig.calibration_path`), refused if missing, foreign or made for another rig."""
    rig = task_scene(task).camera
    path = path or rig.calibration_path
    size = (IMAGE_WIDTH, IMAGE_HEIGHT)
    return load_calibration(path, "scene_camera", size, rig.describe()).camera


def deployment_camera(
    task: str, calibration: Path | None = None, ground_truth: bool = False
) -> CameraModel | None:
    """The task's calibrated scene camera (`calibrated_camera`: refused if missing or stale),
    or None with `ground_truth`: the simulated camera's true model."""
    return None if ground_truth else calibrated_camera(task, calibration)


def episode_row(result: EpisodeResult) -> dict:
    """One episode as a JSON row (what `ecd deploy --json` and `ecd eval --robot` write)."""
    return {
        "seed": result.seed,
        "success": result.success,
        "steps": result.steps,
        "ended_by": result.ended_by,
        "final_distance_m": round(result.final_distance, 4),
        "perception_ms": round(result.perception_ms, 2),
        "stops": sorted({e.rule for e in result.events if e.action == "stop"}),
        **({} if result.randomization is None else {"randomization": result.randomization}),
    }


def ur5e_sim_table(
    task: str,
    policy: ActionFn,
    seeds: list[int],
    *,
    camera: CameraModel | None,
    compare: bool = True,
    max_steps: int = 200,
    policy_hz: float = 10.0,
    on_episode: Callable[[dict], None] | None = None,
    record_dir: Path | None = None,
    policy_info: dict | None = None,
    randomize: dict[str, float] | None = None,
    press_limit: float | None = None,
) -> dict:
    """Table IV's two cells for one task: the policy's success on the simulated UR5e (full
    pipeline, one episode per seed) and, with `compare`, in Meta-World on the same seeds."""
    deployment = SimDeployment(
        task, policy, max_steps=max_steps, policy_hz=policy_hz, calibration=camera,
        record_dir=record_dir, policy_info=policy_info or {}, randomize=randomize or {},
        press_limit=press_limit,
    )  # fmt: skip
    rows = []
    try:
        for seed in seeds:
            rows.append(episode_row(deployment.run_episode(seed)))
            if record_dir is not None:
                rows[-1]["recording"] = str(deployment.recording_path(seed))
                rows[-1]["recording_dropped"] = deployment.last_recording_dropped
            if on_episode is not None:
                on_episode(rows[-1])
    finally:
        deployment.close()
    summary = {
        "task": task,
        "episodes": len(seeds),
        "seeds": seeds,
        "ur5e_sim_success": sum(r["success"] for r in rows) / len(seeds),
    }
    if compare:
        metaworld = metaworld_success(task, policy, seeds, max_steps)
        summary["metaworld_success"] = sum(metaworld) / len(seeds)
        for row, ok in zip(rows, metaworld, strict=True):
            row["metaworld_success"] = ok
    return {"summary": summary, "episodes": rows}


def default_record_dir(task: str) -> Path:
    return Path("recordings") / f"{time.strftime('%Y%m%d-%H%M%S')}-{task}"
