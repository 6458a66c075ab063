"""What the page sees of a live run: a published snapshot turned into plain JSON types.

The web server runs on its own thread and reads only what the run publishes through its
capability (:class:`web.port.WebPort`): a copy-on-write snapshot of the blackboard, the
recent events and a few scenario facts (:class:`web.port.RunInfo`). Everything here is
synchronous, cheap and defensive:

- **One snapshot per document.** ``status``, ``hello`` and ``frame`` take one
  :class:`web.port.Published` and read nothing else, so a document is consistent even while
  the agent writes on.
- **Cheap.** Heavy conversions (the scan mapped into the world, particles, the band) are
  cached by the versions of the keys they come from, so fifty WebSocket clients and a few
  hundred status requests per second cost one conversion per change, not one per reader.
- **Defensive.** Each section of a status is built on its own; a key that is missing gives
  ``None``, and a key holding something unexpected (a future writer, a half-built feature)
  gives ``None`` plus an entry in ``errors``, never an exception into the server.
- **Honest about truth.** Ground truth (``truth/*``) is shown only when the run is a
  simulation with evaluation on (``RunInfo.evaluation``).
- **No file system.** Text sections go through :class:`web.port.PathNamer`: files are
  named relative to the data directory (or the scenario's folder), never absolutely.

Units are SI and the frame is the world's unless a name says otherwise.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import structlog

from blackboard import Event, Snapshot
from blackboard.innermodel import jsonable
from robocog.geometry import wall_clearance
from web.port import Published, WebPort, snapshot_transform
from web.schemas import MapContext

log = structlog.get_logger("robocog.web")

# Keys the page draws; the ones marked "future" are written by actors still to come.
BELIEF = "belief/pose"
SCAN = "laser/scan"
BASE_TF = "tf/base_link"
BAND = "band/nodes"  # future: elastic band nodes (N, 2)
PATH = "path/points"  # future: planned path (N, 2)
PARTICLES = "localizer/particles"  # future: CGR particles (P, 3)
GOAL = "goal/current"  # future: the planner's current goal (x, y)
TASK = "task/status"
OUTCOMES = "task/outcomes"
EVAL = "eval/summary"
STATS = "stats/actors"
CONTROLLER = "controller/state"
COMMAND = "cmd/base"
LOCALIZER_STATUS = "belief/status"  # localizer state, confidence, inliers
PLANNER_STATUS = "planner/status"
BAND_STATE = "band/state"
TRUTH_POSE = "truth/pose"
TRUTH_PEOPLE = "truth/people"
TRACKS = "people/tracks"  # the tracker's confirmed tracks (list of dicts, world)
TRUTH_OBJECTS = "truth/objects"
ARM_STATE = "arm/state"
SEEN = "bring/seen"  # the bring task's latest markerless estimate (world xy in "world")
CAMERA = "camera/image"
THUMBNAIL_PERIOD_S = 1.0  # sim seconds between head-camera thumbnails
MAP_SEGMENTS = "attr/map/segments"
MAP_WALL = "attr/map/wall_thickness"
MAP_FACES = "attr/map/faces"
MAP_OBSTACLES = "attr/map/obstacle_lines"
LASER_FRAME = "laser_link"

RTF_WINDOW_S = 3.0
NUMERIC_SECTIONS = frozenset(
    {"belief", "scan", "band", "path", "particles", "goal", "truth", "camera"}
)
MAX_FRAME_EVENTS = 100  # a frame carries at most this many new events (the newest)


def rounded(values: Any, decimals: int = 3, columns: int | None = None) -> list[Any] | None:
    """``values`` as nested lists rounded to ``decimals``; non-finite entries become None."""
    if values is None:
        return None
    array = np.asarray(values, dtype=float)
    if columns is not None:
        array = array.reshape(-1, array.shape[-1])[:, :columns]
    result: list[Any] = jsonable(np.round(array, decimals))
    return result


def event_json(event: Event) -> dict[str, Any]:
    return {
        "seq": event.seq,
        "id": event.id,
        "type": event.type,
        "source": event.source,
        "stamp": round(event.stamp, 4),
        "version": event.version,
        "parent_id": event.parent_id,
        "data": jsonable(event.data),
    }


def ellipse_2sigma(cov_xy: np.ndarray) -> dict[str, float]:
    """Semi-axes ``a >= b`` (metres) and orientation of ``a`` (rad) of the 2-sigma ellipse."""
    cov = 0.5 * (cov_xy + cov_xy.T)
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    major = eigenvectors[:, 1]
    return {
        "a": round(2.0 * math.sqrt(float(eigenvalues[1])), 4),
        "b": round(2.0 * math.sqrt(float(eigenvalues[0])), 4),
        "angle": round(math.atan2(float(major[1]), float(major[0])), 4),
    }


def actor_health(stats: dict[str, Any]) -> str:
    """``ok``, ``restarted`` (it crashed at least once), ``slow`` (below 90 % of its target
    rate in sim time) or ``overrunning`` (more than 1 % of its steps overran their period)."""
    ticks = int(stats.get("ticks", 0))
    if int(stats.get("restarts", 0)) > 0:
        return "restarted"
    target, rate = float(stats.get("target_hz", 0.0)), float(stats.get("rate_hz", 0.0))
    if ticks > 2 and target > 0 and rate < 0.9 * target:
        return "slow"
    if ticks > 0 and int(stats.get("overruns", 0)) > 0.01 * ticks:
        return "overrunning"
    return "ok"


class LiveView:
    """Builds the JSON of ``/api/status``, ``/api/scan`` and the WebSocket frames."""

    def __init__(self, port: WebPort) -> None:
        self.port = port
        self.info = port.info
        self.evaluation = bool(port.info.evaluation)
        self.radius_m = float(port.info.robot_radius_m)
        self.pub: Published | None = None
        self.bb: Snapshot | Any = None  # the snapshot of the document being built
        self._cache: dict[str, tuple[tuple[int, ...], Any]] = {}
        self._clock: deque[tuple[float, float]] = deque()
        self._started_wall = time.perf_counter()
        self.last_web_goal: dict[str, Any] | None = None
        self._status_cache: tuple[tuple[Any, ...], dict[str, Any]] | None = None
        self.status_builds = 0  # how many status documents were built (a cache key)
        self._thumb: tuple[int, str | None] | None = None  # (sim-second slot, JPEG base64)

    # -- time -------------------------------------------------------------------------

    def use(self, published: Published) -> None:
        """Build the next documents from ``published``."""
        self.pub, self.bb = published, published.snapshot

    def sample_clock(self, published: Published) -> None:
        """Record (wall, sim) time of a publication; the real-time factor is measured over
        the last seconds."""
        wall = published.wall
        if self._clock and self._clock[-1][0] == wall:
            return
        self._clock.append((wall, published.sim_s))
        while len(self._clock) > 2 and wall - self._clock[0][0] > RTF_WINDOW_S:
            self._clock.popleft()

    def real_time_factor(self) -> float | None:
        """Sim seconds per wall second over the last few seconds; None before two samples."""
        if len(self._clock) < 2:
            return None
        (wall0, sim0), (wall1, sim1) = self._clock[0], self._clock[-1]
        if wall1 - wall0 < 0.05:
            return None
        return round((sim1 - sim0) / (wall1 - wall0), 3)

    # -- cached conversions -------------------------------------------------------------

    def _cached(self, name: str, keys: Iterable[str], build: Callable[[], Any]) -> Any:
        versions = tuple(self.bb.key_version(key) for key in keys)
        hit = self._cache.get(name)
        if hit is not None and hit[0] == versions:
            return hit[1]
        value = build()
        self._cache[name] = (versions, value)
        return value

    def _array_key(self, key: str, columns: int, decimals: int = 3) -> list[Any] | None:
        def build() -> list[Any] | None:
            value = self.bb.get(key, None)
            if value is None:
                return None
            array = np.asarray(value, dtype=float)
            if array.ndim != 2 or array.shape[1] < columns:
                raise ValueError(f"{key} has shape {array.shape}, expected (N, >={columns})")
            return rounded(array, decimals, columns)

        result: list[Any] | None = self._cached(key, (key,), build)
        return result

    # -- sections -----------------------------------------------------------------------

    def belief(self) -> dict[str, Any] | None:
        def build() -> dict[str, Any] | None:
            estimate = self.bb.get(BELIEF, None)
            if estimate is None:
                return None
            pose = np.asarray(estimate.pose, dtype=float)
            cov = np.asarray(estimate.cov, dtype=float).reshape(3, 3)
            return {
                "stamp": round(float(estimate.stamp), 4),
                "pose": rounded(pose, 4),
                "cov": jsonable(cov),
                "sigma": rounded(np.sqrt(np.clip(np.diag(cov), 0.0, None)), 5),
                "ellipse_2sigma": ellipse_2sigma(cov[:2, :2]),
            }

        result: dict[str, Any] | None = self._cached("belief", (BELIEF,), build)
        return result

    def scan(self) -> dict[str, Any] | None:
        """The latest scan's returns mapped into the world through the belief (N, 2)."""

        def build() -> dict[str, Any] | None:
            scan = self.bb.get(SCAN, None)
            if scan is None:
                return None
            points = scan.points()
            world_T_laser = snapshot_transform(self.bb, "world", LASER_FRAME)
            world = points @ world_T_laser[:3, :3].T + world_T_laser[:3, 3]
            yaw = math.atan2(world_T_laser[1, 0], world_T_laser[0, 0])
            return {
                "stamp": round(float(scan.stamp), 4),
                "frame": "world",
                "origin": rounded([world_T_laser[0, 3], world_T_laser[1, 3], yaw], 4),
                "count": len(world),
                "points": rounded(world[:, :2], 3),
            }

        result: dict[str, Any] | None = self._cached("scan", (SCAN, BASE_TF), build)
        return result

    def goal(self) -> dict[str, Any] | None:
        """The planner's current goal once a planner writes ``goal/current`` (None: no goal);
        without a planner, the last goal posted from the web."""
        if not self.bb.has(GOAL):
            return self.last_web_goal
        value = self.bb.get(GOAL)
        if value is None:
            return None
        x, y = (float(v) for v in np.asarray(value, dtype=float).reshape(-1)[:2])
        return {"x": round(x, 4), "y": round(y, 4), "source": "planner"}

    def truth(self) -> dict[str, Any] | None:
        if not self.evaluation:
            return None
        pose = self.bb.get(TRUTH_POSE, None)
        people = self._array_key(TRUTH_PEOPLE, 2)
        if pose is None and people is None:
            return None
        result: dict[str, Any] = {
            "pose": None if pose is None else rounded(pose, 4),
            "people": people,
        }
        belief = self.belief()
        if pose is not None and belief is not None:
            truth_xy, belief_pose = np.asarray(pose, dtype=float), belief["pose"]
            error = math.hypot(belief_pose[0] - truth_xy[0], belief_pose[1] - truth_xy[1])
            yaw_error = math.remainder(belief_pose[2] - float(truth_xy[2]), 2 * math.pi)
            result["error_m"] = round(error, 4)
            result["yaw_error_rad"] = round(yaw_error, 4)
        return result

    def actors(self) -> dict[str, Any] | None:
        def build() -> dict[str, Any] | None:
            stats = self.bb.get(STATS, None)
            if stats is None:
                return None
            return {
                name: {**jsonable(values), "health": actor_health(values)}
                for name, values in stats.items()
            }

        result: dict[str, Any] | None = self._cached("actors", (STATS,), build)
        return result

    def controller(self) -> dict[str, Any]:
        return {"state": jsonable(self.bb.get(CONTROLLER, None)), "cmd": self.command()}

    def navigation(self) -> dict[str, Any]:
        """What the localizer, the planner and the band say of themselves (small dicts)."""
        return {
            "localizer": jsonable(self.bb.get(LOCALIZER_STATUS, None)),
            "planner": jsonable(self.bb.get(PLANNER_STATUS, None)),
            "band": jsonable(self.bb.get(BAND_STATE, None)),
        }

    def tracks(self) -> list[list[float]] | None:
        """The tracker's tracks as ``[id, x, y, vx, vy, moving]`` rows (metres, m/s, world)."""

        def build() -> list[list[float]] | None:
            tracks = self.bb.get(TRACKS, None)
            if not tracks:
                return None
            return [
                [t["id"], t["x"], t["y"], round(t["vx"], 3), round(t["vy"], 3), int(t["moving"])]
                for t in tracks
            ]

        return self._cached("tracks", (TRACKS,), build)

    def command(self) -> dict[str, float] | None:
        twist = self.bb.get(COMMAND, None)
        if twist is None:
            return None
        return {k: round(float(getattr(twist, k)), 4) for k in ("vx", "vy", "wz")}

    def map_context(self) -> MapContext:
        """The map's segments (from the InnerModel's map node) and the clearance a goal needs,
        the planner's: robot radius + half a wall + the scenario's ``planner.margin_m``."""

        def build() -> MapContext:
            margin = float(self.info.planner_margin_m)
            faces = self.bb.get(MAP_FACES, None)
            if self.info.wall_thickness_m == 0.0 and faces is not None and len(faces):
                # a ROS map: its lines are the wall faces the laser sees, no half wall to add;
                # a goal needs the robot's radius + the planner's margin from them
                return MapContext(np.asarray(faces, dtype=float).reshape(-1, 4),
                                  self.radius_m + margin)
            segments = self.bb.get(MAP_SEGMENTS, None)
            if segments is None:
                segments = self.info.map_segments
            tables = self.bb.get(MAP_OBSTACLES, None)
            if tables is not None:  # the centre lines and the tables' (inset) outlines
                segments = tables
            wall = float(self.bb.get(MAP_WALL, self.info.wall_thickness_m))
            # the planner's own rule: radius + half a wall (segments are centre lines) + margin
            return MapContext(np.asarray(segments, dtype=float).reshape(-1, 4),
                              wall_clearance(self.radius_m, wall, margin))

        result: MapContext = self._cached(
            "map", (MAP_FACES, MAP_SEGMENTS, MAP_OBSTACLES, MAP_WALL), build
        )
        return result

    def manipulation(self) -> dict[str, Any] | None:
        """The arm's phase and the bring task's estimate of the object (world, metres)."""
        state = self.bb.get(ARM_STATE, None)
        seen = self.bb.get(SEEN, None)
        if state is None and seen is None:
            return None
        return {
            "arm_phase": None if state is None else state.get("phase"),
            "seen": None if seen is None else {"world": jsonable(seen.get("world")),
                                               "confidence": jsonable(seen.get("confidence"))},
        }

    def camera(self) -> dict[str, Any] | None:
        """A head-camera thumbnail: a 160 px wide JPEG as base64, renewed at most once per
        THUMBNAIL_PERIOD_S of sim time (its own section: base64 is no text to scrub)."""
        image = self.bb.get(CAMERA, None)
        if image is None:
            return None
        slot = math.floor(float(image.stamp) / THUMBNAIL_PERIOD_S)
        if self._thumb is None or self._thumb[0] != slot:
            import base64

            import cv2

            rgb = np.asarray(image.rgb)
            small = cv2.resize(rgb, (160, max(1, round(160 * rgb.shape[0] / rgb.shape[1]))))
            ok, jpeg = cv2.imencode(".jpg", small[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 70])
            text = base64.b64encode(jpeg.tobytes()).decode("ascii") if ok else None
            self._thumb = (slot, text)
        return {"stamp": round(float(image.stamp), 4), "jpeg_base64": self._thumb[1]}

    def truth_objects(self) -> list[dict[str, Any]] | None:
        objects = self.bb.get(TRUTH_OBJECTS, None) if self.evaluation else None
        if not objects:
            return None
        return [{"name": name, "x": round(float(np.asarray(o["pose"])[0, 3]), 4),
                 "y": round(float(np.asarray(o["pose"])[1, 3]), 4),
                 "in_hand": bool(o.get("touches_robot"))} for name, o in objects.items()]

    def _wall_lines(self, context: MapContext) -> np.ndarray:
        """The walls the page draws: the centre lines (the tables are drawn as tables), or a
        ROS map's faces."""
        if self.info.wall_thickness_m == 0.0:
            return context.segments
        segments = self.bb.get(MAP_SEGMENTS, None)
        segments = self.info.map_segments if segments is None else segments
        return np.asarray(segments, dtype=float).reshape(-1, 4)

    def map_json(self) -> dict[str, Any]:
        context = self.map_context()
        return {
            "tables": [dict(table) for table in self.info.tables],
            "segments": rounded(self._wall_lines(context), 4),
            "bounds": list(context.bounds),
            "wall_thickness_m": round(float(self.info.wall_thickness_m), 4),
            "goal_clearance_m": round(context.clearance_m, 4),
        }

    def freespace(self, which: str) -> tuple[int, dict[str, Any]] | None:
        """``(version, {nodes, edges})`` of FreeSpace node ``freespace_<which>``; None if absent."""
        name = f"freespace_{which}"
        if not self.bb.has(f"node/{name}"):
            return None
        nodes_key, edges_key = f"attr/{name}/nodes", f"attr/{name}/edges"
        if not self.bb.has(nodes_key):
            return None
        version = max(self.bb.key_version(nodes_key), self.bb.key_version(edges_key))

        def build() -> dict[str, Any]:
            nodes = np.asarray(self.bb.get(nodes_key), dtype=float)
            edges = np.asarray(self.bb.get(edges_key, np.zeros((0, 2))), dtype=np.int64)
            nodes = nodes.reshape(-1, nodes.shape[-1] if nodes.ndim else 2)
            edges = edges.reshape(-1, 2)
            return {
                "name": name,
                "frame": self.bb.get(f"node/{name}").parent,
                "version": version,
                "dimension": int(nodes.shape[1]),
                "node_count": len(nodes),
                "edge_count": len(edges),
                "nodes": rounded(nodes, 4),
                "edges": edges.tolist(),
            }

        result: dict[str, Any] = self._cached(name, (nodes_key, edges_key), build)
        return version, result

    # -- documents ----------------------------------------------------------------------

    def _sections(self, builders: dict[str, Callable[[], Any]]) -> dict[str, Any]:
        result: dict[str, Any] = {}
        errors: dict[str, str] = {}
        names = self.port.names
        for name, build in builders.items():
            try:
                value = build()
                result[name] = value if name in NUMERIC_SECTIONS else names.scrub(value)
            except Exception as exc:  # noqa: BLE001 - one odd key must not break the page
                result[name] = None
                errors[name] = names.text(f"{type(exc).__name__}: {exc}")
        if errors:
            result["errors"] = errors
        return result

    def _truth_sections(self) -> dict[str, Callable[[], Any]]:
        """What only an evaluated simulation may show: the truth and the judge's summary."""
        return {"truth": self.truth, "eval": lambda: jsonable(self.bb.get(EVAL, None)),
                "objects": self.truth_objects}

    def time_json(self) -> dict[str, Any]:
        """Sim time, the real-time factor, and how old the snapshot is (``age_s``, wall)."""
        assert self.pub is not None
        now = time.perf_counter()
        return {
            "sim_s": round(self.pub.sim_s, 4),
            "rtf": self.real_time_factor(),
            "wall_s": round(now - self._started_wall, 3),
            "age_s": round(max(0.0, now - self.pub.wall), 3),
            "version": self.pub.version,
            "paused": self.pub.paused,
            "final": self.pub.final,
        }

    def recent_events(self, n: int) -> list[dict[str, Any]]:
        assert self.pub is not None
        events = self.pub.events[-n:] if n > 0 else ()
        return [self.port.names.scrub(event_json(e)) for e in events]

    def status(self, published: Published) -> dict[str, Any]:
        """The document of ``GET /api/status``; rebuilt only when the publication changed."""
        self.use(published)
        key = (published.version, published.wall, self._clock[-1] if self._clock else None)
        if self._status_cache is not None and self._status_cache[0] == key:
            return self._status_cache[1]
        info = self.info
        status = {
            "scenario": {
                "name": info.name,
                "seed": info.seed,
                "duration_s": info.duration_s,
                "evaluation": self.evaluation,
            },
            "robot": {"radius_m": self.radius_m},
            "time": self.time_json(),
            **self._sections(
                {
                    "belief": self.belief,
                    "task": lambda: jsonable(self.bb.get(TASK, None)),
                    "outcomes": lambda: jsonable(self.bb.get(OUTCOMES, [])),
                    "goal": self.goal,
                    "path": lambda: self._array_key(PATH, 2),
                    "band": lambda: self._array_key(BAND, 2),
                    "tracks": self.tracks,
                    "controller": self.controller,
                    "navigation": self.navigation,
                    "actors": self.actors,
                    "events": lambda: self.recent_events(20),
                    "manipulation": self.manipulation,
                    "camera": self.camera,
                    **(self._truth_sections() if self.evaluation else {}),
                }
            ),
        }
        self._status_cache = (key, status)
        self.status_builds += 1
        return status

    def hello(self, published: Published, recent_events: int = 50) -> dict[str, Any]:
        """The first WebSocket message: the full status, the map and the recent events."""
        world: dict[str, Any] = {}
        if self.evaluation:
            world["people_radius_m"] = list(self.info.people_radius_m)
        status = self.status(published)
        return {
            "type": "hello",
            "status": status,
            "map": self.map_json(),
            "world": world,
            "events": self.recent_events(recent_events),
        }

    def frame(self, published: Published, events: list[Event], with_actors: bool) -> dict[str, Any]:
        """One WebSocket push: what moves (pose, scan, band, particles) and the new events."""
        self.use(published)
        frame: dict[str, Any] = {"type": "frame", "time": self.time_json()}
        frame.update(
            self._sections(
                {
                    "belief": self.belief,
                    "scan": lambda: (self.scan() or {}).get("points"),
                    "band": lambda: self._array_key(BAND, 2),
                    "path": lambda: self._array_key(PATH, 2),
                    "tracks": self.tracks,
                    "particles": lambda: self._array_key(PARTICLES, 3, 3),
                    "goal": self.goal,
                    "controller": self.controller,
                    "navigation": self.navigation,
                    "task": lambda: jsonable(self.bb.get(TASK, None)),
                    "manipulation": self.manipulation,
                    "camera": self.camera,
                    **(self._truth_sections() if self.evaluation else {}),
                    **({"actors": self.actors} if with_actors else {}),
                }
            )
        )
        frame["events"] = [self.port.names.scrub(event_json(e)) for e in events[-MAX_FRAME_EVENTS:]]
        if len(events) > MAX_FRAME_EVENTS:
            frame["events_skipped"] = len(events) - MAX_FRAME_EVENTS
        return frame
