"""ROS ``map_server`` occupancy grids: read them as map_server does, and turn them into lines.

People who would use the robot already have maps: a YAML file naming an image (PGM, PNG),
its resolution (metres per pixel), the world pose of the image's lower-left corner, and the
thresholds that turn a pixel's shade into occupied / free / unknown. This module reads that
pair exactly as Nav2's ``map_server`` does (``nav2_map_server/src/map_io.cpp``):

* ``shade`` is the pixel's mean over its channels in [0, 1] (white = 1); ``occ = 1 - shade``,
  or ``shade`` itself with ``negate: 1``.
* ``trinary`` (the default mode): occupied (100) when ``occ > occupied_thresh``, free (0)
  when ``occ < free_thresh``, unknown (-1) otherwise.
* ``scale``: as trinary, but a shade between the thresholds becomes the value
  ``rint(100 (occ - free_thresh) / (occupied_thresh - free_thresh))``, and a pixel that is
  not opaque (alpha channel) is unknown.
* ``raw``: the value is ``round(255 shade)`` when it is in 0..100, unknown otherwise.

The robot only ever needs two classes: **free** (value 0, or in raw mode below
``100 free_thresh``) and **not free** (occupied, unknown, or in between). What it needs of the
not-free cells is their boundary with the free ones -- the surfaces a laser can see -- as
line segments (CGR and the planner work on vectors, as in the paper): the free regions'
contours are traced with OpenCV (``findContours``, through the centres of the free boundary
cells), simplified with ``approxPolyDP`` at ``line_tolerance_m``, and pushed half a cell out
onto the cell edges, where the walls really are. :attr:`OccupancyMap.fidelity` says how well
they match: the distance of every free/not-free cell edge's midpoint to the nearest segment.

The simulator needs the opposite: the not-free cells as solid walls. :meth:`rectangles`
decomposes them into few boxes (runs along rows merged with identical runs of the rows
below), so the laser sees the map at its resolution without one body per cell.

Frames: image pixel (column c, row r) with row 0 at the top; the map frame has x along the
columns and y up the rows from the image's bottom edge; world = origin (x, y, yaw) o map.
Metres and radians. No pybullet, no clocks but the load timer.

Long: map_server's reading rules, the boundary tracing and the box decomposition share the
one grid representation and are tested together.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from robocog.geometry import Array, Segments
from robocog.mapping.segment_grid import SegmentGrid

__all__ = [
    "FREE",
    "OCCUPIED",
    "UNKNOWN",
    "OccupancyMap",
    "RosMapError",
    "extract_segments",
    "load_ros_map",
    "map_server_values",
    "rectangles",
]

FREE, OCCUPIED, UNKNOWN = 0, 100, -1
MODES = ("trinary", "scale", "raw")
DEFAULT_LINE_TOLERANCE_M = 0.03
MIN_REGION_M2 = 0.25  # free regions smaller than this are not traced (nothing fits in them)


class RosMapError(ValueError):
    """A map that cannot be used; the message is one line naming the file and the key."""


@dataclass(frozen=True)
class Fidelity:
    """How well the segments match the grid: distances, metres, of every free / not-free
    cell edge's midpoint to the nearest segment."""

    mean_m: float
    max_m: float
    edges: int


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A loaded map_server map and its line map.

    values: (H, W) int8 map_server values (0 free, 100 occupied, -1 unknown, scale values
        in between), image orientation (row 0 at the top).
    free: (H, W) bool, the cells the robot may be in.
    resolution: metres per cell. origin: (3,) world pose x, y, yaw of the image's
        lower-left corner. segments: (M, 4) x1, y1, x2, y2 metres, world: the free regions'
        boundaries on the cell edges.
    """

    path: Path
    values: NDArray[np.int8]
    free: NDArray[np.bool_]
    resolution: float
    origin: Array
    line_tolerance_m: float
    segments: Segments
    fidelity: Fidelity
    load_time_s: float
    mode: str
    _grid: SegmentGrid | None = field(default=None, repr=False)

    @property
    def size_m(self) -> tuple[float, float]:
        """Width (along x) and height (along y) of the image, metres."""
        return self.free.shape[1] * self.resolution, self.free.shape[0] * self.resolution

    @property
    def free_area_m2(self) -> float:
        return float(self.free.sum()) * self.resolution**2

    def cell_to_world(self, cells: Array) -> Array:
        """(N, 2) world points of image positions (N, 2) column, row (fractional; a cell's
        centre is at c + 0.5, r + 0.5)."""
        cells = np.asarray(cells, dtype=float).reshape(-1, 2)
        local = np.column_stack(
            [cells[:, 0] * self.resolution, (self.free.shape[0] - cells[:, 1]) * self.resolution]
        )
        return _to_world(local, self.origin)

    def world_to_cell(self, points: Array) -> NDArray[np.intp]:
        """(N, 2) integer column, row of the cells holding world points (N, 2); may be outside."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        d = points - self.origin[:2]
        local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
        col = np.floor(local[:, 0] / self.resolution)
        row = self.free.shape[0] - 1 - np.floor(local[:, 1] / self.resolution)
        return np.column_stack([col, row]).astype(np.intp)

    def is_free(self, points: Array) -> NDArray[np.bool_]:
        """(N,) whether world points (N, 2) lie in free cells (outside the image: not free)."""
        cells = self.world_to_cell(points)
        h, w = self.free.shape
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        out = np.zeros(cells.shape[0], dtype=bool)
        out[inside] = self.free[cells[inside, 1], cells[inside, 0]]
        return out

    def wall_boxes(self) -> Array:
        """(B, 5) the not-free cells as boxes: centre x, y, size x, size y (metres), yaw.

        Beyond the image counts as not free, as in the line map (a free region touching the
        image's edge ends there in a wall line): a frame one cell wide around the image is
        solid too, so the simulated laser does not see past the edge of the map.
        """
        boxes = rectangles(np.pad(~self.free, 1, constant_values=True))
        if boxes.shape[0] == 0:
            return np.zeros((0, 5))
        boxes = boxes - 1  # back to the image's columns and rows (the frame at -1 and W, H)
        # A box covers columns c0..c1-1 and rows r0..r1-1; its map-frame centre:
        h = self.free.shape[0]
        cx = 0.5 * (boxes[:, 0] + boxes[:, 1]) * self.resolution
        cy = (h - 0.5 * (boxes[:, 2] + boxes[:, 3])) * self.resolution
        centre = _to_world(np.column_stack([cx, cy]), self.origin)
        size = np.column_stack([boxes[:, 1] - boxes[:, 0], boxes[:, 3] - boxes[:, 2]])
        yaw = np.full(boxes.shape[0], float(self.origin[2]))
        return np.column_stack([centre, size * self.resolution, yaw])

    def largest_free_region(self) -> NDArray[np.bool_]:
        """(H, W) the biggest 8-connected free region (computed once, read-only)."""
        if "_largest" in self.__dict__:
            return self.__dict__["_largest"]
        region = self._largest_free_region()
        region.setflags(write=False)
        self.__dict__["_largest"] = region
        return region

    def _largest_free_region(self) -> NDArray[np.bool_]:
        count, labels, stats, _ = cv2.connectedComponentsWithStats(
            self.free.astype(np.uint8), connectivity=8
        )
        if count <= 1:
            return np.zeros_like(self.free)
        biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        return labels == biggest


def _to_world(local: Array, origin: Array) -> Array:
    c, s = math.cos(origin[2]), math.sin(origin[2])
    return np.column_stack(
        [origin[0] + c * local[:, 0] - s * local[:, 1], origin[1] + s * local[:, 0] + c * local[:, 1]]
    )


# ---- reading -------------------------------------------------------------------------------


def _number(doc: dict[str, Any], key: str, source: Path, default: Any = None) -> float:
    if key not in doc:
        if default is not None:
            return float(default)
        raise RosMapError(f"{source}: {key}: required key is missing")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RosMapError(f"{source}: {key}: expected a finite number (got {value!r})")
    return float(value)


def read_yaml(path: Path) -> dict[str, Any]:
    """The map YAML's keys, checked; raises :class:`RosMapError` naming file and key."""
    if not path.is_file():
        raise RosMapError(f"{path}: map file not found")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise RosMapError(f"{path}: not a readable YAML file: {reason}") from None
    if not isinstance(doc, dict):
        raise RosMapError(f"{path}: expected a mapping of map_server keys")
    image = doc.get("image")
    if not isinstance(image, str) or not image:
        raise RosMapError(f"{path}: image: required key is missing or not a file name")
    resolution = _number(doc, "resolution", path)
    if resolution <= 0.0:
        raise RosMapError(f"{path}: resolution: must be positive (got {resolution:g})")
    origin = doc.get("origin")
    if (
        not isinstance(origin, list)
        or len(origin) != 3
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin)
        or not all(math.isfinite(v) for v in origin)
    ):
        raise RosMapError(f"{path}: origin: expected [x, y, yaw] (got {origin!r})")
    negate = doc.get("negate")
    if negate not in (0, 1, True, False):
        raise RosMapError(f"{path}: negate: expected 0 or 1 (got {negate!r})")
    occupied = _number(doc, "occupied_thresh", path)
    free = _number(doc, "free_thresh", path)
    for key, value in (("occupied_thresh", occupied), ("free_thresh", free)):
        if not 0.0 <= value <= 1.0:
            raise RosMapError(f"{path}: {key}: must be in [0, 1] (got {value:g})")
    if free > occupied:
        raise RosMapError(
            f"{path}: free_thresh: must not exceed occupied_thresh {occupied:g} (got {free:g})"
        )
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise RosMapError(f"{path}: mode: expected one of {', '.join(MODES)} (got {mode!r})")
    return {
        "image": image,
        "resolution": resolution,
        "origin": np.asarray(origin, dtype=float),
        "negate": bool(negate),
        "occupied_thresh": occupied,
        "free_thresh": free,
        "mode": mode,
    }


def map_server_values(
    pixels: NDArray[Any],
    mode: str,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> NDArray[np.int8]:
    """map_server's cell values (H, W) int8 for an image (H, W) or (H, W, C) of uint8 / uint16.

    Colour images are averaged over their channels; an alpha channel (the last of 2 or 4)
    is averaged in as ``max - alpha`` in trinary mode and makes non-opaque pixels unknown in
    scale mode, as map_server does.
    """
    pixels = np.asarray(pixels)
    top = float(np.iinfo(pixels.dtype).max) if pixels.dtype.kind in "ui" else 1.0
    data = pixels.astype(float) / top
    if data.ndim == 2:
        data = data[:, :, None]
    channels = data.shape[2]
    has_alpha = channels in (2, 4)
    colour = data[:, :, : channels - 1] if has_alpha else data
    alpha = data[:, :, -1] if has_alpha else np.ones(data.shape[:2])
    if mode == "trinary" and has_alpha:
        shade = (colour.sum(axis=2) + (1.0 - alpha)) / (colour.shape[2] + 1)
    else:
        shade = colour.mean(axis=2)
    occ = shade if negate else 1.0 - shade
    values = np.full(shade.shape, UNKNOWN, dtype=np.int8)
    if mode == "raw":
        percent = np.round(shade * 255.0)
        inside = (percent >= 0) & (percent <= 100)
        values[inside] = percent[inside].astype(np.int8)
        return values
    occupied, free = occ > occupied_thresh, occ < free_thresh
    if mode == "scale":
        between = ~occupied & ~free
        span = max(occupied_thresh - free_thresh, 1e-12)
        values[between] = np.rint((occ[between] - free_thresh) / span * 100.0).astype(np.int8)
    values[occupied] = OCCUPIED
    values[free] = FREE
    if mode == "scale":
        values[alpha < 1.0] = UNKNOWN
    return values


def free_cells(values: NDArray[np.int8], mode: str, free_thresh: float) -> NDArray[np.bool_]:
    """(H, W) cells the robot may be in: value 0 (raw mode: below ``100 free_thresh``)."""
    if mode == "raw":
        return (values >= 0) & (values < 100.0 * free_thresh)
    return values == FREE


def load_ros_map(path: str | Path, line_tolerance_m: float = DEFAULT_LINE_TOLERANCE_M) -> OccupancyMap:
    """Read a map_server YAML and its image, extract the line map and measure its fidelity.

    Raises :class:`RosMapError` (one line naming the file and key) for a missing or
    unreadable file, a YAML naming a missing or unreadable image, or a bad value.
    """
    started = time.perf_counter()
    path = Path(path)
    params = read_yaml(path)
    image_path = (path.parent / params["image"]).resolve()
    if not image_path.is_file():
        raise RosMapError(f"{path}: image: file {params['image']!r} not found")
    pixels = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
    if pixels is None or pixels.size == 0:
        raise RosMapError(f"{path}: image: {params['image']!r} is not a readable image")
    if pixels.ndim == 3 and pixels.shape[2] >= 3:  # OpenCV's BGR(A) order; the mean ignores it
        pixels = pixels[:, :, [2, 1, 0, *range(3, pixels.shape[2])]]
    values = map_server_values(
        pixels, params["mode"], params["negate"], params["occupied_thresh"], params["free_thresh"]
    )
    free = free_cells(values, params["mode"], params["free_thresh"])
    if not free.any():
        raise RosMapError(f"{path}: image: no free cell under free_thresh {params['free_thresh']:g}")
    resolution, origin = params["resolution"], params["origin"]
    pixel_segments, edge_mid = extract_segments(
        free, line_tolerance_m / resolution, MIN_REGION_M2 / resolution**2
    )
    h = free.shape[0]

    def world(points: Array) -> Array:
        local = np.column_stack([points[:, 0] * resolution, (h - points[:, 1]) * resolution])
        return _to_world(local, origin)

    segments = np.column_stack([world(pixel_segments[:, 0:2]), world(pixel_segments[:, 2:4])])
    grid = SegmentGrid(segments, cell_m=1.0)
    fidelity = measure_fidelity(grid, world(edge_mid))
    return OccupancyMap(
        path=path,
        values=values,
        free=free,
        resolution=resolution,
        origin=origin,
        line_tolerance_m=float(line_tolerance_m),
        segments=segments,
        fidelity=fidelity,
        load_time_s=time.perf_counter() - started,
        mode=params["mode"],
        _grid=grid,
    )


def measure_fidelity(grid: SegmentGrid, midpoints: Array) -> Fidelity:
    """Distances of cell-edge midpoints (N, 2) world to the nearest segment of ``grid``."""
    if midpoints.shape[0] == 0:
        return Fidelity(0.0, 0.0, 0)
    distance = grid.distance(midpoints, reach=1.0)
    far = ~np.isfinite(distance)
    if np.any(far):  # farther than a metre from every segment: measure against all of them
        distance[far] = SegmentGrid(grid.segments, cell_m=1e6).distance(midpoints[far], 1e6)
    return Fidelity(float(distance.mean()), float(distance.max()), int(midpoints.shape[0]))


# ---- line extraction -----------------------------------------------------------------------


def extract_segments(
    free: NDArray[np.bool_], tolerance_px: float, min_region_px: float = 0.0
) -> tuple[Array, Array]:
    """Segments along the boundaries of the free regions, in image coordinates.

    Args:
        free: (H, W) bool grid, row 0 at the top.
        tolerance_px: approxPolyDP's tolerance, in cells.
        min_region_px: free regions of fewer cells are skipped (nothing fits in them).

    Returns:
        segments (M, 4) c1, r1, c2, r2 on cell edges (a cell spans [c, c+1] x [r, r+1]), and
        the (E, 2) midpoints of the free / not-free cell edges of the traced regions (the
        fidelity's reference).
    """
    # Traced at twice the resolution: a one-cell-wide free sliver is then two sub-cells wide,
    # so its contour is a proper polygon rather than a path walked there and back, and the
    # corners 8-connected tracing cuts are cut by a quarter of what they would be.
    fine = np.repeat(np.repeat(free.astype(np.uint8), 2, axis=0), 2, axis=1)
    mask = np.pad(fine, 1)  # the image border counts as not free
    tolerance_px = 2.0 * tolerance_px
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep_label = stats[:, cv2.CC_STAT_AREA] >= 4.0 * min_region_px
    keep_label[0] = False
    segments: list[Array] = []
    # Outer boundaries of the free regions, traced through their boundary cells' centres.
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    for index, contour in enumerate(contours):
        if hierarchy[0][index][3] >= 0:
            continue  # a hole: an island of not-free cells, traced below
        c, r = contour.reshape(-1, 2)[0]
        if keep_label[labels[r, c]]:
            segments.append(_contour_segments(contour, tolerance_px))
    # Islands of not-free cells inside free regions (pillars, shelves): the holes of the
    # tracing above, which (following OpenCV's border following) joins free cells across a
    # diagonal and so not-free cells only through an edge: 4-connected components of the
    # not-free mask, each traced on its own through its cells' centres.
    solid = (1 - mask).astype(np.uint8)
    count4, labels4, stats4, _ = cv2.connectedComponentsWithStats(solid, connectivity=4)
    frame = labels4[0, 0]
    for label in range(1, count4):
        if label == frame:
            continue
        x, y, w, h = stats4[label, :4]
        crop = np.pad((labels4[y : y + h, x : x + w] == label).astype(np.uint8), 1)
        outline, _ = cv2.findContours(crop, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        contour = max(outline, key=len) + np.array([x - 1, y - 1], dtype=np.int32)
        segments.append(_contour_segments(contour, tolerance_px))
    kept_free = keep_label[labels][1:-1:2, 1:-1:2]
    mids = _edge_midpoints(kept_free, free)
    segs = np.vstack(segments) if segments else np.zeros((0, 4))
    return 0.5 * (segs - 1.0), mids


def _edge_midpoints(kept_free: NDArray[np.bool_], free: NDArray[np.bool_]) -> Array:
    """(E, 2) column, row midpoints of edges between a kept free cell and a not-free cell."""
    mids = []
    # vertical edges between (r, c) and (r, c+1): midpoint (c + 1, r + 0.5)
    a, b = kept_free[:, :-1] & ~free[:, 1:], ~free[:, :-1] & kept_free[:, 1:]
    r, c = np.nonzero(a | b)
    mids.append(np.column_stack([c + 1.0, r + 0.5]))
    a, b = kept_free[:-1, :] & ~free[1:, :], ~free[:-1, :] & kept_free[1:, :]
    r, c = np.nonzero(a | b)
    mids.append(np.column_stack([c + 0.5, r + 1.0]))
    return np.vstack(mids)


def _contour_segments(contour: NDArray[np.int32], tolerance_px: float) -> Array:
    """A traced outer contour (through its region's boundary cell centres) as segments on the
    cell edges: the polygon pushed half a cell outward, to where the region's cells end."""
    points = contour.reshape(-1, 2).astype(float)
    if points.shape[0] <= 2 or abs(cv2.contourArea(contour)) < 0.5:
        # A one-cell-wide sliver: its cells' outline is the boundary.
        lo, hi = points.min(axis=0), points.max(axis=0) + 1.0
        return _box_outline(lo, hi)
    simple = cv2.approxPolyDP(contour, max(tolerance_px, 0.5), closed=True).reshape(-1, 2)
    poly = simple.astype(float) + 0.5  # cell centres
    if poly.shape[0] < 3 or abs(_signed_area(poly)) < 1e-9:
        lo, hi = points.min(axis=0), points.max(axis=0) + 1.0
        return _box_outline(lo, hi)
    moved = _offset_polygon(poly, 0.5)
    return np.column_stack([moved, np.roll(moved, -1, axis=0)])


def _box_outline(lo: Array, hi: Array) -> Array:
    (x0, y0), (x1, y1) = lo, hi
    return np.array([[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]])


def _signed_area(poly: Array) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _offset_polygon(poly: Array, distance: float) -> Array:
    """Vertices of ``poly`` (N, 2) with every edge moved ``distance`` outward (negative:
    inward), each vertex at the meeting of its two moved edges (mitre capped at 2 distance)."""
    sign = 1.0 if _signed_area(poly) > 0 else -1.0
    edge = np.roll(poly, -1, axis=0) - poly
    length = np.maximum(np.linalg.norm(edge, axis=1), 1e-12)
    unit = edge / length[:, None]
    outward = sign * np.column_stack([unit[:, 1], -unit[:, 0]])  # right of a CCW edge
    n_prev, n_next = np.roll(outward, 1, axis=0), outward
    # Vertex shift v with v . n_prev = v . n_next = distance: v = d (n1 + n2) / (1 + n1 . n2).
    cos = np.einsum("ij,ij->i", n_prev, n_next)
    shift = distance * (n_prev + n_next) / np.maximum(1.0 + cos, 1e-9)[:, None]
    norm = np.linalg.norm(shift, axis=1)
    cap = 2.0 * abs(distance)
    too_far = norm > cap
    shift[too_far] *= (cap / norm[too_far])[:, None]
    return poly + shift


def rectangles(solid: NDArray[np.bool_]) -> NDArray[np.intp]:
    """Cover ``solid`` (H, W) exactly with few axis-aligned boxes (B, 4): c0, c1, r0, r1 with
    columns c0..c1-1 and rows r0..r1-1 (image rows, 0 at the top).

    Each row is cut into runs; a run identical to an open box's columns in the row above
    extends that box, any other run opens a new one. Exact, and linear in the cells.
    """
    h, w = solid.shape
    padded = np.zeros((h, w + 2), dtype=np.int8)
    padded[:, 1:-1] = solid
    change = np.diff(padded, axis=1)
    boxes: list[tuple[int, int, int, int]] = []
    open_boxes: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row
    for row in range(h):
        starts = np.flatnonzero(change[row] == 1)
        stops = np.flatnonzero(change[row] == -1)
        runs = set(zip(starts.tolist(), stops.tolist(), strict=True))
        for run in list(open_boxes):
            if run not in runs:
                boxes.append((run[0], run[1], open_boxes.pop(run), row))
        for run in runs:
            open_boxes.setdefault(run, row)
    for run, first in open_boxes.items():
        boxes.append((run[0], run[1], first, h))
    return np.array(sorted(boxes), dtype=np.intp).reshape(-1, 4)
