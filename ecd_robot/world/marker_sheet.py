"""Printable markers for the real objects: `ecd markers --task T --out DIR`.

One PNG per marker of the task's scene, at its true printed size for the given resolution,
with a caption saying where it goes, plus an index (`markers.md`) with every marker's object,
face, position on the object and sizes. Printed at 100% scale and stuck where the index says,
the real objects carry the markers perception expects (ids, sizes and offsets in `world.objects`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from ecd_robot.world.markers import PLATE_CELLS, marker_side, plate_image
from ecd_robot.world.tasks import task_scene

MM_PER_INCH = 25.4


@dataclass(frozen=True)
class PrintedMarker:
    marker_id: int
    where: str  # "obj, top face" or "goal: on the table ..."
    plate_mm: float  # the plate printed at actual size
    square_mm: float  # its black square: the size perception assumes
    path: Path


def write_marker_sheets(task: str, out: Path, dpi: int = 300) -> list[PrintedMarker]:
    if dpi < 100:
        raise ValueError(f"dpi must be at least 100 for the cells to print sharply, got {dpi}")
    scene = task_scene(task)
    out.mkdir(parents=True, exist_ok=True)
    wanted: list[tuple[int, float, str]] = []
    for obj in scene.objects:
        for mount in obj.markers:
            centre = np.round(1000 * obj.marker_centre(mount), 1).tolist()
            wanted.append((mount.marker_id, mount.plate,
                           f"{obj.name}, {mount.face} face, centre at {centre} mm in the "
                           "object's frame"))  # fmt: skip
    offset = np.round(1000 * np.array(scene.goal_marker_offset_mw), 1).tolist()
    wanted.append((scene.goal_marker_id, scene.goal_plate,
                   f"goal: flat, {offset} mm from the goal point (Meta-World axes)"))  # fmt: skip
    printed = []
    for marker_id, plate_m, where in wanted:
        # Whole pixels per cell near the requested resolution; the PNG then carries the exact
        # resolution that makes the plate its true size when printed at actual size.
        cell_px = max(1, round(plate_m * 1000 / MM_PER_INCH * dpi / PLATE_CELLS))
        plate = plate_image(marker_id, pixels_per_cell=cell_px)
        exact_dpi = plate.shape[0] / (plate_m * 1000 / MM_PER_INCH)
        plate_mm, square_mm = 1000 * plate_m, 1000 * marker_side(plate_m)
        caption = f"{task} id {marker_id}: plate {plate_mm:.1f} mm, square {square_mm:.1f} mm"
        sheet = _with_caption(plate, [caption, where, "print at actual size (100%)"])
        path = out / f"{task}-marker-{marker_id}.png"
        Image.fromarray(sheet).save(path, dpi=(exact_dpi, exact_dpi))
        printed.append(PrintedMarker(marker_id, where, plate_mm, square_mm, path))
    lines = [
        f"# Markers for {task}", "",
        "Print each PNG at actual size (100%, no fit-to-page); measure the black square before "
        "sticking it on: perception assumes exactly the size below.", "",
        "| id | where | plate (mm) | black square (mm) | file |", "|---|---|---|---|---|",
    ]  # fmt: skip
    lines += [f"| {p.marker_id} | {p.where} | {p.plate_mm:.1f} | {p.square_mm:.1f} | "
              f"{p.path.name} |" for p in printed]  # fmt: skip
    (out / "markers.md").write_text("\n".join(lines) + "\n")
    return printed


def _with_caption(plate: np.ndarray, lines: list[str]) -> np.ndarray:
    """The plate on a white page with a margin and the caption lines under it (grey BGR)."""
    margin = max(20, plate.shape[0] // 4)
    line_px = 30
    width = max(plate.shape[1] + 2 * margin, 900)
    page = np.full((plate.shape[0] + 2 * margin + line_px * len(lines), width, 3), 255, np.uint8)
    page[margin : margin + plate.shape[0], margin : margin + plate.shape[1]] = plate
    for i, text in enumerate(lines):
        y = plate.shape[0] + 2 * margin + line_px * i + 20
        cv2.putText(page, text, (margin, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (60, 60, 60), 1)
    return page
