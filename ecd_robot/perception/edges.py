"""Sub-pixel marker corners from the markers' edges: sample the image across each side of every
coarse quad, find the black-to-white edge on each sample line, fit a line to each side and
intersect neighbouring sides.

This is the part of AprilTag's refinement that makes its corners accurate (the edges, not the
corner pixels, carry the position), without its quad search over a crop around each marker.
All markers of a frame go through one bilinear lookup and a few array operations, because on
these small arrays numpy's per-call cost, not the arithmetic, is what a frame pays.

The marker's black border is one cell wide and its white quiet zone one more, so each sample
line reaches `SEARCH_CELLS` of a cell either way of the coarse edge, where the only transition
is the one sought.
"""

from __future__ import annotations

import cv2
import numpy as np

from ecd_robot.world.markers import MARKER_CELLS

SAMPLES_PER_SIDE = 12  # sample lines across each side
STEPS = 25  # samples along each line
MAX_REACH_PX = 3.0  # the first pass's lines reach this far either way of the coarse side...
SEARCH_CELLS = 0.75  # ...or this many cells, if less (a cell is side / MARKER_CELLS)
MAX_SHIFT_PX, MAX_SHIFT_CELLS = 2.0, 0.75  # a corner moved further than both is refused
MIN_LINES = 6  # sample lines a side needs in each pass, after outliers are dropped
MIN_CONTRAST = 30.0  # grey levels between a line's dark and bright ends, at the least
OUTLIER_PX = 0.5  # an edge point further than this from its side's first fit is dropped
CROP_MARGIN_PX = 6  # the frame is read this far around the quads (MAX_REACH_PX and then some)

NEXT, PREVIOUS = [1, 2, 3, 0], [3, 0, 1, 2]  # corner (or side) i + 1 and i - 1
ALONG = np.linspace(0.0, 1.0, SAMPLES_PER_SIDE)  # where the lines cross a side, end to end
ACROSS = np.arange(STEPS) - (STEPS - 1) / 2  # the samples along a line, in steps


def refine_quads(gray: np.ndarray, quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Refined corners for N coarse quads (N x 4 x 2, corner order kept) in a grey image, and a
    mask of the quads confirmed: at least three sides' edges found on enough sample lines in
    every pass (a side whose quiet zone is hidden keeps its coarse line), and no corner moved
    further than MAX_SHIFT_PX or MAX_SHIFT_CELLS (a marker hidden on two sides, or blurred, is
    refused; its coarse corners are returned).

    Three passes: the first finds each side from the coarse quad (up to about a pixel off); the
    other two sample again centred on the last pass's sides, over half a cell, so that each
    sample line holds the edge near its middle and nothing but it. The third matters where the
    first kept a side's coarse line (too few lines rose cleanly at the longer reach): the
    second's window is then off-centre by up to a pixel, which left 0.13 px errors in
    synthetic tests; after the third, under 0.06."""
    quads = np.asarray(quads, np.float64).reshape(-1, 4, 2)
    if len(quads) == 0:
        return quads.copy(), np.zeros(0, bool)
    # Work in float (a uint8 lookup would round the profiles to whole grey levels) on the
    # part of the frame that holds every sample line.
    low = np.maximum(np.floor(quads.min(axis=(0, 1))).astype(int) - CROP_MARGIN_PX, 0)
    high = quads.max(axis=(0, 1)).astype(int) + CROP_MARGIN_PX
    image = gray[low[1] : high[1], low[0] : high[0]].astype(np.float32)
    local = quads - low
    cell = _cells_across(local)
    first, found_first = _refine_once(image, local, np.minimum(MAX_REACH_PX, SEARCH_CELLS * cell))
    short = np.minimum(MAX_REACH_PX / 2, cell / 2)
    second, found_second = _refine_once(image, first, short)
    third, found_third = _refine_once(image, second, short)
    moved = np.sqrt(((third - local) ** 2).sum(axis=2)).max(axis=1)
    confirmed = (
        found_first
        & found_second
        & found_third
        & (moved <= np.maximum(MAX_SHIFT_PX, MAX_SHIFT_CELLS * cell.min(axis=1)))
    )
    return np.where(confirmed[:, None, None], third + low, quads), confirmed


def _cells_across(quads: np.ndarray) -> np.ndarray:
    """The width of one cell across each side (N x 4 px): the mean length of the two sides
    that meet it over MARKER_CELLS. A marker seen at a slant has thinner cells across its long
    sides than along them, and its border and quiet zone are that thin."""
    lengths = np.sqrt(((quads[:, NEXT] - quads) ** 2).sum(axis=2))
    return (lengths[:, PREVIOUS] + lengths[:, NEXT]) / (2 * MARKER_CELLS)


def _refine_once(
    image: np.ndarray, quads: np.ndarray, reach: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One pass: sample lines reaching `reach` px (N x 4) either way of each side; returns
    the corners where the fitted sides meet, and whether at least three sides kept MIN_LINES
    edges (the fourth then stays where it was).

    Written for few numpy calls (about a hundred per pass, whatever the number of markers):
    on these small arrays the per-call cost is most of the time."""
    count = len(quads)
    sides = quads[:, NEXT] - quads  # side i runs from corner i to corner i + 1
    lengths = np.sqrt((sides**2).sum(axis=2))
    normals = sides[..., ::-1] * (np.array([1.0, -1.0]) / lengths[..., None])
    outward = ((quads + sides / 2 - quads.mean(axis=1, keepdims=True)) * normals).sum(axis=2)
    normals *= np.sign(outward)[..., None]  # from the black border out to the white quiet zone

    # STEPS samples spread over each line; the lines keep the neighbouring side's reach + 1 px
    # from the corners, where that side's edge would enter them.
    step = reach * (2 / (STEPS - 1))  # N x 4
    end = np.clip((reach[:, PREVIOUS] + 1.0) / lengths, 0.1, 0.4)[..., None]
    anchors = quads[:, :, None] + (end + (1 - 2 * end) * ALONG)[..., None] * sides[:, :, None]
    across = (ACROSS * step[..., None])[:, :, None, :, None] * normals[:, :, None, None]
    points = (anchors[:, :, :, None] + across).astype(np.float32)  # N x 4 x K x S x 2
    profiles = cv2.remap(
        image, points.reshape(-1, STEPS, 2), None, cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).reshape(count, 4, SAMPLES_PER_SIDE, STEPS)  # fmt: skip

    # The edge on each line, from the area under its normalised profile: for a monotone rise
    # from dark to bright at d0, the area over [-r, r] is r - d0, whatever the blur's width, and
    # without the pull toward whole pixels that locating a gradient peak on a bilinear lookup
    # has.
    dark = profiles.min(axis=-1)
    contrast = profiles.max(axis=-1) - dark
    level = np.clip((profiles - dark[..., None]) / np.maximum(contrast, 1e-6)[..., None], 0.0, 1.0)
    area = (level.sum(axis=-1) - (level[..., 0] + level[..., -1]) / 2) * step[..., None]
    edges = anchors + (reach[..., None] - area)[..., None] * normals[:, :, None]

    # A line that does not rise from its inner to its outer end, or with under half the
    # marker's mean contrast, crosses something other than the printed edge: a finger or an
    # object's shadow over the white quiet zone.
    typical = contrast.reshape(count, -1).mean(axis=1)[:, None, None]
    usable = (profiles[..., -1] - profiles[..., 0] > contrast / 2) & (
        contrast > np.maximum(MIN_CONTRAST, typical / 2)
    )
    centre, direction, usable = _fit_lines(edges, usable)
    # A side whose edge was not found on MIN_LINES lines keeps the line it came in with: an
    # object in front of one side's quiet zone (the shelf's post beside the goal marker) leaves
    # that side as good as the coarse pass made it, the other three refined. Two such sides
    # leave too little of the marker to trust.
    fitted = usable.sum(axis=2) >= MIN_LINES  # N x 4
    centre = np.where(fitted[..., None], centre, quads + sides / 2)
    direction = np.where(fitted[..., None], direction, sides / lengths[..., None])
    corners = _intersect(centre, direction)
    found = (fitted.sum(axis=1) >= 3) & np.isfinite(corners).all(axis=(1, 2))
    return np.where(found[:, None, None], corners, quads), found


def _fit_lines(points: np.ndarray, usable: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total-least-squares line (centre, unit direction) through each side's usable points
    (N x 4 x K x 2), refitted once without the points more than OUTLIER_PX off the first fit
    (a finger over part of a side moves those lines' edges, not the side). The usable mask
    returned also drops the points more than OUTLIER_PX off the second fit."""
    for _ in range(2):
        weight = usable[..., None].astype(np.float64)
        centre = (points * weight).sum(axis=2) / np.maximum(weight.sum(axis=2), 1.0)
        d = (points - centre[:, :, None]) * weight
        moments = np.einsum("nski,nskj->nsij", d, d)  # the scatter's 2x2 moments per side
        angle = 0.5 * np.arctan2(
            2 * moments[..., 0, 1], moments[..., 0, 0] - moments[..., 1, 1]
        )  # the principal axis
        direction = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        residual = np.abs(
            ((points - centre[:, :, None]) * direction[:, :, None, ::-1]) @ np.array([-1.0, 1.0])
        )
        usable = usable & (residual <= OUTLIER_PX)
    return centre, direction, usable


def _intersect(centre: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Corner i where side i - 1 meets side i (N x 4 x 2; NaN for parallel sides)."""
    pa, da = centre[:, PREVIOUS], direction[:, PREVIOUS]
    gap, db = centre - pa, direction
    cross = da[..., 0] * db[..., 1] - da[..., 1] * db[..., 0]
    t = (gap[..., 0] * db[..., 1] - gap[..., 1] * db[..., 0]) / np.where(
        np.abs(cross) < 1e-6, np.nan, cross
    )
    return pa + t[..., None] * da
