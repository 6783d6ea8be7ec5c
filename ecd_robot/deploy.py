"""The closed deployment loop on the simulated UR5e: render -> detect -> observe -> policy ->
action adapter -> control stack (IK, ruckig, safety) -> simulated driver.

The policy sees only what a real deployment would: the robot's measured TCP and marker poses
from camera images. Ground truth is used for one thing, scoring success with Meta-World's test.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.envs.metaworld_env import OBS12_INDICES
from ecd_robot.errors import ConfigError, EcdError
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.camera import CameraModel, SimCamera, sim_camera_truth
from ecd_robot.perception.observation import ObservationBuilder
from ecd_robot.perception.plausibility import first_frame_problems
from ecd_robot.policy import METAWORLD_ACTION_SCALE_M
from ecd_robot.recording.topics import CALIBRATION_METADATA, EPISODE_METADATA
from ecd_robot.recording.writer import EpisodeRecorder
from ecd_robot.robot.action_adapter import ActionAdapter
from ecd_robot.robot.control import ControlConfig, ControlStack, SafetyStop
from ecd_robot.robot.safety import SafetyEvent, SafetyLayer
from ecd_robot.sim.scenes import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    TaskScene,
    build_scene,
    place,
    sample_task_state,
    task_scene,
    task_success,
)

Policy = Callable[[np.ndarray], np.ndarray]  # 12-D observation -> 4-D action


@dataclass(frozen=True)
class PolicyHead:
    """One task's policy as deployment runs it: `act` maps the 12-D observation to a 4-D
    action, of which the first three move the hand `action_scale_m` metres each at full scale
    (the checkpoint says so; Meta-World's 1 cm for every policy trained there)."""

    act: Policy
    action_scale_m: float = METAWORLD_ACTION_SCALE_M

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)


def scripted_policy(task: str) -> PolicyHead:
    """Meta-World's scripted expert for `task`, fed our 12-D observation (zeros elsewhere)."""
    from ecd_robot.envs.expert import scripted_policy as metaworld_policy

    expert = metaworld_policy(task)

    def act(obs12: np.ndarray) -> np.ndarray:
        obs39 = np.zeros(39)
        obs39[OBS12_INDICES] = obs12
        with warnings.catch_warnings():  # its P gains exceed 1 by design; actions are clipped
            warnings.filterwarnings("ignore", message="Constant.*may be too high")
            return np.asarray(expert.get_action(obs39), dtype=float)

    return PolicyHead(act)


def checkpoint_policy(ref, task: str) -> PolicyHead:
    """A trained policy's deterministic action through `task`'s head; `ref` is anything
    `resolve_policy` takes (a policy.pt, a run directory, a released policy or its name)."""
    from ecd_robot.policy import load_policy, resolve_policy

    path = resolve_policy(ref)
    policy = load_policy(path)
    if task not in policy.meta.tasks:
        raise ConfigError(
            f"policy {path} has no head for {task}; its tasks: {', '.join(policy.meta.tasks)}"
        )
    if policy.meta.obs_layout != "cw12":
        raise ConfigError(
            f"policy {path} expects observation layout {policy.meta.obs_layout!r}; the UR5e "
            "scenes build the 12-D cw12 layout"
        )
    head = policy.meta.tasks.index(task)
    act = lambda obs: policy.act(obs, head, deterministic=True)  # noqa: E731
    return PolicyHead(act, policy.meta.action_scale_m)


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


@dataclass
class SimDeployment:
    task: str
    policy: Policy
    max_steps: int = 200  # policy steps per episode (Continual World's episode length)
    policy_hz: float = 10.0
    stop_at_success: bool = True
    calibration: CameraModel | None = None  # the calibrated camera; None: the sim's truth
    gripper_speed: float = 0.02  # m/s per finger
    record_dir: Path | None = None  # each episode to <record_dir>/<task>-seed<NNN>.mcap
    policy_info: dict = field(default_factory=dict)  # what the recording says of the policy
    last_recording_dropped: int = 0  # messages the last episode's recording could not keep

    def __post_init__(self) -> None:
        self.scene = task_scene(self.task)
        self.model = build_scene(self.task)
        self.driver = self._new_driver()
        self.camera = SimCamera(self.model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
        self.detector = MarkerDetector(self.scene.marker_sides(), self.scene.marker_normals())

    def _new_driver(self) -> MujocoUR5eDriver:
        return MujocoUR5eDriver(
            model=self.model, gripper_speed=self.gripper_speed, grip_force=self.scene.grip_force
        )

    def close(self) -> None:
        self.camera.close()

    def recording_path(self, seed: int) -> Path | None:
        return (
            None
            if self.record_dir is None
            else self.record_dir / f"{self.task}-seed{seed:03d}.mcap"
        )

    def _recorder(self, seed: int, state, camera: CameraModel) -> EpisodeRecorder | None:
        path = self.recording_path(seed)
        if path is None:
            return None
        info = {
            "task": self.task, "seed": seed, "robot": "ur5e-sim", "policy_hz": self.policy_hz,
            "max_steps": self.max_steps, "camera_rig": self.scene.camera.describe(),
            "calibration": "ground truth" if self.calibration is None else "calibrated",
            "object_mw": state.obj, "goal_mw": state.goal, **self.policy_info,
        }  # fmt: skip
        return EpisodeRecorder(
            path, {EPISODE_METADATA: info, CALIBRATION_METADATA: camera_metadata(camera)}
        )

    def camera_model(self) -> CameraModel:
        """Ground-truth calibration (simulation only): the camera exactly as simulated."""
        return sim_camera_truth(
            self.model, self.driver.data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT
        )

    def run_episode(self, seed: int) -> EpisodeResult:
        rng = np.random.default_rng(seed)
        # Every episode is a fresh simulated robot at its home keyframe: a protective stop in
        # one episode is that episode's failure, never cleared on a person's behalf.
        self.driver = self._new_driver()
        self.driver.connect()
        state = sample_task_state(self.scene, rng)
        place(self.model, self.driver.data, self.scene, state)
        camera = self.calibration if self.calibration is not None else self.camera_model()
        stack = ControlStack(self.driver, SafetyLayer(), ControlConfig(policy_hz=self.policy_hz))
        stack.start()
        move_to_start(stack, self.scene)
        recorder = self._recorder(seed, state, camera)
        outcome: LoopOutcome | None = None
        try:
            outcome = closed_loop(
                stack, lambda: self.camera.render(self.driver.data), camera, self.detector,
                ObservationBuilder(self.scene), self.policy, self.max_steps, self.policy_hz,
                succeeded=lambda: task_success(self.model, self.driver.data, self.scene, state)[0],
                stop_at_success=self.stop_at_success, recorder=recorder,
            )  # fmt: skip
        finally:  # a recording is finished even when the episode raised
            final = task_success(self.model, self.driver.data, self.scene, state)[1]
            if recorder is not None:
                stats = recorder.close(outcome_metadata(outcome) | {"final_distance_m": final})
                self.last_recording_dropped = stats.dropped
        return EpisodeResult(
            self.task, seed, outcome.succeeded, outcome.steps, final, outcome.ended_by,
            outcome.events, outcome.perception_ms, outcome.observations,
        )  # fmt: skip


GRIPPER_OPEN_S = 2.5  # the slowest gripper setting opens its full travel within this


def move_to_start(stack: ControlStack, scene: TaskScene) -> None:
    """Start as every Meta-World episode of the task does: the hand at the task's start point,
    the gripper open. Through the same guarded stack the policy drives. From the UR5e's home
    pose (18 cm higher, fingers closed) a learned policy is outside all it was trained on."""
    start = scene.start_tcp_base()
    stack.set_gripper(False)
    stack.move_to(start, tolerance=0.003, timeout=20.0)
    stack.hold(start, GRIPPER_OPEN_S)  # the gripper may still be opening


@dataclass
class LoopOutcome:
    ended_by: str  # "success" | "steps" | "perception" | "calibration" | "safety"
    steps: int
    succeeded: bool
    perception_ms: float  # median per frame: detection + observation
    observations: list[np.ndarray]
    events: list[SafetyEvent]


def camera_metadata(camera: CameraModel) -> dict:
    """The calibration an episode ran with, for its recording's metadata."""
    return {"K": camera.K, "dist": camera.dist, "width": camera.width, "height": camera.height,
            "T_base_cam": camera.T_base_cam}  # fmt: skip


def outcome_metadata(outcome: LoopOutcome | None) -> dict:
    """What a recording's outcome metadata says; None: the episode raised before its end."""
    if outcome is None:
        return {"success": False, "ended_by": "error", "steps": 0}
    return {"success": outcome.succeeded, "ended_by": outcome.ended_by, "steps": outcome.steps}


def closed_loop(
    stack: ControlStack,
    grab_frame: Callable[[], np.ndarray],
    camera: CameraModel,
    detector: MarkerDetector,
    builder: ObservationBuilder,
    policy: Policy,
    max_steps: int,
    policy_hz: float,
    *,
    succeeded: Callable[[], bool] | None = None,
    stop_at_success: bool = True,
    recorder: EpisodeRecorder | None = None,
) -> LoopOutcome:
    """One episode of frame -> detect -> observe -> policy -> adapter -> stack, the same on the
    simulated and the real arm (the started `stack` wraps either driver). `succeeded` is the
    simulator's ground-truth test; a real deployment has none and runs to the step limit.
    With a `recorder`, every servo cycle's joints, every frame and every step go to MCAP (queued,
    never waited for)."""
    driver = stack.driver
    # A PolicyHead carries its checkpoint's action scale; a bare callable acts at Meta-World's.
    adapter = ActionAdapter(scale_m=getattr(policy, "action_scale_m", METAWORLD_ACTION_SCALE_M))
    cycles = round(1.0 / (policy_hz * driver.settings.period))
    timings, seen, ended_by, steps, success = [], [], "steps", 0, False
    events_recorded = 0
    for _ in range(max_steps):
        steps += 1
        now = driver.now()
        image = grab_frame()
        started = time.perf_counter()
        detections = detector.detect(image, camera)
        builder.update(detections, now, camera)
        # Closed, not "closed and done closing": a held puck knocked against the wall moves the
        # fingers and reads as closing again, just as it goes out of sight.
        builder.follow_grasp(stack.state.tcp_position, stack.state.gripper_closed, now)
        status, missing = builder.status(now)
        if steps == 1 and (implausible := first_frame_problems(detections, builder.scene)):
            # Before the first command: a camera model that does not fit today's camera.
            detail = "; ".join(implausible) + "; recalibrate (ecd calibrate)"
            stack.safety.note(now, "calibration", "stop", detail)
            driver.stop()
            ended_by = "calibration"
            break
        if status == "stop":
            stack.safety.note(now, "perception", "stop", f"markers {missing} not seen")
            driver.stop()
            ended_by = "perception"
            break
        obs = builder.observation(stack.state.tcp_position)
        perceived = time.perf_counter()
        timings.append(perceived - started)
        seen.append(obs)
        try:
            action = np.asarray(policy(obs), dtype=float)
            decided = time.perf_counter()
            goal = adapter(action, stack.goal)
        except ConfigError as exc:  # a NaN or malformed action: stop, never send it
            stack.safety.trigger_stop(now, "invalid_action", str(exc))
            driver.stop()
            ended_by = "safety"
            break
        stack.set_gripper(adapter.gripper_closed)  # first: a close holds this step's lift
        stack.set_goal(goal)
        if recorder is not None:
            recorder.camera(now, image, camera)
            seconds = (perceived - started, decided - perceived)
            record = _step_record(stack, camera, builder, detections, obs, action, adapter,
                                  status, missing, seconds)  # fmt: skip
            recorder.step(now, record)
        try:
            for _ in range(cycles):
                state = stack.cycle()
                if recorder is not None:
                    recorder.joint_state(driver.now(), state.q, state.qd, stack.q_sent)
        except (SafetyStop, EcdError):
            ended_by = "safety"
            break
        finally:
            events_recorded = _record_events(recorder, stack, events_recorded)
        if succeeded is not None and succeeded():
            success = True
            if stop_at_success:
                ended_by = "success"
                break
    _record_events(recorder, stack, events_recorded)
    median_ms = 1000 * float(np.median(timings)) if timings else 0.0
    return LoopOutcome(ended_by, steps, success, median_ms, seen, list(stack.safety.events))


def _step_record(stack, camera, builder, detections, obs, action, adapter, status, missing,
                 seconds) -> dict:  # fmt: skip
    """What one policy step leaves in the recording."""
    goal = np.eye(4)
    goal[:3, :3], goal[:3, 3] = stack.state.tcp_pose[:3, :3], stack.goal
    return {
        "T_base_tcp": stack.state.tcp_pose,
        "T_base_goal": goal,
        "T_base_cam": camera.T_base_cam,
        "detections": [
            {"id": i, "T_base_marker": p.T_base_marker, "reprojection_px": p.reprojection_px}
            for i, p in detections.items()
        ],
        "observation": {"obs": obs, "task": builder.scene.name, "status": status,
                        "missing": missing},
        "action": {"action": action, "gripper_closed": adapter.gripper_closed,
                   "goal": stack.goal},
        "timing": {"perception_ms": 1000 * seconds[0], "policy_ms": 1000 * seconds[1]},
    }  # fmt: skip


def _record_events(recorder: EpisodeRecorder | None, stack: ControlStack, done: int) -> int:
    """Safety events since the last call go to the recording; returns how many are recorded."""
    events = stack.safety.events
    if recorder is not None:
        for event in events[done:]:
            recorder.event(event.time, event.rule, event.action, event.detail)
    return len(events)


def metaworld_success(
    task: str, policy: Policy, seeds: list[int], max_steps: int = 200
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
    `calibration/<rig>.yaml`), refused if missing, foreign or made for another rig."""
    from ecd_robot.calibration import load_calibration

    rig = task_scene(task).camera
    path = path or rig.calibration_path
    size = (IMAGE_WIDTH, IMAGE_HEIGHT)
    return load_calibration(path, "scene_camera", size, rig.describe()).camera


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
    }


def ur5e_sim_table(
    task: str,
    policy: Policy,
    seeds: list[int],
    *,
    camera: CameraModel | None,
    compare: bool = True,
    max_steps: int = 200,
    policy_hz: float = 10.0,
    on_episode: Callable[[dict], None] | None = None,
    record_dir: Path | None = None,
    policy_info: dict | None = None,
) -> dict:
    """Table IV's two cells for one task: the policy's success on the simulated UR5e (full
    pipeline, one episode per seed) and, with `compare`, in Meta-World on the same seeds."""
    deployment = SimDeployment(
        task, policy, max_steps=max_steps, policy_hz=policy_hz, calibration=camera,
        record_dir=record_dir, policy_info=policy_info or {},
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


@dataclass
class HardwareDeployment:
    """The same loop on the real UR5e (`RtdeUR5eDriver`) and a real camera (`OpenCVCamera`).

    Dry run unless `live`: every stage runs on real images and the arm's real state, and the
    driver only idles (nothing is sent, the gripper untouched). Nothing measures success on a
    real arm; episodes run to the step limit or stop, and the operator judges the outcome."""

    task: str
    policy: Policy
    driver: object  # a RobotDriver: RtdeUR5eDriver(host), or a test double behind it
    camera: object  # has read() -> RGB frame; OpenCVCamera on the real arm
    calibration: CameraModel
    live: bool = False
    max_steps: int = 200
    policy_hz: float = 10.0
    record_path: Path | None = None
    policy_info: dict = field(default_factory=dict)

    def run_episode(self) -> LoopOutcome:
        from ecd_robot.robot.safety import SafetyConfig

        scene = task_scene(self.task)
        detector = MarkerDetector(scene.marker_sides(), scene.marker_normals())
        recorder = None
        if self.record_path is not None:
            info = {
                "task": self.task, "robot": "ur5e", "live": self.live,
                "policy_hz": self.policy_hz, "max_steps": self.max_steps, **self.policy_info,
            }  # fmt: skip
            recorder = EpisodeRecorder(
                self.record_path,
                {EPISODE_METADATA: info, CALIBRATION_METADATA: camera_metadata(self.calibration)},
            )
        outcome: LoopOutcome | None = None
        try:
            with self.driver:
                safety = SafetyLayer(SafetyConfig(dry_run=not self.live))
                stack = ControlStack(self.driver, safety, ControlConfig(policy_hz=self.policy_hz))
                stack.start()
                if self.live:  # a dry run moves nothing: the arm stays where the operator put it
                    move_to_start(stack, scene)
                outcome = closed_loop(
                    stack, self.camera.read, self.calibration, detector, ObservationBuilder(scene),
                    self.policy, self.max_steps, self.policy_hz, recorder=recorder,
                )  # fmt: skip
        finally:
            if recorder is not None:
                recorder.close(outcome_metadata(outcome))
        return outcome


def describe_policy(policy: str) -> dict[str, str]:
    """What recordings say of a policy: 'scripted', or a checkpoint's path and SHA-256."""
    if policy == "scripted":
        return {"policy": "scripted (Meta-World's expert)"}
    import hashlib

    from ecd_robot.policy import resolve_policy

    checkpoint = resolve_policy(policy)
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    return {"policy": str(checkpoint), "policy_sha256": digest}


def default_record_dir(task: str) -> Path:
    return Path("recordings") / f"{time.strftime('%Y%m%d-%H%M%S')}-{task}"
