"""MuJoCo materials showing images: the marker plates of `world.markers` on scene geoms."""

from __future__ import annotations

import mujoco
import numpy as np

from ecd_robot.world.markers import plate_image


def add_image_material(spec: mujoco.MjSpec, name: str, rgb: np.ndarray) -> str:
    """A material showing `rgb` (H x W x 3 uint8) once per box face; returns its name.

    Uploaded row by row as given: MuJoCo shows it on a box's +z face unmirrored (a mirrored
    marker is not detected; tests/test_sim_perception.py renders and detects every marker)."""
    texture = spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D)
    texture.width, texture.height, texture.nchannel = rgb.shape[1], rgb.shape[0], 3
    texture.data = np.ascontiguousarray(rgb).tobytes()
    material = spec.add_material(name=name)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture.name
    return material.name


def add_marker_material(spec: mujoco.MjSpec, marker_id: int) -> str:
    """A material showing marker `marker_id` once per box face; returns its name."""
    return add_image_material(spec, f"aruco_{marker_id}", plate_image(marker_id))
