"""The web server's capability: a read-only view of the run and a bounded control queue.

The HTTP/WebSocket server runs in its own thread with its own event loop (``web.server``),
so that nothing a client does, with or without the token, takes time from the actors'
loop. That thread never touches the live blackboard or the runtime. It gets a
:class:`WebPort`, which is all it can do to the run:

- **Read what was published.** After every instant of the runtime the bridge
  (:class:`Bridge`, an ``after_instant`` hook of ``actors.runtime.Runtime``, on the agent's
  loop) publishes a :class:`Published`, at most every 20 ms of wall time: an O(1)
  copy-on-write ``Snapshot`` of the store (its entries are immutable and the store copies
  its dict before the next write, so the snapshot never changes under the reader), the sim
  time, the recent events as a tuple and the access map. The handover is one attribute
  assignment (atomic in CPython); readers see a whole snapshot or the previous one.
- **Ask for control.** ``submit(kind, data)`` puts a request on a bounded
  ``queue.Queue``; the bridge drains it after each instant and posts the event from the client
  ``web`` on the agent's loop, then resolves the request's future with the event. A full
  queue, or a run that is over, refuses at once (:class:`ControlRefused`).
- **Know the run** through :class:`RunInfo`: the few scenario facts the page shows, and
  the folders that file names are given relative to. Not the scenario: the world section
  (boxes, people, faults) stays out of reach, apart from the people's radii when the run
  is an evaluated simulation.

No asyncio and no aiohttp here: the bridge runs between the runtime's instants, the port is
shared by two threads. The bridge holds the raw store (ground truth is shown only for an
evaluated simulation, and the raw store does not count as a reader of ``truth/``) and a
``web`` client that reads nothing and only posts; no actor gets either.
"""

from __future__ import annotations

import concurrent.futures
import os
import queue
import re
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from blackboard import ROOT, Blackboard, Client, Event, EventQueue, Snapshot
from blackboard.innermodel import jsonable

EVENT_HISTORY = 500  # events a Published carries (the newest)
CONTROL_QUEUE = 64  # control requests waiting for the bridge, at most
DRAIN_PER_STEP = 16  # requests the bridge posts per step, at most
PUBLISH_MIN_WALL_S = 0.02  # the bridge publishes at most this often (wall time)
ACCESS_PERIOD_S = 1.0  # the access map changes rarely: re-read it this often (wall time)


class ControlRefused(Exception):
    """The run cannot take a control request now (queue full, or the run is over)."""

    def __init__(self, reason: str, *, over: bool = False) -> None:
        super().__init__(reason)
        self.reason, self.over = reason, over


def check_token(token: str | None) -> str | None:
    """``token`` stripped, or ValueError (one line) if it is blank or could never match.

    A bearer token travels in a header: leading or trailing blanks are stripped (a shell
    quoting slip), and a token that is empty after that, or holds blanks or control
    characters inside, is refused rather than accepted and never matched.
    """
    if token is None:
        return None
    stripped = token.strip()
    if not stripped:
        raise ValueError("the control token (--token or ROBOCOG_TOKEN) is blank")
    bad = [c for c in stripped if not 0x21 <= ord(c) <= 0x7E]
    if bad:
        raise ValueError(
            f"the control token (--token or ROBOCOG_TOKEN) contains {bad[0]!r}: use printable "
            "ASCII without blanks"
        )
    return stripped


# -- what the server reads ------------------------------------------------------------------


@dataclass(frozen=True)
class RunInfo:
    """The scenario facts the page shows, and where files are named from.

    robot_radius_m: metres. map_segments: (M, 4) metres, world frame (the scenario's map,
    until the InnerModel's map node says otherwise). tables: the map's tables (knowledge),
    metres, radians, world. people_radius_m: metres, only for an
    evaluated simulation (``evaluation``), else empty. data_dir: the folder of roadmaps and
    grids; files under it are named relative to it. asset_dirs: other folders whose files
    are named relative to them (the scenario's folder).
    """

    name: str
    seed: int
    duration_s: float
    evaluation: bool
    robot_radius_m: float
    map_segments: np.ndarray
    wall_thickness_m: float
    planner_margin_m: float = 0.0
    people_radius_m: tuple[float, ...] = ()
    tables: tuple[dict[str, Any], ...] = ()  # the map's tables: name, center, size, yaw, height
    data_dir: Path | None = None
    asset_dirs: tuple[Path, ...] = ()


@dataclass(frozen=True)
class Published:
    """The run as the bridge last saw it. snapshot: the store at ``version``; sim_s: sim
    time, seconds; wall: ``time.perf_counter()`` at publication; events: the newest events,
    oldest first; access: the declared readers and writers; final: the run is over."""

    snapshot: Snapshot
    version: int
    sim_s: float
    wall: float
    events: tuple[Event, ...]
    access: Mapping[str, Any]
    paused: bool = False
    final: bool = False


@dataclass
class _Request:
    kind: str
    data: dict[str, Any]
    future: concurrent.futures.Future[Event] = field(default_factory=concurrent.futures.Future)


class WebPort:
    """The capability handed to the web server (see the module docstring).

    ``publish``/``drain`` are the agent's side (one thread: the runtime's), ``latest``/
    ``submit`` the server's. ``sync``: a bridge to call on every read and submit instead,
    for a server that shares the agent's loop (tests, tools); never in a run.
    """

    def __init__(self, info: RunInfo, *, queue_size: int = CONTROL_QUEUE) -> None:
        self.info = info
        self.names = PathNamer(info.data_dir, info.asset_dirs)
        self._published: Published | None = None
        self._queue: queue.Queue[_Request] = queue.Queue(maxsize=queue_size)
        self._closed = threading.Event()
        self.sync: Bridge | None = None

    # -- the server's side --------------------------------------------------------------

    def latest(self) -> Published:
        """The newest publication; LookupError before the first one."""
        if self.sync is not None:
            self.sync.publish(force=True)
        published = self._published
        if published is None:
            raise LookupError("the run has not published a snapshot yet")
        return published

    @property
    def ready(self) -> bool:
        return self._published is not None or self.sync is not None

    def submit(self, kind: str, data: Mapping[str, Any]) -> concurrent.futures.Future[Event]:
        """Queue ``kind`` with ``data`` for the bridge; its future resolves with the posted
        event. Raises ControlRefused when the queue is full or the run is over. Cancel the
        future to withdraw a request the bridge has not taken yet."""
        if self._closed.is_set():
            raise ControlRefused("the run is over: nothing takes control requests", over=True)
        request = _Request(kind, dict(data))
        try:
            self._queue.put_nowait(request)
        except queue.Full:
            raise ControlRefused(
                f"{self._queue.maxsize} control requests are already waiting; slow down"
            ) from None
        if self.sync is not None:
            self.sync.drain()
        return request.future

    # -- the agent's side ---------------------------------------------------------------

    def publish(self, published: Published) -> None:
        self._published = published

    def take(self, limit: int) -> list[_Request]:
        """Up to ``limit`` waiting requests, oldest first (never blocks)."""
        taken: list[_Request] = []
        while len(taken) < limit:
            try:
                taken.append(self._queue.get_nowait())
            except queue.Empty:
                break
        return taken

    def close(self) -> None:
        """The run is over: refuse new requests and fail the waiting ones."""
        self._closed.set()
        for request in self.take(self._queue.maxsize + 1):
            if request.future.set_running_or_notify_cancel():
                request.future.set_exception(
                    ControlRefused("the run ended before the request was taken", over=True)
                )

    @property
    def closed(self) -> bool:
        return self._closed.is_set()


class Bridge:
    """The agent's end of a WebPort: publishes snapshots and posts queued control requests.

    bb: the raw store (ground truth is shown only when ``RunInfo.evaluation``; the raw
    store does not count as a reader). client: the ``web`` client the events come from.
    Call ``step()`` on the agent's loop (the runtime does, after every instant).
    """

    def __init__(self, port: WebPort, bb: Blackboard, client: Client) -> None:
        self.port, self.bb, self.client = port, bb, client
        self._events: deque[Event] = deque(bb.recent_events(EVENT_HISTORY), maxlen=EVENT_HISTORY)
        self._queue: EventQueue = bb.queue(None, maxlen=EVENT_HISTORY)
        self._events_tuple: tuple[Event, ...] = tuple(self._events)
        self._access: Mapping[str, Any] = {}
        self._access_wall = -1e9
        self._last_wall = -1e9
        self._last_version = -1
        self.posted = 0

    def step(self, *, paused: bool = False) -> None:
        drained = self.drain()
        self.publish(force=drained > 0, paused=paused)

    def drain(self) -> int:
        """Post the waiting control requests (at most DRAIN_PER_STEP); returns how many."""
        requests = self.port.take(DRAIN_PER_STEP)
        for request in requests:
            if not request.future.set_running_or_notify_cancel():
                continue  # withdrawn by the server (its client gave up)
            try:
                event = self.client.post(request.kind, request.data)
            except Exception as exc:  # noqa: BLE001 - a bad request must not stop the bridge
                request.future.set_exception(exc)
            else:
                self.posted += 1
                request.future.set_result(event)
        return len(requests)

    def publish(self, *, force: bool = False, paused: bool = False, final: bool = False) -> None:
        """Publish a snapshot, at most every PUBLISH_MIN_WALL_S unless ``force``."""
        wall = time.perf_counter()
        new_events = self._queue.drain()
        if new_events:
            self._events.extend(new_events)
            self._events_tuple = tuple(self._events)
        if not (force or final) and wall - self._last_wall < PUBLISH_MIN_WALL_S:
            return
        if wall - self._access_wall >= ACCESS_PERIOD_S or final:
            self._access, self._access_wall = self.bb.access_map(), wall
        snapshot = self.bb.snapshot()
        self.port.publish(Published(
            snapshot=snapshot, version=snapshot.version, sim_s=snapshot.stamp, wall=wall,
            events=self._events_tuple, access=self._access, paused=paused, final=final,
        ))
        self._last_wall = wall

    def close(self) -> None:
        self.publish(final=True)
        self._queue.close()
        self.port.close()


# -- reading a snapshot ---------------------------------------------------------------------


def snapshot_transform(snapshot: Snapshot, target: str, source: str) -> np.ndarray:
    """``target_T_source`` (4x4) from the ``tf/`` and ``node/`` entries of ``snapshot`` alone.

    The store's frame tree is live and shared with the agent's thread; this walks the
    snapshot's immutable entries instead. KeyError for a node the snapshot does not have.
    """

    def world_T(name: str) -> np.ndarray:
        transform = np.eye(4)
        for _ in range(256):  # a deeper tree is a cycle
            if name == ROOT:
                return transform
            transform = np.asarray(snapshot.get(f"tf/{name}"), dtype=float) @ transform
            name = snapshot.get(f"node/{name}").parent or ROOT
        raise KeyError(f"frame chain of {name!r} does not reach {ROOT!r}")

    world_T_source = world_T(source)
    if target == ROOT:
        return world_T_source
    world_T_target = world_T(target)
    rotation, translation = world_T_target[:3, :3], world_T_target[:3, 3]
    target_T_world = np.eye(4)
    target_T_world[:3, :3] = rotation.T
    target_T_world[:3, 3] = -rotation.T @ translation
    return target_T_world @ world_T_source


def innermodel_dict(published: Published) -> dict[str, Any]:
    """The InnerModel of ``published`` as plain JSON types (``GET /api/innermodel``):
    ``{"root", "version", "stamp", "nodes": {name: {type, parent, children, transform,
    attributes, version, stamp}}}``, parents before children."""
    snapshot = published.snapshot
    names = [key[len("node/"):] for key in snapshot.keys("node/")]
    children: dict[str, list[str]] = {name: [] for name in names}
    attributes: dict[str, dict[str, Any]] = {name: {} for name in names}
    for key in snapshot.keys("attr/"):
        node, _, attribute = key[len("attr/"):].partition("/")
        if node in attributes:
            attributes[node][attribute] = snapshot.entry(key)
    nodes: dict[str, Any] = {}
    for name in names:
        info = snapshot.entry(f"node/{name}")
        if info.value.parent in children:
            children[info.value.parent].append(name)
    for name in names:
        info, tf = snapshot.entry(f"node/{name}"), snapshot.entry(f"tf/{name}")
        every = [info, tf, *attributes[name].values()]
        nodes[name] = {
            "type": jsonable(info.value.type),
            "parent": info.value.parent,
            "children": children[name],
            "transform": np.asarray(tf.value).tolist(),
            "attributes": jsonable({a: e.value for a, e in attributes[name].items()}),
            "version": max(e.version for e in every),
            "stamp": max(e.stamp for e in every),
        }
    return {"root": ROOT, "version": published.version, "stamp": published.sim_s, "nodes": nodes}


# -- file names -----------------------------------------------------------------------------

_ABSOLUTE = re.compile(r"(?<![\w.:~-])(?:/[^\s/'\"(),;]+)+/([^\s/'\"(),;]+)")


class PathNamer:
    """Turns absolute file names in text into names relative to the data directory (or an
    asset folder); any other absolute name becomes its last part. What a reader of the
    endpoint sees of the machine's file system is nothing above those folders."""

    def __init__(self, data_dir: Path | None, asset_dirs: Iterable[Path] = ()) -> None:
        prefixes = []
        for folder in (data_dir, *asset_dirs):
            if folder is not None:
                text = str(Path(folder).expanduser().resolve())
                prefixes.extend({text, os.path.abspath(str(folder))})
        self._prefixes = sorted({p.rstrip("/") + "/" for p in prefixes if p not in ("", "/")},
                                key=len, reverse=True)

    def text(self, value: str) -> str:
        if "/" not in value:
            return value
        for prefix in self._prefixes:
            if prefix in value:
                value = value.replace(prefix, "")
        return _ABSOLUTE.sub(lambda match: match.group(1), value)

    def scrub(self, value: Any) -> Any:
        """``value`` (plain JSON types) with every string passed through ``text``."""
        if isinstance(value, str):
            return self.text(value)
        if isinstance(value, dict):
            return {key: self.scrub(item) for key, item in value.items()}
        if isinstance(value, list):
            if value and isinstance(value[0], (int, float)) and not isinstance(value[0], bool):
                return value  # numbers (a point, a row): nothing to name
            return [self.scrub(item) for item in value]
        return value
