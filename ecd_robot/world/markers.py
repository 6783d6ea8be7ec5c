"""The ArUco markers of the task world: their dictionary, plate layout and images, generated with
OpenCV (nothing is shipped). MuJoCo textures of them are in `sim.textures`."""

from __future__ import annotations

import cv2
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
