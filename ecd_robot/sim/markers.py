"""ArUco marker textures, generated with OpenCV when a scene is built (nothing is shipped)."""

from __future__ import annotations

import cv2
import mujoco
import numpy as np

DICTIONARY_ID = cv2.aruco.DICT_4X4_50
# The printed square holds 6 cells (4 data + 1 black border each side); one more white cell on
# each side is the quiet zone detection needs, so a plate of side s carries a marker of 6/8 s.
MARKER_CELLS, PLATE_CELLS = 6, 8


def dictionary() -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(DICTIONARY_ID)


def marker_side(plate_side: float) -> float:
    """Side (m) of the black marker square printed on a plate of side `plate_side`."""
    return plate_side * MARKER_CELLS / PLATE_CELLS


def plate_image(marker_id: int, pixels_per_cell: int = 32) -> np.ndarray:
    """RGB image of one plate: the marker with its white quiet zone (uint8, H x W x 3)."""
    marker = cv2.aruco.generateImageMarker(
        dictionary(), marker_id, MARKER_CELLS * pixels_per_cell, borderBits=1
    )
    margin = (PLATE_CELLS - MARKER_CELLS) // 2 * pixels_per_cell
    plate = cv2.copyMakeBorder(
        marker, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255
    )
    return np.repeat(plate[:, :, None], 3, axis=2)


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
