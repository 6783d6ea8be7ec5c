"""The UR5e task scenes as environments (`ur5e:push-v3`, ...): a policy's 4-D action goes through
the whole deployment stack (action adapter -> IK -> ruckig -> safety -> simulated driver) for one
10 Hz policy step, and the step returns the 12-D observation, Meta-World's reward and success.

The interface is `ContinualWorldEnv`'s, so the trainer, the evaluator and the expert rollouts run
UR5e tasks like Meta-World ones (`envs.task_envs.make_task_env`); `UR5eGymEnv` wraps it as a
Gymnasium environment.

- **Observations**: ground truth (`perception="truth"`: the measured TCP and the objects' true
  positions, fast), or the rendered scene camera through ArUco detection and the deployment's
  observation builder (`perception="camera"`), exactly as `ecd eval --robot ur5e-sim` sees.
- **Episodes**: 200 policy steps, a fresh seeded object and goal placement per reset (Meta-World's
  ranges), the hand at Meta-World's start point with the gripper open. The arm's start is driven
  there once through the stack (`deploy.loop.move_to_start`) and restored at every later reset.
- **Safety**: a protective stop, a safety-layer stop or lost markers end the episode
  (`terminated`) as a failure; `info["ended_by"]` and `info["cause"]` say why.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ecd_robot.control.action_adapter import ActionAdapter
from ecd_robot.control.control import ControlConfig, ControlStack
from ecd_robot.control.safety import SafetyLayer
from ecd_robot.deploy.loop import act_through_stack, hold_one_step, move_to_start
from ecd_robot.deploy.randomize import (
    EpisodePerturbation,
    NominalModel,
    driver_options,
    place_episode,
)
from ecd_robot.drivers.mujoco_driver import DriverSnapshot, MujocoUR5eDriver
from ecd_robot.envs.metaworld_env import (
    ACTION_DIM,
    EPISODE_STEPS,
    OBS12_INDICES,
    Step,
    checked_action,
    observation_dim,
)
from ecd_robot.envs.task_names import PERCEPTIONS, metaworld_twin
from ecd_robot.errors import ConfigError
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.observation import ObservationBuilder, observation_12d
from ecd_robot.sim.camera import SimCamera, sim_camera_truth
from ecd_robot.sim.rewards import REWARDS, RewardInputs
from ecd_robot.sim.scenes import build_scene, object_position_mw, place, task_success
from ecd_robot.world.frames import METAWORLD_ACTION_SCALE_M, base_to_mw, hand_point_mw
from ecd_robot.world.perturbations import (
    check_magnitude,
    parse_randomization,
    refuse_camera_perturbations,
)
from ecd_robot.world.tasks import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    TaskState,
    sample_task_state,
    task_scene,
)

# Meta-World's observation [3]: the fingers' distance over 10 cm, clipped to [0, 1].
GRIPPER_SPAN_M = 0.1
# Meta-World's fingertips' centre (`tcp_center`, what its rewards measure to the object) lies
# this far below its hand point (measured at every reset). The scripted experts, and policies
# trained on them, place the hand point relative to the object, so the rewards' fingertips are
# taken the same distance below our hand point: the reward then sees a grasp where Meta-World
# would (our TCP sits elsewhere on our gripper, `TaskScene.hand_above_tcp`).
MW_HAND_ABOVE_FINGERTIPS = np.array([0.0, 0.0, 0.045])


class UR5eTaskEnv:
    """One UR5e task scene behind the deployment stack, with `ContinualWorldEnv`'s interface."""

    def __init__(
        self,
        task_name: str,
        seed: int,
        obs_layout: str = "cw12",
        episode_steps: int = EPISODE_STEPS,
        perception: str = "truth",
        policy_hz: float = 10.0,
        randomize: dict[str, float] | str | None = None,
    ) -> None:
        """`randomize`: perturbations {name: magnitude} or `NAME=MAG,...` (`deploy.randomize`),
        drawn afresh every episode from the env's seeded generator."""
        if obs_layout not in ("cw12", "full39"):
            raise ConfigError(f"observation layout {obs_layout!r} is unknown; use cw12")
        if perception not in PERCEPTIONS:
            raise ConfigError(f"perception must be one of {', '.join(PERCEPTIONS)}, got "
                              f"{perception!r}")  # fmt: skip
        self.task_name = task_name
        self.scene = task_scene(metaworld_twin(task_name))  # unknown scenes listed here
        self.reward_fn = REWARDS[self.scene.name]
        self.obs_layout = obs_layout
        self.obs_dim = observation_dim(obs_layout)
        self.action_dim = ACTION_DIM
        self.episode_steps = episode_steps
        self.perception = perception
        self.policy_hz = policy_hz
        self.randomize = (
            parse_randomization(randomize)  # checks every part
            if isinstance(randomize, str | None)
            else {name: check_magnitude(name, m) for name, m in randomize.items()}
        )
        if perception == "truth":
            refuse_camera_perturbations(self.randomize, "perception truth")
        self.model = build_scene(self.scene.name)
        self._nominal = NominalModel.of(self.model, self.scene)
        self._draw: EpisodePerturbation | None = None
        self.driver = self._new_driver()
        self._rng = np.random.default_rng(seed)
        self._start: DriverSnapshot | None = None  # the arm at the start pose, made once
        self._camera: SimCamera | None = None
        self._steps, self._success, self._needs_reset = 0, False, True
        self.last_info: dict[str, Any] = {}

    def _new_driver(self, draw: EpisodePerturbation | None = None) -> MujocoUR5eDriver:
        return MujocoUR5eDriver(
            model=self.model,
            gripper_speed=0.02,
            grip_force=self.scene.grip_force,
            **driver_options(draw),
        )

    def _drive_to_start(self, state: TaskState) -> DriverSnapshot:
        """The arm at the task's start, driven there once through the stack by a nominal
        driver: an episode's late or lagging servo (which may trip the stack on the way) does
        not decide where every episode starts."""
        driver = self.driver = self._new_driver()
        driver.connect()
        place(self.model, driver.data, self.scene, state)
        move_to_start(self._new_stack(), self.scene)
        return driver.snapshot()

    # -- ContinualWorldEnv's interface ---------------------------------------------------------
    @property
    def steps(self) -> int:
        return self._steps

    @property
    def episode_success(self) -> bool:
        return self._success

    def reset(self) -> np.ndarray:
        """A fresh seeded placement; the arm at the task's start, gripper open, stack started."""
        sampled = sample_task_state(self.scene, self._rng)
        if self.randomize:
            self._draw = EpisodePerturbation.draw(self.randomize, int(self._rng.integers(2**31)))
            self._draw.apply_to_model(self.model, self._nominal)
        if self._start is None:
            self._start = self._drive_to_start(sampled)
        driver = self.driver = self._new_driver(self._draw)
        driver.restore(self._start)
        self.state = place_episode(self.model, driver.data, self.scene, sampled, self._draw)
        self.stack = self._new_stack()
        self.adapter = ActionAdapter(scale_m=METAWORLD_ACTION_SCALE_M)
        self._cycles = self.stack.cycles_per_step(self.policy_hz)
        self._tcp_init = self._fingertips_mw()
        self._pad_y_init, _ = self._pads()
        self._obj_init = object_position_mw(self.model, driver.data, self.scene)
        self._obj_rest = self._obj_rotation_matrix()
        if self.perception == "camera":
            self._start_perception()
        self._steps, self._success, self._needs_reset = 0, False, False
        self.last_info = {} if self._draw is None else {"randomization": self._draw.describe()}
        obs = self._first_observation()
        if obs is None:  # no frame showed every marker
            raise ConfigError(f"{self.task_name}: the camera sees no markers at the start "
                              f"({self.last_info.get('cause', '')})")  # fmt: skip
        return self._layout(obs)

    def _new_stack(self) -> ControlStack:
        stack = ControlStack(self.driver, SafetyLayer(), ControlConfig(policy_hz=self.policy_hz))
        stack.start()
        return stack

    def step(self, action: np.ndarray) -> Step:
        """One policy step of the 4-D action in [-1, 1] through the stack; a stop or lost
        markers end the episode as a failure (terminated, with `last_info`'s cause)."""
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the episode ended")
        action = checked_action(action)
        stopped = act_through_stack(self.stack, self.adapter, lambda _obs: action, action,
                                    self._cycles)  # fmt: skip
        self._steps += 1
        success, _ = task_success(self.model, self.driver.data, self.scene, self.state)
        self._success = self._success or success
        obs = None if stopped else self._observe()
        terminated = obs is None
        if stopped:
            self.last_info |= {"ended_by": "safety", "cause": self._stop_cause()}
        if obs is None:
            obs = self._truth_observation()  # what the episode ended in (nothing acts on it)
        reward = self.reward_fn(self._reward_inputs(action, obs, success))
        truncated = self._steps >= self.episode_steps and not terminated
        self._needs_reset = truncated or terminated
        return Step(self._layout(obs), float(reward), terminated, truncated, bool(success))

    def _stop_cause(self) -> str:
        """The safety layer's reason, and the controller's own where it stopped the arm."""
        cause = self.stack.safety.stop_reason
        if self.driver.protective_stop_reason:
            cause += f" ({self.driver.protective_stop_reason})"
        return cause

    def end_episode(self) -> None:
        self._needs_reset = True

    def reseed(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def rng_state(self) -> dict[str, Any]:
        return self._rng.bit_generator.state

    def set_rng_state(self, state: dict[str, Any]) -> None:
        self._rng.bit_generator.state = state

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None

    # -- observation ---------------------------------------------------------------------------
    def _truth_observation(self) -> np.ndarray:
        objects = [object_position_mw(self.model, self.driver.data, self.scene, i)
                   for i in range(len(self.scene.objects))]  # fmt: skip
        return observation_12d(self.scene, self.stack.state.tcp_position, objects,
                               self.state.goal)  # fmt: skip

    def _start_perception(self) -> None:
        if self._camera is None:
            self._camera = SimCamera(self.model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
        self._camera_model = sim_camera_truth(self.model, self.driver.data, "scene_camera",
                                              IMAGE_WIDTH, IMAGE_HEIGHT)  # fmt: skip
        self._detector = MarkerDetector(self.scene.marker_sides(), self.scene.marker_normals())
        if self._draw is not None:
            self._camera_model = self._draw.calibration(self._camera_model)
            self._detector = self._draw.detector(self._detector)
        self._builder = ObservationBuilder(self.scene)

    def _observe(self) -> np.ndarray | None:
        """The 12-D observation now (as late as the randomisation's latency makes it); None
        (with the cause in `last_info`, the arm stopped) when perception has lost a marker for
        longer than the deployment allows."""
        obs, missing = self._perceive()
        if obs is None:
            self.stack.stop("perception", f"markers {missing} not seen")
            self.last_info |= {"ended_by": "perception", "cause": f"markers {missing} not seen"}
        return obs

    def _perceive(self) -> tuple[np.ndarray | None, list[str]]:
        draw = self._draw
        if self.perception == "truth":
            obs = self._truth_observation()
            return (obs if draw is None else draw.delayed(obs, self.policy_hz)), []
        now, state = self.stack.now(), self.stack.state
        frame = self._camera.render(self.driver.data)
        if draw is not None:
            frame = draw.delayed(draw.frame(frame), self.policy_hz)
        detections = self._detector.detect(frame, self._camera_model)
        self._builder.update(detections, now, self._camera_model)
        self._builder.follow_grasp(state.tcp_position, state.gripper_closed, now)
        status, missing = self._builder.status(now)
        if status == "stop":
            return None, missing
        return self._builder.observation(state.tcp_position), missing

    def _first_observation(self) -> np.ndarray | None:
        """As the deployment loop starts (`deploy.loop._acquire`): a marker the first frames
        miss gets `stop_after` seconds of frames while the arm holds."""
        obs, _ = self._perceive()
        if self.perception == "camera":
            deadline = self.stack.now() + self._builder.stop_after
            while obs is None and self.stack.now() < deadline:
                hold_one_step(self.stack, self._cycles)
                obs, _ = self._perceive()
        return obs if obs is not None else self._observe()

    def _layout(self, obs12: np.ndarray) -> np.ndarray:
        if self.obs_layout == "cw12":
            return obs12.astype(np.float32)
        # Meta-World's 39-D places for the 12 entries the scene observes, zeros elsewhere: what
        # Meta-World's scripted experts read.
        obs39 = np.zeros(39, dtype=np.float32)
        obs39[OBS12_INDICES] = obs12
        return obs39

    # -- reward --------------------------------------------------------------------------------
    def _fingertips_mw(self) -> np.ndarray:
        hand = hand_point_mw(self.driver.data.site_xpos[self.model.site("tcp").id],
                             self.scene.hand_above_tcp)  # fmt: skip
        return hand - MW_HAND_ABOVE_FINGERTIPS

    def _obj_rotation_matrix(self) -> np.ndarray:
        body = self.model.body(self.scene.objects[0].name).id
        return self.driver.data.xmat[body].reshape(3, 3).copy()

    def _pads(self) -> tuple[tuple[float, float], float]:
        """The finger pads' y (Meta-World's left pad, the larger, first) and how far the
        gripper is open (Meta-World's observation [3])."""
        data = self.driver.data
        fingers = [base_to_mw(data.xpos[self.model.body(n).id])
                   for n in ("finger_left", "finger_right")]  # fmt: skip
        high, low = sorted((float(f[1]) for f in fingers), reverse=True)
        opened = min(1.0, float(np.linalg.norm(fingers[0] - fingers[1])) / GRIPPER_SPAN_M)
        return (high, low), opened

    def _reward_inputs(self, action: np.ndarray, obs: np.ndarray, success: bool) -> RewardInputs:
        data = self.driver.data
        pad_y, opened = self._pads()
        turned = self._obj_rotation_matrix() @ self._obj_rest.T
        angle = math.acos(float(np.clip((np.trace(turned) - 1.0) / 2.0, -1.0, 1.0)))
        return RewardInputs(
            action=action, hand=np.asarray(obs[:3], float), tcp=self._fingertips_mw(),
            pad_y=pad_y, gripper_opened=opened, pad_y_init=self._pad_y_init,
            obj=object_position_mw(self.model, data, self.scene), goal=self.state.goal,
            obj_init=self._obj_init, tcp_init=self._tcp_init, obj_rotation=angle,
            success=success,
        )  # fmt: skip
