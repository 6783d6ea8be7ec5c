"""Frame-to-frame marker tracking: a per-frame detection cost with margin under load (issue 22).

`MarkerDetector.detect` searches the whole frame every time. That coarse pass costs the same
however few markers there are (a third of the hammer's 9 ms frame on a busy machine) and it
pushed the hammer's p99 past the 10 ms perception budget with the other core busy. Between two
frames 100 ms apart a marker moves a few pixels, so `MarkerTracker` looks for a marker it found
in the last frame only in a window around where it predicts it (its last coarse corners moved
on by their last displacement, widened by twice its size), and refines what that window's
coarse pass finds exactly as the whole-frame search does (`MarkerDetector.refine`). So a tracked
marker gets the corners the whole-frame search would give it. A marker its window does not
find coasts on its prediction for COAST_FRAMES frames, then is dropped from the tracks.

The frame is searched only for the markers that the windows did not find: all of it while
nothing is tracked (an episode's first frame), otherwise one full-width band of rows per frame,
top to bottom in turn. A lost or newly visible marker is found again within `bands` frames, and
no frame after the first pays for a whole-frame search. Markers hidden for good (under the
gripper) cost one band's search per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ecd_robot.perception.aruco import MarkerDetector, MarkerPose
from ecd_robot.perception.camera import CameraModel

WINDOW_MARGIN_PX = 24.0
COAST_FRAMES = 2  # frames a tracked marker the coarse pass missed is still looked for


@dataclass(frozen=True)
class Track:
    corners: np.ndarray  # 4x2 coarse corners, frame pixels (predicted, while coasting)
    motion: np.ndarray  # their displacement over the last frame
    missed: int = 0  # frames in a row the marker was not found

    def predicted(self) -> np.ndarray:
        return self.corners + self.motion


def band_rows(height: int, bands: int, overlap: int) -> list[tuple[int, int]]:
    """`bands` row ranges [start, stop) covering `height` rows, each reaching `overlap` rows into
    the next: a marker at most `overlap` rows tall lies wholly inside the band where its top
    row is."""
    edges = np.linspace(0, height, bands + 1).round().astype(int)
    return [(int(edges[i]), int(min(height, edges[i + 1] + overlap))) for i in range(bands)]


class MarkerTracker:
    """`detect(rgb, camera)` as `MarkerDetector.detect` returns it, remembering the last frame's
    markers; `reset()` forgets them (a new episode: the scene has changed)."""

    def __init__(self, detector: MarkerDetector, bands: int = 4, overlap: int = 80) -> None:
        if bands < 1 or overlap < 0:
            raise ValueError(f"bands must be >= 1 and overlap >= 0, not {bands}, {overlap}")
        self.detector = detector
        self.bands = bands
        # 80 rows: the tallest marker the four rigs showed over the tracking bench's episodes
        # was 50 px (the hammer's), so every marker fits inside one band.
        self.overlap = overlap
        self.reset()

    def reset(self) -> None:
        self._tracks: dict[int, Track] = {}
        self._next_band = 0
        self.full_searches = 0  # frames searched whole (what an episode's first frame costs)

    def detect(self, rgb: np.ndarray, camera: CameraModel) -> dict[int, MarkerPose]:
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        found: dict[int, np.ndarray] = {}  # id -> coarse corners
        for marker_id, track in self._tracks.items():
            window = search_window(track.predicted(), gray.shape)
            if window is None:  # predicted out of the frame: left to the band search
                continue
            quad = self.detector.coarse_quads(gray, window).get(marker_id)
            if quad is not None:
                found[marker_id] = quad
        if len(found) < len(self.detector.sides):
            for marker_id, quad in self.detector.coarse_quads(gray, self._search_box(gray)).items():
                found.setdefault(marker_id, quad)
        refined = {}
        for marker_id, quad in found.items():
            fine = self.detector.refine(gray, quad, marker_id)
            if fine is not None:
                refined[marker_id] = fine
        self._update_tracks(found)
        return self.detector.poses(refined, camera)

    def _update_tracks(self, found: dict[int, np.ndarray]) -> None:
        """Tracks follow the coarse corners, so a marker whose refinement fails in one frame
        (small, oblique and moving: the shelf-place block's side marker while lifted) is still
        looked for where the coarse pass saw it. One the coarse pass missed coasts on its
        prediction for COAST_FRAMES frames: that marker dropped out of single frames and was
        found again in the next, where the band search would have taken up to `bands` frames."""
        tracks: dict[int, Track] = {}
        for marker_id, quad in found.items():
            last = self._tracks.get(marker_id)
            tracks[marker_id] = Track(
                quad, np.zeros_like(quad) if last is None else quad - last.corners
            )
        for marker_id, last in self._tracks.items():
            if marker_id not in tracks and last.missed < COAST_FRAMES:
                tracks[marker_id] = Track(last.predicted(), last.motion, last.missed + 1)
        self._tracks = tracks

    def _search_box(self, gray: np.ndarray) -> tuple[int, int, int, int] | None:
        """None (the whole frame) while nothing is tracked, else the next band."""
        if not self._tracks:
            self.full_searches += 1
            return None
        start, stop = band_rows(gray.shape[0], self.bands, self.overlap)[self._next_band]
        self._next_band = (self._next_band + 1) % self.bands
        return 0, start, gray.shape[1], stop


def search_window(quad: np.ndarray, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """The window (x0, y0, x1, y1) a tracked marker is looked for in: its predicted corners'
    box widened on every side by twice its size (and at least WINDOW_MARGIN_PX), clipped to the
    frame (None if too little of it is left to hold a marker). Twice the size lets it move two
    sizes off its prediction between frames; 24 px keeps
    the coarse pass's widest adaptive-threshold window (23 px) inside, so the window's
    thresholds, contours and corners are the whole frame's."""
    low, high = quad.min(axis=0), quad.max(axis=0)
    margin = max(WINDOW_MARGIN_PX, 2.0 * float((high - low).max()))
    height, width = shape
    x0, y0 = np.clip(np.floor(low - margin).astype(int), 0, (width, height))
    x1, y1 = np.clip(np.ceil(high + margin).astype(int), 0, (width, height))
    if x1 - x0 < WINDOW_MARGIN_PX or y1 - y0 < WINDOW_MARGIN_PX:
        return None
    return int(x0), int(y0), int(x1), int(y1)
