"""Domain randomisation of the simulated UR5e deployment (`ecd eval --robot ur5e-sim --randomize
NAME=MAG,...`, the UR5e environments, `ecd robustness`).

Each perturbation is named, takes one magnitude in a stated unit, and is applied at exactly that
magnitude, in a direction or sign drawn per episode from the episode's seed: an episode at
`camera_position=5` runs with a calibration whose camera is 5 mm from the true one, in a random
direction. A robustness curve over magnitudes then reads directly as "how accurate must it be".

The perturbations themselves (names, units, ranges, the NAME=MAG text) are data in
`world.perturbations`; this module applies one episode's draw of them.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import cv2
import mujoco
import numpy as np

from ecd_robot.drivers.base import ServoSettings
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.camera import CameraModel
from ecd_robot.sim.scenes import place
from ecd_robot.world.perturbations import spec_text
from ecd_robot.world.tasks import TaskScene, TaskState


def _unit_vector(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


@dataclass
class EpisodePerturbation:
    """One episode's draw of a randomisation: every direction and sign fixed, and the state
    its per-frame parts (noise, dropout, delays) carry through the episode."""

    spec: dict[str, float]
    rng: np.random.Generator
    camera_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, base frame
    camera_turn: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rotation vector
    focal_scale: float = 1.0
    light_scale: float = 1.0
    marker_scale: float = 1.0  # printed size over the size the detector assumes
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    table_offset: float = 0.0  # m, the true table over the one the task frame assumes
    _delayed: deque = field(default_factory=deque)

    @staticmethod
    def draw(spec: dict[str, float], seed: int) -> EpisodePerturbation:
        rng = np.random.default_rng([seed, 0x5EED])
        s = spec.get
        return EpisodePerturbation(
            spec, rng,
            camera_offset=_unit_vector(rng) * s("camera_position", 0.0) / 1000.0,
            camera_turn=_unit_vector(rng) * math.radians(s("camera_rotation", 0.0)),
            focal_scale=1.0 + _sign(rng) * s("camera_focal", 0.0),
            light_scale=1.0 + _sign(rng) * s("lighting", 0.0),
            marker_scale=1.0 + _sign(rng) * s("marker_size", 0.0),
            mass_scale=1.0 + _sign(rng) * s("object_mass", 0.0),
            friction_scale=1.0 + _sign(rng) * s("friction", 0.0),
            table_offset=_sign(rng) * s("table_height", 0.0) / 1000.0,
        )  # fmt: skip

    def describe(self) -> dict[str, object]:
        """What this episode ran with, for its record."""
        return {
            "randomize": spec_text(self.spec),
            "camera_offset_mm": np.round(1000 * self.camera_offset, 2).tolist(),
            "camera_turn_deg": round(math.degrees(float(np.linalg.norm(self.camera_turn))), 3),
            "focal_scale": self.focal_scale, "light_scale": self.light_scale,
            "marker_scale": self.marker_scale, "mass_scale": self.mass_scale,
            "friction_scale": self.friction_scale,
            "table_offset_mm": round(1000 * self.table_offset, 3),
        }  # fmt: skip

    # -- the world ---------------------------------------------------------------------------
    def servo_settings(self) -> ServoSettings:
        nominal = ServoSettings.lookahead_time
        return ServoSettings(lookahead_time=self.spec.get("servo_lag", nominal))

    @property
    def command_latency(self) -> float:
        return self.spec.get("command_latency", 0.0)

    def apply_to_model(self, model: mujoco.MjModel, nominal: NominalModel) -> None:
        """Lights, object masses, friction and the table's height for this episode (from the
        nominal values, so episodes never compound)."""
        nominal.restore(model)
        model.light_diffuse[:] = nominal.light_diffuse * self.light_scale
        model.light_ambient[:] = nominal.light_ambient * self.light_scale
        model.light_specular[:] = nominal.light_specular * self.light_scale
        model.vis.headlight.diffuse[:] = nominal.headlight[0] * self.light_scale
        model.vis.headlight.ambient[:] = nominal.headlight[1] * self.light_scale
        bodies = nominal.object_bodies
        model.body_mass[bodies] = nominal.body_mass[bodies] * self.mass_scale
        model.body_inertia[bodies] = nominal.body_inertia[bodies] * self.mass_scale
        model.geom_friction[:, 0] = nominal.geom_friction[:, 0] * self.friction_scale
        model.body_pos[nominal.table_bodies, 2] += self.table_offset

    def on_table(self, state: TaskState) -> TaskState:
        """A sampled configuration on this episode's table: object and goal (and so the goal
        marker, the fixture and the success test) as far up or down as the table is."""
        if not self.table_offset:
            return state
        lift = np.array([0.0, 0.0, self.table_offset])
        return TaskState(state.obj + lift, state.goal + lift)

    # -- perception --------------------------------------------------------------------------
    def calibration(self, true: CameraModel) -> CameraModel:
        """The camera model perception works with: the true one, off by the draw."""
        turn, _ = cv2.Rodrigues(self.camera_turn.reshape(3, 1))
        pose = true.T_base_cam.copy()
        pose[:3, :3] = turn @ pose[:3, :3]
        pose[:3, 3] = pose[:3, 3] + self.camera_offset
        K = true.K.copy()
        K[0, 0] *= self.focal_scale
        K[1, 1] *= self.focal_scale
        return CameraModel(K, true.dist.copy(), true.width, true.height, pose)

    def frame(self, rgb: np.ndarray) -> np.ndarray:
        """The image as the camera delivers it: contrast lost, sensor noise added."""
        contrast, noise = self.spec.get("contrast", 0.0), self.spec.get("pixel_noise", 0.0)
        if not contrast and not noise:
            return rgb
        image = rgb.astype(np.float32)
        if contrast:
            image = image.mean() + (image - image.mean()) * (1.0 - contrast)
        if noise:
            image = image + self.rng.normal(scale=noise, size=image.shape)
        return np.clip(np.rint(image), 0, 255).astype(np.uint8)

    def detector(self, detector: MarkerDetector) -> MarkerDetector:
        """The detector as deployed: believing the nominal print size (the print is off by
        `marker_scale`), and losing each detection with the dropout probability."""
        if self.marker_scale != 1.0:
            detector.sides = {i: side / self.marker_scale for i, side in detector.sides.items()}
        if self.spec.get("dropout", 0.0):
            return _DroppingDetector(detector, self.spec["dropout"], self.rng)
        return detector

    def delayed(self, value, policy_hz: float):
        """`value` (a frame or an observation) delayed by the observation latency, in whole
        policy steps; the first value stands in for the ones before it."""
        steps = round(self.spec.get("observation_latency", 0.0) * policy_hz)
        if steps == 0:
            return value
        if not self._delayed:
            self._delayed.extend([value] * steps)
        self._delayed.append(value)
        return self._delayed.popleft()


def place_episode(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    scene: TaskScene,
    state: TaskState,
    draw: EpisodePerturbation | None,
) -> TaskState:
    """`sim.scenes.place` for an episode: on a randomised table the configuration is lifted
    with it (`on_table`) and the goal marker lies on the moved surface. Returns the
    configuration as placed, which the success test and the reward then use."""
    if draw is None:
        place(model, data, scene, state)
        return state
    lifted = draw.on_table(state)
    place(model, data, scene, lifted, draw.table_offset)
    return lifted


def driver_options(draw: EpisodePerturbation | None) -> dict[str, object]:
    """The simulated driver's servo settings and command latency for an episode's draw: the
    keyword arguments of `MujocoUR5eDriver`; none (its nominal ones) without a draw."""
    if draw is None:
        return {}
    return {"settings": draw.servo_settings(), "command_latency": draw.command_latency}


class _DroppingDetector:
    """A detector whose every marker detection is lost with probability `p` per frame."""

    def __init__(self, inner: MarkerDetector, p: float, rng: np.random.Generator) -> None:
        self.inner, self.p, self.rng = inner, p, rng

    def detect(self, rgb: np.ndarray, camera: CameraModel) -> dict:
        found = self.inner.detect(rgb, camera)
        return {i: pose for i, pose in found.items() if self.rng.random() >= self.p}


@dataclass
class NominalModel:
    """A task model's nominal lights, masses and friction, kept to randomise from."""

    light_diffuse: np.ndarray
    light_ambient: np.ndarray
    light_specular: np.ndarray
    body_mass: np.ndarray
    body_inertia: np.ndarray
    geom_friction: np.ndarray
    object_bodies: list[int]
    headlight: tuple[np.ndarray, np.ndarray]  # diffuse, ambient
    body_pos: np.ndarray
    table_bodies: list[int]  # the table (with the static boxes) and the objects on slide joints

    @staticmethod
    def of(model: mujoco.MjModel, scene: TaskScene) -> NominalModel:
        return NominalModel(
            model.light_diffuse.copy(), model.light_ambient.copy(), model.light_specular.copy(),
            model.body_mass.copy(), model.body_inertia.copy(), model.geom_friction.copy(),
            [model.body(o.name).id for o in scene.objects],
            (model.vis.headlight.diffuse.copy(), model.vis.headlight.ambient.copy()),
            model.body_pos.copy(),
            [model.body("table").id, *(model.body(o.name).id for o in scene.objects if o.slide)],
        )  # fmt: skip

    def restore(self, model: mujoco.MjModel) -> None:
        model.light_diffuse[:], model.light_ambient[:] = self.light_diffuse, self.light_ambient
        model.light_specular[:] = self.light_specular
        model.body_mass[:], model.body_inertia[:] = self.body_mass, self.body_inertia
        model.geom_friction[:] = self.geom_friction
        model.body_pos[:] = self.body_pos
        model.vis.headlight.diffuse[:], model.vis.headlight.ambient[:] = self.headlight
