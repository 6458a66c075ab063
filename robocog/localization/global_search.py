"""Global localization: where in the whole map could this scan have been taken, and is it sure?

CGR (:mod:`robocog.localization.cgr`) tracks a pose it is given; it cannot find one. When the
localizer is lost, or starts with no idea, this module searches the map's whole free space
for poses that explain the current scan, and says whether one of them is unambiguously the
best. It is shaped in three stages, cheapest first, so the whole search costs tens of
milliseconds and the expensive exact test runs on a few dozen poses only:

1. **Coarse match on a likelihood field.** The map's wall faces are rasterised once and a
   distance transform gives, for every cell, the distance to the nearest face. A pose's
   coarse score is the mean of ``exp(-d^2 / 2 sigma^2)`` over the scan's end points placed
   by that pose. Every pose of a grid over the free space (``grid_m`` apart, ``yaw_steps``
   headings) is scored in one vectorised pass.
2. **Local refinement.** The best distinct poses (non-maximum suppression) are refined by
   a shrinking pattern search on a sharper field.
3. **Exact verification by ray casting.** For each refined pose the expected range of
   every ray is ray cast against the map (:func:`robocog.localization.raycast.raycast`)
   and compared with the measured one. A ray is *explained* when the two agree within
   ``hit_tolerance_m``, and *contradicted* when the laser saw farther than the map allows
   (through a wall, or no return where a wall should be). People and unmodeled boxes only
   shorten rays, so they lower the explained fraction but never contradict; a wrong pose
   contradicts. The likelihood field cannot see this (it ignores occlusion), which is why
   the verification is needed.

The verdict (:class:`SearchResult`) accepts the best hypothesis only when its scan is well
explained, barely contradicted, and no *distinct* hypothesis (farther than ``distinct_m`` or
``distinct_rad``) comes within ``ambiguity_margin`` of its score: a symmetric place stays
ambiguous rather than guessed. :func:`scan_consistency` is the same exact test for one pose,
which the localizer uses to keep its confidence honest while tracking.

Poses are ``(x, y, yaw)`` of the robot base in the world, metres and radians; scan points
are ``(N, 3)`` end points x, y and ray direction in the base frame (as CGR makes them). No
I/O and no clocks; randomness is not needed (the search is a deterministic grid).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_edt

from robocog.geometry import Array, Pose2, Segments, wrap_angle
from robocog.localization.raycast import raycast


@dataclass(frozen=True)
class GlobalSearchConfig:
    """Tuning of :class:`GlobalSearch`; metres and radians."""

    grid_m: float = 0.2  # spacing of candidate positions
    yaw_steps: int = 72  # candidate headings over the full circle
    clearance_m: float = 0.25  # candidates at least this far from every wall face
    cell_m: float = 0.05  # likelihood field resolution
    coarse_sigma_m: float = 0.25  # field width of the coarse score
    fine_sigma_m: float = 0.08  # field width of the refinement
    coarse_rays: int = 60  # scan rays used in the coarse pass
    keep: int = 40  # hypotheses refined and verified
    refine_rounds: int = 5  # pattern search rounds, the step halving each round
    hit_tolerance_m: float = 0.15  # a ray agreeing with the map this well is explained
    min_explained: float = 0.6  # the best hypothesis must explain this fraction of rays ...
    max_contradicted: float = 0.08  # ... and contradict at most this fraction
    distinct_m: float = 0.6  # hypotheses this far apart (or distinct_rad) are rivals
    distinct_rad: float = 0.5
    ambiguity_margin: float = 0.1  # a rival within this score of the best: ambiguous
    max_range_m: float = 10.0
    min_range_m: float = 0.05
    batch: int = 256  # positions scored per vectorised block (bounds memory)


@dataclass(frozen=True)
class Consistency:
    """How well one pose explains one scan (fractions of the usable rays)."""

    explained: float
    contradicted: float
    rays: int

    @property
    def score(self) -> float:
        """Explained minus twice contradicted: a wrong pose pays for seeing through walls."""
        return self.explained - 2.0 * self.contradicted


@dataclass(frozen=True)
class Hypothesis:
    pose: Pose2
    coarse: float
    consistency: Consistency


@dataclass(frozen=True)
class SearchResult:
    """The verdict of one global search.

    best: the best verified hypothesis (None if the scan had no usable ray). accepted:
    whether it may be used (well explained, not contradicted, not ambiguous). reason: why
    not, for the log. rival: the best distinct competitor. candidates: positions searched.
    """

    best: Hypothesis | None
    accepted: bool
    reason: str
    rival: Hypothesis | None = None
    candidates: int = 0
    hypotheses: list[Hypothesis] = field(default_factory=list)


class GlobalSearch:
    """Scan-to-map search over the whole free space of a line map.

    Args:
        faces: (M, 4) the laser-visible map lines x1, y1, x2, y2, metres, world (the wall
            faces, as CGR uses them).
        base_T_laser: (3,) the laser in the base frame.
        config: tuning.
    """

    def __init__(self, faces: Segments, base_T_laser: Pose2, config: GlobalSearchConfig):
        self.config = config
        faces = np.asarray(faces, dtype=float).reshape(-1, 4)
        self._faces = faces[np.hypot(faces[:, 2] - faces[:, 0], faces[:, 3] - faces[:, 1]) > 1e-9]
        self._base_T_laser = np.asarray(base_T_laser, dtype=float).reshape(3)
        self._origin, self._field = self._distance_field()
        self._positions = self._free_positions()

    @property
    def positions(self) -> Array:
        """(C, 2) candidate positions, metres, world: the enclosed free space on a grid."""
        return self._positions.copy()

    # -- map preprocessing --------------------------------------------------------------

    def _distance_field(self) -> tuple[Array, Array]:
        """Origin (2,) and (H, W) distance, metres, from each cell centre to the nearest face."""
        cell = self.config.cell_m
        lower = np.minimum(self._faces[:, 0:2], self._faces[:, 2:4]).min(axis=0) - 1.0
        upper = np.maximum(self._faces[:, 0:2], self._faces[:, 2:4]).max(axis=0) + 1.0
        shape = np.ceil((upper - lower) / cell).astype(int) + 1
        occupied = np.zeros((shape[1], shape[0]), dtype=bool)
        for x1, y1, x2, y2 in self._faces:
            count = max(2, int(np.ceil(np.hypot(x2 - x1, y2 - y1) / (0.5 * cell))) + 1)
            xs = np.linspace(x1, x2, count)
            ys = np.linspace(y1, y2, count)
            occupied[
                np.round((ys - lower[1]) / cell).astype(int),
                np.round((xs - lower[0]) / cell).astype(int),
            ] = True
        distance = distance_transform_edt(~occupied) * cell
        return lower, distance.astype(np.float32)

    def _free_positions(self) -> Array:
        """Grid positions clear of the faces and enclosed by the map in every direction."""
        config = self.config
        lower = np.minimum(self._faces[:, 0:2], self._faces[:, 2:4]).min(axis=0)
        upper = np.maximum(self._faces[:, 0:2], self._faces[:, 2:4]).max(axis=0)
        xs = np.arange(lower[0] + 0.5 * config.grid_m, upper[0], config.grid_m)
        ys = np.arange(lower[1] + 0.5 * config.grid_m, upper[1], config.grid_m)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        clear = self.field_at(grid) >= config.clearance_m
        grid = grid[clear]
        if grid.shape[0] == 0:
            return grid
        # Enclosed: rays in eight directions all hit a face (outside the outer walls some do not).
        directions = np.linspace(-np.pi, np.pi, 8, endpoint=False)
        enclosed = np.ones(grid.shape[0], dtype=bool)
        for start in range(0, grid.shape[0], config.batch):
            chunk = grid[start : start + config.batch]
            ranges = raycast(chunk, directions, self._faces)
            enclosed[start : start + config.batch] = np.all(np.isfinite(ranges), axis=1)
        return grid[enclosed]

    def field_at(self, points: Array) -> Array:
        """Distance (...,) metres from world points (..., 2) to the nearest face (grid lookup)."""
        cell = self.config.cell_m
        height, width = self._field.shape
        column = np.rint((points[..., 0] - self._origin[0]) / cell).astype(np.intp)
        row = np.rint((points[..., 1] - self._origin[1]) / cell).astype(np.intp)
        inside = (column >= 0) & (column < width) & (row >= 0) & (row < height)
        values = self._field[np.clip(row, 0, height - 1), np.clip(column, 0, width - 1)]
        return np.where(inside, values, np.float32(1e3))

    # -- the search ---------------------------------------------------------------------

    def search(self, points_base: Array, ranges: Array, angles: Array) -> SearchResult:
        """Search the whole free space for the pose of one scan.

        Args:
            points_base: (N, 3) usable scan end points x, y and ray direction, base frame.
            ranges: (K,) the full scan's ranges, metres (inf: no return); angles: (K,) in
                the laser frame, radians. The exact verification uses these.
        """
        config = self.config
        if points_base.shape[0] < 10 or self._positions.shape[0] == 0:
            return SearchResult(None, False, "too few laser returns")
        step = max(1, points_base.shape[0] // config.coarse_rays)
        coarse_points = points_base[::step, :2]
        yaws = np.linspace(-np.pi, np.pi, config.yaw_steps, endpoint=False)
        scores = self._coarse_scores(coarse_points, yaws)  # (C, Y)
        seeds = self._distinct_best(scores, yaws)
        refined = [self._refine(pose, points_base[:, :2]) for pose in seeds]
        rays = _strided_rays(ranges, angles, max(1, len(ranges) // 120))
        hypotheses = [
            Hypothesis(pose, coarse, scan_consistency(
                self._faces, self._base_T_laser, pose, *rays, config=config
            ))
            for pose, coarse in refined
        ]
        hypotheses.sort(key=lambda h: -h.consistency.score)
        hypotheses = _suppress(hypotheses, config.distinct_m, config.distinct_rad)
        return self._verdict(hypotheses)

    def _coarse_scores(self, points: Array, yaws: Array) -> Array:
        """(C, Y) mean field likelihood of the scan end points for every grid pose."""
        config = self.config
        cos, sin = np.cos(yaws), np.sin(yaws)
        rotated = np.stack(
            [
                cos[:, None] * points[None, :, 0] - sin[:, None] * points[None, :, 1],
                sin[:, None] * points[None, :, 0] + cos[:, None] * points[None, :, 1],
            ],
            axis=-1,
        )  # (Y, R, 2)
        scores = np.empty((self._positions.shape[0], yaws.shape[0]))
        inverse = -0.5 / config.coarse_sigma_m**2
        for start in range(0, self._positions.shape[0], config.batch):
            chunk = self._positions[start : start + config.batch]
            world = chunk[:, None, None, :] + rotated[None]  # (B, Y, R, 2)
            distance = self.field_at(world)
            scores[start : start + chunk.shape[0]] = np.exp(inverse * distance**2).mean(axis=2)
        return scores

    def _distinct_best(self, scores: Array, yaws: Array) -> list[tuple[Pose2, float]]:
        """The ``keep`` best grid poses, each at least a grid step or 2 yaw steps from the rest."""
        config = self.config
        order = np.argsort(-scores, axis=None)
        chosen: list[tuple[Pose2, float]] = []
        yaw_step = 2.0 * np.pi / config.yaw_steps
        for flat in order[: 50 * config.keep]:
            position, yaw_index = np.unravel_index(flat, scores.shape)
            pose = np.array([*self._positions[position], yaws[yaw_index]])
            if any(
                np.hypot(*(pose[:2] - other[:2])) < 1.5 * config.grid_m
                and abs(wrap_angle(pose[2] - other[2])) < 2.5 * yaw_step
                for other, _ in chosen
            ):
                continue
            chosen.append((pose, float(scores[position, yaw_index])))
            if len(chosen) >= config.keep:
                break
        return chosen

    def _refine(self, seed: tuple[Pose2, float], points: Array) -> tuple[Pose2, float]:
        """Shrinking pattern search of one pose on the sharp field; returns pose and score."""
        config = self.config
        pose = seed[0].copy()
        inverse = -0.5 / config.fine_sigma_m**2
        step = np.array([0.5 * config.grid_m, 0.5 * config.grid_m, np.pi / config.yaw_steps])
        moves = np.array(
            [[dx, dy, dt] for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dt in (-1, 0, 1)],
            dtype=float,
        )
        best = 0.0
        for _ in range(config.refine_rounds):
            for _ in range(3):
                trials = pose[None, :] + moves * step
                cos, sin = np.cos(trials[:, 2:3]), np.sin(trials[:, 2:3])
                world = np.stack(
                    [
                        trials[:, 0:1] + cos * points[None, :, 0] - sin * points[None, :, 1],
                        trials[:, 1:2] + sin * points[None, :, 0] + cos * points[None, :, 1],
                    ],
                    axis=-1,
                )
                values = np.exp(inverse * self.field_at(world) ** 2).mean(axis=1)
                index = int(np.argmax(values))
                best = float(values[index])
                if index == 13:  # the centre (no move) is best: shrink
                    break
                pose = trials[index]
            step = 0.5 * step
        pose[2] = wrap_angle(pose[2])
        return pose, best

    def _verdict(self, hypotheses: list[Hypothesis]) -> SearchResult:
        config = self.config
        count = int(self._positions.shape[0])
        if not hypotheses:
            return SearchResult(None, False, "no hypothesis", candidates=count)
        best = hypotheses[0]
        rival = hypotheses[1] if len(hypotheses) > 1 else None
        quality = best.consistency
        if quality.explained < config.min_explained:
            reason = f"best explains only {quality.explained:.2f} of the rays"
        elif quality.contradicted > config.max_contradicted:
            reason = f"best contradicts {quality.contradicted:.2f} of the rays"
        elif rival is not None and rival.consistency.score >= quality.score - config.ambiguity_margin:
            reason = (
                f"ambiguous: rival at {np.round(rival.pose, 2).tolist()} scores "
                f"{rival.consistency.score:.2f} against {quality.score:.2f}"
            )
        else:
            return SearchResult(best, True, "", rival, count, hypotheses)
        return SearchResult(best, False, reason, rival, count, hypotheses)


def scan_consistency(
    faces: Segments,
    base_T_laser: Pose2,
    pose: Pose2,
    ranges: Array,
    angles: Array,
    *,
    config: GlobalSearchConfig | None = None,
) -> Consistency:
    """The exact test of one pose against one scan, by ray casting the map.

    Args:
        faces: (M, 4) map lines, metres, world. base_T_laser: (3,) laser in the base frame.
        pose: (3,) base pose, world. ranges: (K,) measured ranges, metres (inf: no return).
        angles: (K,) ray angles in the laser frame, radians.

    A ray counts when the map predicts a hit within range or the laser returned one. It is
    explained within ``hit_tolerance_m`` of the prediction, and contradicted when the laser
    saw more than ``hit_tolerance_m`` (or nothing) beyond the predicted wall.
    """
    config = config or GlobalSearchConfig()
    ranges = np.asarray(ranges, dtype=float).reshape(-1)
    angles = np.asarray(angles, dtype=float).reshape(-1)
    lx, ly, lyaw = np.asarray(base_T_laser, dtype=float).reshape(3)
    x, y, yaw = np.asarray(pose, dtype=float).reshape(3)
    origin = np.array([x + np.cos(yaw) * lx - np.sin(yaw) * ly, y + np.sin(yaw) * lx + np.cos(yaw) * ly])
    expected = raycast(origin, angles + yaw + lyaw, faces, max_range=config.max_range_m)
    measured = np.where(np.isfinite(ranges), ranges, np.inf)
    with np.errstate(invalid="ignore"):
        too_close = measured < config.min_range_m
    measured = np.where(too_close, np.nan, measured)
    predicted = np.isfinite(expected)
    returned = np.isfinite(measured)
    counted = (predicted | returned) & ~too_close
    total = int(counted.sum())
    if total == 0:
        return Consistency(0.0, 0.0, 0)
    tolerance = config.hit_tolerance_m
    with np.errstate(invalid="ignore"):
        explained = predicted & returned & (np.abs(measured - expected) <= tolerance)
        beyond = predicted & (~returned | (measured > expected + tolerance)) & counted
        # A return where the map predicts nothing within range is a person or a box in open
        # floor (a big hall), not a wall seen through: unexplained, never contradicting.
    return Consistency(float(explained.sum()) / total, float(beyond.sum()) / total, total)


def scan_points(
    ranges: Array,
    angles: Array,
    base_T_laser: Pose2,
    *,
    stride: int = 1,
    min_range_m: float = 0.05,
    max_range_m: float = 10.0,
) -> Array:
    """(N, 3) usable rays of a strided scan: end point x, y and direction, base frame.

    ranges: (K,) metres (inf or NaN: no return); angles: (K,) laser frame, radians.
    """
    ranges = np.asarray(ranges, dtype=float).reshape(-1)[::stride]
    angles = np.asarray(angles, dtype=float).reshape(-1)[::stride]
    with np.errstate(invalid="ignore"):
        usable = np.isfinite(ranges) & (ranges >= min_range_m) & (ranges <= max_range_m)
    ranges, angles = ranges[usable], angles[usable]
    lx, ly, lyaw = np.asarray(base_T_laser, dtype=float).reshape(3)
    direction = angles + lyaw
    return np.column_stack(
        [lx + ranges * np.cos(direction), ly + ranges * np.sin(direction), direction]
    )


def _strided_rays(ranges: Array, angles: Array, stride: int) -> tuple[Array, Array]:
    ranges = np.asarray(ranges, dtype=float).reshape(-1)
    angles = np.asarray(angles, dtype=float).reshape(-1)
    return ranges[::stride], angles[::stride]


def _suppress(hypotheses: list[Hypothesis], distinct_m: float, distinct_rad: float) -> list[Hypothesis]:
    """Keep, best first, only hypotheses distinct from every better one."""
    kept: list[Hypothesis] = []
    for hypothesis in hypotheses:
        if all(
            np.hypot(*(hypothesis.pose[:2] - other.pose[:2])) >= distinct_m
            or abs(wrap_angle(hypothesis.pose[2] - other.pose[2])) >= distinct_rad
            for other in kept
        ):
            kept.append(hypothesis)
    return kept


def map_extent(faces: Segments) -> Array:
    """(2,) width and height, metres, of the map's bounding box."""
    faces = np.asarray(faces, dtype=float).reshape(-1, 4)
    points = np.vstack([faces[:, 0:2], faces[:, 2:4]])
    return points.max(axis=0) - points.min(axis=0)


__all__ = [
    "Consistency",
    "GlobalSearch",
    "GlobalSearchConfig",
    "Hypothesis",
    "SearchResult",
    "map_extent",
    "scan_consistency",
    "scan_points",
]
