"""People tracker: laser returns the map does not explain, followed over time as objects.

The band and the planner used to see every unmapped laser return as a wall that appeared
this very instant, so a person walking across the path was "a blocked path" and the robot
replanned around someone who had already gone. Here those returns become *tracks* with a
position and a velocity, so a walking person can be waited for or passed, and only what
stands still (a box, a person standing in a door for long) is reported as an obstacle.

Each :meth:`PeopleTracker.update` (one laser scan):

1. **clusters**: the unexplained returns (world frame) are grouped by single linkage
   (points closer than ``cluster_distance``, cKDTree pairs + connected components). A
   cluster no wider than ``person_width`` is taken as the visible arc of a cylinder (a
   person's legs and body): its centre is the centre of the circle of radius
   ``person_radius`` that fits the arc best (least squares on the distances, a few
   Gauss-Newton steps from ``(2/pi) r`` behind the arc's centroid, away from the sensor).
   A centroid rule alone slid sideways by 0.2 m when the arc was cut (a person at the edge
   of the laser's field of view, or half hidden by a door jamb), and a person walking at
   the robot then seemed to pass on the wrong side. Wider clusters (boxes, furniture) keep
   their centroid. How badly that circle fits (``misfit``, RMS of the distances to it) tells
   a box's face or corner from a person: a box seen through a door, its visible part growing
   and shrinking behind the jamb as the robot drove by, slid its fitted centre at 0.3 m/s
   and made a "walker" the robot gave way to (a person's arc fits within 0.015 m at 0.01 m
   range noise, that box within 0.05 m);
2. **association**: the tracks' constant-velocity predictions are matched to cluster
   centres by the Hungarian method (``scipy.optimize.linear_sum_assignment``) on Euclidean
   distance, pairs farther than ``gate`` refused. Prediction is what keeps two people who
   cross apart: while their clusters merge, one track coasts on its velocity;
3. **filter**: a constant-velocity Kalman filter per track (state x, y, vx, vy; white-noise
   acceleration ``accel_std``; measurement noise ``measurement_std``);
4. **life**: a track is *confirmed* after ``confirm_hits`` updates, deleted when unseen for
   ``max_missed_s`` (tentative tracks after one miss);
5. **motion**: a track is *moving* once its filtered speed exceeds ``moving_speed`` for
   ``moving_confirm_s``, while it is no wider than a person and a person's circle fits it
   (its misfit at most ``person_misfit``), and *static* again below
   ``static_speed`` (hysteresis); ``moved``
   remembers that it was ever moving (a person, not a box; a track born where a walking
   track was just lost inherits it: the same person, seen again), ``walk`` the velocity it
   last walked with, and ``static_s`` how long it has stood still (within ``stand_radius``
   of one place, walker or not). The heir of a lost walker also takes its ``walk`` and, if
   it stood where the heir is born, its standing time: a robot turning on the spot lost
   and found a paused person every second, each new track "just stopped", and the crossing
   policy waited for them for good while they, polite, waited for the robot.

Pure numpy/scipy, synchronous, deterministic. Frames: world; units metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from robocog.geometry import Array, Points2, Segments, point_segment_distance
from robocog.mapping.segment_grid import SegmentGrid

__all__ = [
    "Cluster", "PeopleTracker", "Track", "TrackerConfig", "clusters", "fit_circle", "unexplained",
]

ARC_CENTROID = 2.0 / math.pi  # centroid of a half circle's arc, in radii from the centre


@dataclass(frozen=True)
class TrackerConfig:
    cluster_distance: float = 0.2
    """Returns closer than this (m) belong to one cluster."""
    min_points: int = 3
    """Smaller clusters are noise."""
    person_width: float = 0.8
    """Clusters up to this wide (m) are treated as a cylinder's visible arc."""
    person_radius: float = 0.25
    """Radius (m) of the circle fitted to such an arc (a person's body, seen at laser height)."""
    person_misfit: float = 0.03
    """A track whose clusters that circle fits worse than this (m, RMS; the latest or the
    smoothed misfit) is no person (a box's face or corner) and does not start walking."""
    gate: float = 0.7
    """Largest distance (m) from a track's prediction to a cluster it may take."""
    measurement_std: float = 0.05
    accel_std: float = 1.5
    """White-noise acceleration of the constant-velocity model, m/s^2."""
    initial_speed_std: float = 1.0
    confirm_hits: int = 3
    max_missed_s: float = 1.0
    moving_speed: float = 0.25
    static_speed: float = 0.12
    moving_confirm_s: float = 0.4
    max_range: float = 8.0
    """Returns farther than this from the sensor are not tracked (m)."""
    heir_distance: float = 0.8
    heir_s: float = 3.0
    """A track born within ``heir_distance`` (m) of where a walking track was lost less than
    ``heir_s`` ago is taken to be that person again (it keeps ``moved``), not a new box."""
    stand_radius: float = 0.35
    """A track that is not walking but has gone this far (m) from where it stood is not
    standing (two people walking side by side are one cluster too wide to walk)."""
    forget_walk_s: float = 15.0
    """A track that has stood still this long is static again (``moved`` cleared): a person
    lost beside a box hands ``moved`` to the box (as an heir, or by the association sliding
    onto it), and someone standing in a door for that long is in the way like a box."""


@dataclass(frozen=True)
class Cluster:
    centre: Array  # (2,) metres, world
    width: float  # largest extent across, metres
    points: Points2  # (K, 2)
    misfit: float = 0.0  # RMS distance (m) of the points to a person's circle at the centre


@dataclass
class Track:
    """One tracked object. state: (4,) x, y (m), vx, vy (m/s), world; cov (4, 4)."""

    id: int
    state: Array
    cov: Array
    born: float
    last_seen: float
    width: float
    misfit: float = 0.0
    """:attr:`Cluster.misfit` of its clusters, metres: the latest, or the smoothed one when
    that is larger."""
    hits: int = 1
    confirmed: bool = False
    moving: bool = False
    moved: bool = False
    fast_since: float | None = None
    still_since: float = 0.0
    stamp: float = 0.0
    anchor: Array = field(default_factory=lambda: np.zeros(2))
    """(2,) metres, world: where it stood since ``still_since``."""
    walk: Array = field(default_factory=lambda: np.zeros(2))
    """(2,) m/s, world: the velocity when last seen walking (zero if never)."""
    history: list[Array] = field(default_factory=list)

    @property
    def position(self) -> Array:
        return self.state[:2].copy()

    @property
    def velocity(self) -> Array:
        return self.state[2:].copy()

    @property
    def speed(self) -> float:
        return float(math.hypot(self.state[2], self.state[3]))

    def static_s(self, now: float) -> float:
        """How long, seconds, the track has been standing still (0 while it moves)."""
        return 0.0 if self.moving else max(0.0, now - self.still_since)

    def as_dict(self, now: float) -> dict[str, Any]:
        """The blackboard's view of the track (plain floats, rounded)."""
        return {
            "id": self.id,
            "x": round(float(self.state[0]), 4),
            "y": round(float(self.state[1]), 4),
            "vx": round(float(self.state[2]), 4),
            "vy": round(float(self.state[3]), 4),
            "speed": round(self.speed, 4),
            "moving": self.moving,
            "moved": self.moved,
            "static_s": round(self.static_s(now), 3),
            "walk_vx": round(float(self.walk[0]), 4),
            "walk_vy": round(float(self.walk[1]), 4),
            "width": round(self.width, 3),
            "misfit": round(self.misfit, 4),
            "age_s": round(now - self.born, 3),
        }


def unexplained(
    points: Points2, faces: Segments, margin: float, index: SegmentGrid | None = None
) -> Points2:
    """The returns (K, 2) farther than ``margin`` (m) from every map face (M, 4), world.

    ``index``: a :class:`SegmentGrid` of the same faces; with it each return is measured
    against the faces of its neighbourhood only (the same answer: 0.9 ms instead of 14 ms
    for a scan in a 200-face flat; the full (points x faces) block grows with the map).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0 or len(faces) == 0:
        return p
    if index is not None:
        return p[index.distance(p, margin) > margin]
    return p[point_segment_distance(p, faces).min(axis=1) > margin]


def clusters(points: Points2, sensor: Array, config: TrackerConfig) -> list[Cluster]:
    """Single-linkage clusters of points (K, 2), world; centres as in the module docstring."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(p) < config.min_points:
        return []
    pairs = cKDTree(p).query_pairs(config.cluster_distance, output_type="ndarray")
    n = len(p)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    out = []
    for label in range(count):
        members = p[labels == label]
        if len(members) < config.min_points:
            continue
        centroid = members.mean(axis=0)
        width = float(2.0 * np.max(np.linalg.norm(members - centroid, axis=1)))
        centre = centroid
        radius = config.person_radius
        if width <= config.person_width:
            away = centroid - np.asarray(sensor, dtype=float)
            distance = float(np.hypot(*away))
            if distance > 1e-6:
                start = centroid + away / distance * ARC_CENTROID * min(0.5 * width, radius)
                centre = fit_circle(members, start, radius)
        misfit = float(np.sqrt(np.mean((np.linalg.norm(members - centre, axis=1) - radius) ** 2)))
        out.append(Cluster(centre, width, members, misfit))
    return out


def fit_circle(points: Points2, start: Array, radius: float, steps: int = 6) -> Array:
    """Centre (2,) of the circle of ``radius`` (m) nearest the arc points (K, 2), world.

    Gauss-Newton on the residuals ``|p - c| - radius`` from ``start``; a step longer than
    the radius is clipped, and a fit that ends farther than the radius from where it began
    (points that are no arc) gives ``start`` back.
    """
    centre = np.asarray(start, dtype=float).copy()
    for _ in range(steps):
        delta = centre - points
        distance = np.maximum(np.linalg.norm(delta, axis=1), 1e-9)
        jacobian = delta / distance[:, None]  # d|p - c| / dc
        residual = distance - radius
        normal = jacobian.T @ jacobian
        if abs(np.linalg.det(normal)) < 1e-12:
            break
        step = -np.linalg.solve(normal, jacobian.T @ residual)
        size = float(np.hypot(*step))
        if size > radius:
            step *= radius / size
        centre += step
        if size < 1e-4:
            break
    if float(np.hypot(*(centre - start))) > radius:
        return np.asarray(start, dtype=float).copy()
    return centre


class PeopleTracker:
    """Tracks of unexplained laser clusters; :meth:`update` once per scan."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracks: list[Track] = []
        self._next_id = 1
        self._now: float | None = None
        self.started = 0
        """Tracks begun so far (tentative ones included)."""
        self._lost: list[tuple[Track, float]] = []  # lost walking tracks, when lost

    def update(self, points: Points2, sensor: Array, now: float) -> list[Track]:
        """One scan: unexplained returns (K, 2) world, the sensor's (2,) position, sim time.

        Returns the confirmed tracks after the update.
        """
        cfg = self.config
        sensor = np.asarray(sensor, dtype=float).reshape(2)
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(p):
            p = p[np.linalg.norm(p - sensor, axis=1) <= cfg.max_range]
        found = clusters(p, sensor, cfg)
        dt = 0.0 if self._now is None else max(0.0, now - self._now)
        self._now = now
        for track in self.tracks:
            self._predict(track, dt)
        matched_tracks, matched_clusters = self._associate(found)
        for t_index, c_index in zip(matched_tracks, matched_clusters, strict=True):
            self._correct(self.tracks[t_index], found[c_index], now)
        taken = set(matched_clusters)
        kept = []
        for index, track in enumerate(self.tracks):
            if index in matched_tracks:
                kept.append(track)
                continue
            missing = now - track.last_seen
            if track.confirmed and missing <= cfg.max_missed_s:
                kept.append(track)
            elif track.moved:
                self._lost.append((track, now))
        self.tracks = kept
        self._lost = [(lost, t) for lost, t in self._lost if now - t <= cfg.heir_s]
        for index, cluster in enumerate(found):
            if index not in taken:
                self._birth(cluster, now)
        for track in self.tracks:
            self._classify(track, now)
        return self.confirmed()

    def confirmed(self) -> list[Track]:
        return [track for track in self.tracks if track.confirmed]

    # --- steps ----------------------------------------------------------------------------

    def _predict(self, track: Track, dt: float) -> None:
        if dt <= 0.0:
            return
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        q1 = self.config.accel_std**2 * np.array(
            [[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]]
        )
        q = np.zeros((4, 4))
        q[np.ix_([0, 2], [0, 2])] = q1
        q[np.ix_([1, 3], [1, 3])] = q1
        track.state = f @ track.state
        track.cov = f @ track.cov @ f.T + q

    def _associate(self, found: list[Cluster]) -> tuple[list[int], list[int]]:
        if not self.tracks or not found:
            return [], []
        predicted = np.array([track.state[:2] for track in self.tracks])
        centres = np.array([cluster.centre for cluster in found])
        cost = np.linalg.norm(predicted[:, None, :] - centres[None, :, :], axis=-1)
        big = 1e6
        gated = np.where(cost <= self.config.gate, cost, big)
        rows, cols = linear_sum_assignment(gated)
        ok = gated[rows, cols] < big
        return rows[ok].tolist(), cols[ok].tolist()

    def _correct(self, track: Track, cluster: Cluster, now: float) -> None:
        h = np.zeros((2, 4))
        h[0, 0] = h[1, 1] = 1.0
        r = self.config.measurement_std**2 * np.eye(2)
        innovation = cluster.centre - h @ track.state
        s = h @ track.cov @ h.T + r
        gain = track.cov @ h.T @ np.linalg.inv(s)
        track.state = track.state + gain @ innovation
        track.cov = (np.eye(4) - gain @ h) @ track.cov
        track.hits += 1
        track.last_seen = now
        track.stamp = now
        track.width = 0.7 * track.width + 0.3 * cluster.width
        # rises at once, falls slowly: one bad fit is enough to doubt a walker
        track.misfit = max(cluster.misfit, 0.7 * track.misfit + 0.3 * cluster.misfit)
        if track.hits >= self.config.confirm_hits:
            track.confirmed = True

    def _birth(self, cluster: Cluster, now: float) -> None:
        cfg = self.config
        cov = np.diag(
            [cfg.measurement_std**2, cfg.measurement_std**2,
             cfg.initial_speed_std**2, cfg.initial_speed_std**2]
        )
        state = np.array([cluster.centre[0], cluster.centre[1], 0.0, 0.0])
        track = Track(
            self._next_id, state, cov, now, now, cluster.width, cluster.misfit,
            still_since=now, stamp=now, anchor=np.asarray(cluster.centre, dtype=float).copy(),
        )
        self._inherit(track, cluster.centre)
        self.tracks.append(track)
        self._next_id += 1
        self.started += 1

    def _inherit(self, track: Track, centre: Array) -> None:
        """A track born within ``heir_distance`` of where a walking track was lost is that
        person again: it takes ``moved`` and the walk from the nearest such track, and its
        standing time when it was standing within ``stand_radius`` of here."""
        cfg = self.config
        if not self._lost:
            return
        gaps = [float(np.hypot(*(lost.position - centre))) for lost, _ in self._lost]
        nearest = int(np.argmin(gaps))
        if gaps[nearest] > cfg.heir_distance:
            return
        lost = self._lost[nearest][0]
        track.moved = True
        track.walk = lost.walk.copy()
        if not lost.moving and float(np.hypot(*(lost.anchor - centre))) <= cfg.stand_radius:
            track.still_since = lost.still_since
            track.anchor = lost.anchor.copy()

    def _classify(self, track: Track, now: float) -> None:
        cfg = self.config
        speed = track.speed
        # a velocity is only believed once the filter has seen a few updates
        settled = track.hits >= cfg.confirm_hits + 2
        # something wider than a person, or that a person's circle does not fit (a box seen
        # from a changing viewpoint), never walks
        person = track.width <= cfg.person_width and track.misfit <= cfg.person_misfit
        if settled and speed > cfg.moving_speed and person:
            if track.fast_since is None:
                track.fast_since = now
            if not track.moving and now - track.fast_since >= cfg.moving_confirm_s:
                track.moving = True
                track.moved = True
        else:
            track.fast_since = None
        if track.moving and speed < cfg.static_speed:
            track.moving = False
            track.still_since = now
            track.anchor = track.state[:2].copy()
        went = float(np.hypot(*(track.state[:2] - track.anchor)))
        if not track.moving and went > cfg.stand_radius:
            # not a walker, but not standing either: someone whose cluster merged with
            # another's (walking past a person in a door) stood for seconds "since birth" and
            # was taken for a box blocking the door
            track.still_since = now
            track.anchor = track.state[:2].copy()
        if track.moving and speed >= cfg.moving_speed:
            track.walk = track.state[2:].copy()
        if track.moved and not track.moving and now - track.still_since >= cfg.forget_walk_s:
            track.moved = False  # still for long: a box the person passed, or one in the way
