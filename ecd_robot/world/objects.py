"""The objects of the UR5e task scenes: Meta-World's shapes built from primitives, with ArUco
marker plates stuck on them (what they are; `sim.objects` builds them in MuJoCo).

Object frames are base-aligned (Meta-World's x is our y, `world.frames`), so the dimensions below
are Meta-World's with x and y exchanged where it matters (the hammer's handle runs along y). An
object's reference point is its body origin, which is what Meta-World reports as the object's
position (`get_body_com` reads the body's frame).

Each marker plate is a thin box whose +z face carries the marker; the marker's frame is the
plate's frame (checked against detection on rendered images), so `marker_offset` gives, in the
marker's frame, where the object's reference point is: what one detected marker votes for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STICKER_THICKNESS = 0.0005  # m: a printed marker stuck on a face
# Plate orientation per face: "top" faces +z; "front" faces +y (Meta-World +x, the camera side).
FACE_QUAT = {
    "top": (1.0, 0.0, 0.0, 0.0),
    "front": (math.cos(math.pi / 4), -math.sin(math.pi / 4), 0.0, 0.0),
}


def quat_matrix(quat: tuple[float, ...]) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z), MuJoCo's convention."""
    w, x, y, z = np.asarray(quat, float) / np.linalg.norm(quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


@dataclass(frozen=True)
class Part:
    """One collision geom of an object, in the object's frame."""

    shape: str  # "box" (half sizes), "cylinder" or "capsule" (radius, half length)
    size: tuple[float, ...]
    mass: float
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: str = "z"  # of a cylinder or capsule


@dataclass(frozen=True)
class MarkerMount:
    """A square marker plate stuck on a face ("top" or "front"). `centre` is the plate's outer
    face centre in the object frame; by default, the middle of the first part's face."""

    marker_id: int
    face: str
    plate: float  # side (m) of the plate; the black square is 6/8 of it
    centre: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class SlideMount:
    """An object on a prismatic joint fixed in the world (the hammer's nail), not a free one."""

    anchor_mw: tuple[float, float, float]  # body origin at joint position 0, Meta-World frame
    axis: tuple[float, float, float]  # base frame
    travel: float  # joint range 0..travel (m)
    damping: float


@dataclass(frozen=True)
class SceneObject:
    """An object as in Meta-World, with marker plates on it. More than one marker keeps it seen
    while the gripper covers part of it."""

    name: str
    parts: tuple[Part, ...]
    markers: tuple[MarkerMount, ...]
    friction: tuple[float, float, float] = (1.0, 0.1, 0.002)
    rgba: tuple[float, float, float, float] = (0.8, 0.2, 0.2, 1.0)
    # Contact softness: None keeps MuJoCo's default, whose stiffness scales with the mass, so
    # a light object sinks into the fingers; Meta-World stiffens its 10 g block the same way.
    solref: tuple[float, float] | None = None
    solimp: tuple[float, float, float] | None = None
    # How it rests on the table when placed: origin height and orientation (wxyz, base frame).
    rest_z: float | None = None  # None: the first part's half height
    rest_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    slide: SlideMount | None = None  # None: a free body
    # Locate it by one PnP over all its seen markers' corners rather than by their averaged
    # votes (`perception.observation`): better where the markers lie far from the origin and
    # from each other (the hammer), worse for two small markers beside it (the puck: position
    # error std 2.7 mm against 1.3 for the votes, 30 push-wall scenes).
    fit_markers_together: bool = False
    # Seconds it may go unseen before the observation refuses; None: the builder's default.
    # A fixture that moves only when struck (the nail) is held longer than a carried object.
    hold_s: float | None = None

    @property
    def resting_z(self) -> float:
        if self.rest_z is not None:
            return self.rest_z
        first = self.parts[0]
        return first.size[2] if first.shape == "box" else first.size[1]

    def face_centre(self, face: str) -> np.ndarray:
        """The outer face of the first part (a box or an upright cylinder), sticker included."""
        first = self.parts[0]
        if face == "top":
            half = first.size[2] if first.shape == "box" else first.size[1]
            return np.array([0.0, 0.0, half + STICKER_THICKNESS])
        half = first.size[1] if first.shape == "box" else first.size[0]
        return np.array([0.0, half + STICKER_THICKNESS, 0.0])

    def marker_centre(self, mount: MarkerMount) -> np.ndarray:
        return np.array(mount.centre) if mount.centre is not None else self.face_centre(mount.face)

    def marker_offset(self, mount: MarkerMount) -> np.ndarray:
        """The object's origin in the marker's frame (from the marker's centre)."""
        rotation = quat_matrix(FACE_QUAT[mount.face])
        return rotation.T @ (np.zeros(3) - self.marker_centre(mount))


def puck(name: str = "obj") -> SceneObject:
    """Meta-World's push puck: a 0.75 kg cylinder, radius 2 cm, 4 cm tall."""
    return SceneObject(
        name, (Part("cylinder", (0.02, 0.02), 0.75),),
        markers=(MarkerMount(1, "top", 0.038), MarkerMount(2, "front", 0.036)),
    )  # fmt: skip


def block(name: str = "obj") -> SceneObject:
    """Meta-World's shelf-place block: a 4 cm cube of 10 g, friction 2."""
    return SceneObject(
        name, (Part("box", (0.02, 0.02, 0.02), 0.01),),
        markers=(MarkerMount(1, "top", 0.038), MarkerMount(2, "front", 0.036)),
        friction=(2.0, 0.1, 0.002), rgba=(0.1, 0.2, 0.9, 1), solref=(0.01, 1.0),
        solimp=(0.99, 0.99, 0.01),
    )  # fmt: skip


# Meta-World's hammer (objects/assets/hammer.xml): handle along its x, head at +0.16 with discs
# either side. Here the handle runs along y. It rests on the head's discs (radius 3.8 cm) and the
# handle's end (2 cm): tilted by asin(0.018 / 0.30) about x, origin 2.84 cm up.
HAMMER_TILT = math.asin(0.018 / 0.30)
HAMMER_HEAD_Y = 0.16
HANDLE_MARKER_Y = 0.07


def hammer() -> SceneObject:
    head = HAMMER_HEAD_Y
    return SceneObject(
        "hammer",
        (
            Part("capsule", (0.02, 0.14), 0.1, axis="y"),
            Part("cylinder", (0.026, 0.025), 0.2, (0.0, head, 0.0), axis="y"),
            Part("cylinder", (0.02, 0.015), 0.1, (-0.026, head, 0.0), axis="x"),
            Part("cylinder", (0.02, 0.015), 0.1, (0.026, head, 0.0), axis="x"),
            Part("cylinder", (0.038, 0.016), 0.3, (-0.056, head, 0.0), axis="x"),
            Part("cylinder", (0.038, 0.016), 0.3, (0.056, head, 0.0), axis="x"),
            # Ours: a mount on top of the head that carries the top marker, between the discs.
            Part("box", (0.025, 0.025, 0.0065), 0.01, (0.0, head, 0.0325)),
            # Ours: a mount on the handle, HANDLE_MARKER_Y from the origin (between the grasp,
            # 4 cm behind the origin, and the head), for a marker near the reference point.
            Part("box", (0.02, 0.02, 0.0035), 0.005, (0.0, HANDLE_MARKER_Y, 0.0205)),
        ),
        markers=(
            MarkerMount(1, "top", 0.05, (0.0, head, 0.039 + STICKER_THICKNESS)),
            MarkerMount(2, "front", 0.045, (0.0, head + 0.025 + STICKER_THICKNESS, 0.0)),
            MarkerMount(4, "top", 0.04, (0.0, HANDLE_MARKER_Y, 0.024 + STICKER_THICKNESS)),
        ),
        friction=(1.0, 0.005, 0.0001),
        rgba=(0.75, 0.2, 0.15, 1.0),
        fit_markers_together=True,
        rest_z=0.02 + 0.14 * math.sin(HAMMER_TILT),
        rest_quat=(math.cos(HAMMER_TILT / 2), math.sin(HAMMER_TILT / 2), 0.0, 0.0),
    )


def nail() -> SceneObject:
    """Meta-World's nail (objects/assets/hammerblock.xml): a head (radius 3 cm) and a shaft into
    the box's slot, sliding 0..0.1 m along Meta-World +y (base -x) when struck. Its marker lies
    on top of the head, set back from the struck face (plates never collide, like all of them)."""
    return SceneObject(
        "nail",
        (
            Part("cylinder", (0.03, 0.009), 0.051, axis="x"),
            Part("cylinder", (0.01, 0.06), 0.038, (-0.057, 0.0, 0.0), axis="x"),
        ),
        markers=(MarkerMount(3, "top", 0.04, (-0.012, 0.0, 0.0305 + STICKER_THICKNESS)),),
        friction=(1.0, 0.005, 0.0001),
        rgba=(0.6, 0.6, 0.65, 1.0),
        slide=SlideMount((0.24, 0.64, 0.11), (-1.0, 0.0, 0.0), travel=0.1, damping=2.0),
        hold_s=5.0,
    )
