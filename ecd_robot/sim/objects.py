"""The task objects of `world.objects` as MuJoCo bodies in an MjSpec."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ecd_robot.sim.textures import add_marker_material
from ecd_robot.world.objects import FACE_QUAT, STICKER_THICKNESS, SceneObject, quat_matrix

AXIS_QUAT = {  # a cylinder or capsule (MuJoCo's axis is z) along x, y or z
    "x": (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0),
    "y": (math.cos(math.pi / 4), -math.sin(math.pi / 4), 0.0, 0.0),
    "z": (1.0, 0.0, 0.0, 0.0),
}


def add_object(spec: mujoco.MjSpec, obj: SceneObject, anchor_base: np.ndarray | None) -> None:
    """The object's body: free (parked until placed) or on its slide joint at `anchor_base`."""
    pos = [0.0, 0.0, 1.0] if anchor_base is None else list(anchor_base)
    body = spec.worldbody.add_body(name=obj.name, pos=pos)
    if obj.slide is None:
        body.add_freejoint(name=f"{obj.name}_joint")
    else:
        body.add_joint(
            name=f"{obj.name}_joint", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(obj.slide.axis),
            range=[0.0, obj.slide.travel], damping=obj.slide.damping, armature=0.001,
        )  # fmt: skip
    kinds = {
        "box": mujoco.mjtGeom.mjGEOM_BOX,
        "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
        "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    }
    for i, part in enumerate(obj.parts):
        geom = body.add_geom(
            name=f"{obj.name}_geom" if i == 0 else f"{obj.name}_geom_{i}", type=kinds[part.shape],
            size=[*part.size, 0.0][:3], mass=part.mass, pos=list(part.pos),
            quat=list(AXIS_QUAT[part.axis]), friction=list(obj.friction), rgba=list(obj.rgba),
            condim=4,
        )  # fmt: skip
        if obj.solref is not None:
            geom.solref = list(obj.solref)
        if obj.solimp is not None:
            geom.solimp = [*obj.solimp, 0.5, 2.0]
    for mount in obj.markers:
        # The plate's centre is half a sticker inside its outer face, along the face's normal.
        rotation = quat_matrix(FACE_QUAT[mount.face])
        centre = obj.marker_centre(mount) - rotation[:, 2] * STICKER_THICKNESS / 2
        body.add_geom(
            name=f"{obj.name}_marker_{mount.marker_id}", type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[mount.plate / 2, mount.plate / 2, STICKER_THICKNESS / 2], pos=list(centre),
            quat=list(FACE_QUAT[mount.face]), material=add_marker_material(spec, mount.marker_id),
            contype=0, conaffinity=0, mass=1e-4,
        )  # fmt: skip
