"""The closed deployment loop, the same on the simulated and the real UR5e: frame -> detect ->
observe -> policy -> action adapter -> control stack (IK, ruckig, safety) -> driver.

The loop talks only to the control stack: goals, the gripper and stops go through it, and a
recording listens to its cycles and safety events. `run_deployment_episode` is the one episode
setup both deployments share: detector, observation, recording, start pose, loop.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ecd_robot.config import provenance
from ecd_robot.control.action_adapter import ActionAdapter
from ecd_robot.control.control import ControlStack, SafetyStop
from ecd_robot.control.safety import SafetyEvent
from ecd_robot.deploy.policies import ActionFn
from ecd_robot.errors import ConfigError, EcdError
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.camera import CameraModel
from ecd_robot.perception.observation import ObservationBuilder
from ecd_robot.perception.plausibility import first_frame_problems
from ecd_robot.recording.topics import CALIBRATION_METADATA, EPISODE_METADATA
from ecd_robot.recording.writer import EpisodeRecorder, RecorderStats
from ecd_robot.world.frames import METAWORLD_ACTION_SCALE_M
from ecd_robot.world.tasks import TaskScene

GRIPPER_OPEN_S = 2.5  # the slowest gripper setting opens its full travel within this


def move_to_start(stack: ControlStack, scene: TaskScene) -> None:
    """Start as every Meta-World episode of the task does: the hand at the task's start point,
    the gripper open. Through the same guarded stack the policy drives. From the UR5e's home
    pose (18 cm higher, fingers closed) a learned policy is outside all it was trained on."""
    start = scene.start_tcp_base()
    stack.set_gripper(False)
    stack.move_to(start, tolerance=0.003, timeout=20.0)
    stack.hold(start, GRIPPER_OPEN_S)  # the gripper may still be opening


def _drive_to_start(stack: ControlStack, scene: TaskScene) -> LoopOutcome | None:
    """`move_to_start`; a safety stop on the way (a late or lagging arm trips the tracking
    monitor) is the episode's failure, with no step run, as a stop in the loop is: one
    episode of an evaluation or a robustness grid, not the end of all of them."""
    try:
        move_to_start(stack, scene)
    except SafetyStop:
        return LoopOutcome("safety", 0, False, 0.0, [], stack.events)
    return None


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


def stack_metadata(stack: ControlStack) -> dict:
    """What a recording says of the code and the stack that ran it: the commit and package
    versions, dry run or not, every safety limit and control setting."""
    return {
        **provenance(),
        "dry_run": stack.dry_run,
        "safety_config": dataclasses.asdict(stack.safety.cfg),
        "control_config": dataclasses.asdict(stack.cfg),
    }


def outcome_metadata(outcome: LoopOutcome | None) -> dict:
    """What a recording's outcome metadata says; None: the episode raised before its end."""
    if outcome is None:
        return {"success": False, "ended_by": "error", "steps": 0}
    return {"success": outcome.succeeded, "ended_by": outcome.ended_by, "steps": outcome.steps}


def run_deployment_episode(
    stack: ControlStack,
    scene: TaskScene,
    grab_frame: Callable[[], np.ndarray],
    camera: CameraModel,
    policy: ActionFn,
    *,
    max_steps: int,
    policy_hz: float,
    go_to_start: bool,
    recording: Path | None = None,
    info: dict | None = None,
    succeeded: Callable[[], bool] | None = None,
    stop_at_success: bool = True,
    final_metadata: Callable[[], dict] = dict,
    detector: Callable[[MarkerDetector], MarkerDetector] | None = None,
) -> tuple[LoopOutcome | None, RecorderStats | None]:
    """One deployment episode on a connected driver behind a fresh `stack`: start it, move to
    the task's start pose (`go_to_start`; a dry run leaves the arm where the operator put it),
    run the loop, and record it to `recording` with `info`, the code's provenance and the
    stack's safety and control settings as its episode metadata. The
    recording is finished even when the episode raised (outcome None in its metadata);
    `final_metadata()` adds to its outcome (the simulator's final distance); `detector` wraps
    the scene's marker detector (a randomised deployment's print size and dropout)."""
    recorder = None
    if recording is not None:
        episode = {**(info or {}), **stack_metadata(stack)}
        recorder = EpisodeRecorder(
            recording, {EPISODE_METADATA: episode, CALIBRATION_METADATA: camera_metadata(camera)}
        )
    outcome: LoopOutcome | None = None
    stats = None
    try:
        stack.start()
        outcome = _drive_to_start(stack, scene) if go_to_start else None
        if outcome is None:
            markers = MarkerDetector(scene.marker_sides(), scene.marker_normals())
            outcome = closed_loop(
                stack, grab_frame, camera, markers if detector is None else detector(markers),
                ObservationBuilder(scene), policy, max_steps, policy_hz, succeeded=succeeded,
                stop_at_success=stop_at_success, recorder=recorder,
            )  # fmt: skip
    finally:
        if recorder is not None:
            stats = recorder.close(outcome_metadata(outcome) | final_metadata())
    return outcome, stats


def closed_loop(
    stack: ControlStack,
    grab_frame: Callable[[], np.ndarray],
    camera: CameraModel,
    detector: MarkerDetector,
    builder: ObservationBuilder,
    policy: ActionFn,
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
    With a `recorder`, every servo cycle's joints, every safety event, every frame and every
    step go to MCAP (queued, never waited for)."""
    with _recording(stack, recorder):
        return _loop(stack, grab_frame, camera, detector, builder, policy, max_steps,
                     policy_hz, succeeded, stop_at_success, recorder)  # fmt: skip


def _recording(stack: ControlStack, recorder: EpisodeRecorder | None) -> AbstractContextManager:
    """While inside, the stack's servo cycles and safety events go to `recorder` (the start's
    events first: those of the move to the start pose); nothing without one."""
    if recorder is None:
        return nullcontext()
    for event in stack.events:
        recorder.event(event.time, event.rule, event.action, event.detail)
    return stack.listening(
        on_cycle=lambda state, command: recorder.joint_state(
            state.timestamp, state.q, state.qd, command
        ),
        on_event=lambda e: recorder.event(e.time, e.rule, e.action, e.detail),
    )


def _loop(
    stack: ControlStack,
    grab_frame: Callable[[], np.ndarray],
    camera: CameraModel,
    detector: MarkerDetector,
    builder: ObservationBuilder,
    policy: ActionFn,
    max_steps: int,
    policy_hz: float,
    succeeded: Callable[[], bool] | None,
    stop_at_success: bool,
    recorder: EpisodeRecorder | None,
) -> LoopOutcome:
    # A PolicyHead carries its checkpoint's action scale; a bare callable acts at Meta-World's.
    adapter = ActionAdapter(scale_m=getattr(policy, "action_scale_m", METAWORLD_ACTION_SCALE_M))
    cycles = stack.cycles_per_step(policy_hz)
    timings, seen, ended_by, steps, success = [], [], "steps", 0, False
    for _ in range(max_steps):
        steps += 1
        now = stack.now()
        image = grab_frame()
        started = time.perf_counter()
        detections = detector.detect(image, camera)
        builder.update(detections, now, camera)
        # Closed, not "closed and done closing": a held puck knocked against the wall moves the
        # fingers and reads as closing again, just as it goes out of sight.
        builder.follow_grasp(stack.state.tcp_position, stack.state.gripper_closed, now)
        status, missing = builder.status(now)
        if steps == 1 and status == "stop":
            # A marker the first frame missed (a dropped detection, a hand in the way) gets
            # the same grace as a lost one: frames while the arm holds, `stop_after` at most.
            detections, status, missing = _acquire(stack, grab_frame, camera, detector, builder,
                                                   cycles, detections)  # fmt: skip
            now = stack.now()
            if status == "safety":
                ended_by = "safety"
                break
        if steps == 1 and (implausible := first_frame_problems(detections, builder.scene)):
            # Before the first command: a camera model that does not fit today's camera.
            stack.stop("calibration", "; ".join(implausible) + "; recalibrate (ecd calibrate)")
            ended_by = "calibration"
            break
        if status == "stop":
            stack.stop("perception", f"markers {missing} not seen")
            ended_by = "perception"
            break
        obs = builder.observation(stack.state.tcp_position)
        perceived = time.perf_counter()
        timings.append(perceived - started)
        seen.append(obs)
        record = None
        if recorder is not None:
            seen_at = _Perceived(now, image, detections, obs, status, missing, started, perceived)
            record = functools.partial(_record_step, recorder, stack, camera, builder, adapter,
                                       seen_at)  # fmt: skip
        stopped = act_through_stack(stack, adapter, policy, obs, cycles, record)
        if stopped:
            ended_by = stopped
            break
        if succeeded is not None and succeeded():
            success = True
            if stop_at_success:
                ended_by = "success"
                break
    median_ms = 1000 * float(np.median(timings)) if timings else 0.0
    return LoopOutcome(ended_by, steps, success, median_ms, seen, stack.events)


def _acquire(
    stack: ControlStack,
    grab_frame: Callable[[], np.ndarray],
    camera: CameraModel,
    detector: MarkerDetector,
    builder: ObservationBuilder,
    cycles: int,
    detections: dict,
) -> tuple[dict, str, list[str]]:
    """Before the first action: hold the arm and look again, one policy period at a time,
    until every object has been seen or `builder.stop_after` has passed. Returns the last
    frame's detections (with what earlier frames saw) and the builder's status ("safety" if a
    stop ended the wait)."""
    deadline = stack.now() + builder.stop_after
    seen = dict(detections)
    status, missing = builder.status(stack.now())
    while status == "stop" and stack.now() < deadline:
        try:
            hold_one_step(stack, cycles)
        except SafetyStop:
            return seen, "safety", missing
        now = stack.now()
        found = detector.detect(grab_frame(), camera)
        builder.update(found, now, camera)
        seen.update(found)
        status, missing = builder.status(now)
    return seen, status, missing


def hold_one_step(stack: ControlStack, cycles: int) -> None:
    """One policy period with the arm held where it is: its goal given again (as
    `ControlStack.hold` does), so the safety layer's stale-target watchdog sees a live source
    of targets, then the period's servo cycles. Raises SafetyStop."""
    if stack.set_goal(stack.goal) is None:
        raise SafetyStop(f"safety stop: {stack.safety.stop_reason}")
    for _ in range(cycles):
        stack.cycle()


@dataclass(frozen=True)
class _Perceived:
    """What one policy step perceived, for its recording."""

    now: float
    image: np.ndarray
    detections: list
    obs: np.ndarray
    status: str
    missing: list
    started: float  # perf_counter at the frame
    perceived: float  # ... once the observation was built


def _record_step(recorder, stack, camera, builder, adapter, seen: _Perceived, action, decided):
    """A policy step into the recording: its frame, then its step record."""
    recorder.camera(seen.now, seen.image, camera)
    seconds = (seen.perceived - seen.started, decided - seen.perceived)
    record = _step_record(stack, camera, builder, seen.detections, seen.obs, action, adapter,
                          seen.status, seen.missing, seconds)  # fmt: skip
    recorder.step(seen.now, record)


def act_through_stack(
    stack: ControlStack,
    adapter: ActionAdapter,
    policy: ActionFn,
    obs: np.ndarray,
    cycles: int,
    record: Callable[[np.ndarray, float], None] | None = None,
) -> str | None:
    """One policy step: decide, adapt, send through the stack for `cycles` servo periods;
    `record(action, decided_at)` before the cycles. Returns "safety" if it ended the episode."""
    try:
        action = np.asarray(policy(obs), dtype=float)
        decided = time.perf_counter()
        goal = adapter(action, stack.goal)
    except ConfigError as exc:  # a NaN or malformed action: stop, never send it
        stack.stop("invalid_action", str(exc), fault=True)
        return "safety"
    try:
        stack.set_gripper(adapter.gripper_closed)  # first: a close holds this step's lift
        stack.set_goal(goal)
        if record is not None:
            record(action, decided)
        for _ in range(cycles):
            stack.cycle()
    except (SafetyStop, EcdError):
        return "safety"
    return None


def truth_loop(
    stack: ControlStack,
    observe: Callable[[np.ndarray], np.ndarray],
    policy: ActionFn,
    max_steps: int,
    policy_hz: float,
    *,
    succeeded: Callable[[], bool] | None = None,
    stop_at_success: bool = True,
) -> LoopOutcome:
    """The deployment loop with true observations instead of the camera: `observe(tcp_base)`
    gives the 12-D observation (a simulator's or the controller emulator's ground truth), the
    rest (action adapter, stack, success) as in `closed_loop`."""
    adapter = ActionAdapter(scale_m=getattr(policy, "action_scale_m", METAWORLD_ACTION_SCALE_M))
    cycles = stack.cycles_per_step(policy_hz)
    seen, ended_by, steps, success = [], "steps", 0, False
    for _ in range(max_steps):
        steps += 1
        obs = np.asarray(observe(stack.state.tcp_position), dtype=np.float32)
        seen.append(obs)
        stopped = act_through_stack(stack, adapter, policy, obs, cycles)
        if stopped:
            ended_by = stopped
            break
        if succeeded is not None and succeeded():
            success = True
            if stop_at_success:
                ended_by = "success"
                break
    return LoopOutcome(ended_by, steps, success, 0.0, seen, stack.events)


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
