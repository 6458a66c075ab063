"""The blackboard: one versioned key/value store shared by every actor, holding the InnerModel.

Shaped after Home Assistant's ``StateMachine`` (immutable entries, one version counter, an
event bus beside the store) and py_trees' blackboard clients (declared access, an activity
stream). The choices that matter for the hot loop:

- **Entries are immutable.** A write makes a new ``Entry``; array values are copied and
  made read-only on the way in, so nobody can change state behind the store's back.
- **One global version.** Every committed write bumps it once (``update()`` bumps it once
  for all its keys) and each key remembers the version of its last change, so "did X change
  since I last looked" is one integer comparison. A write of a value equal to the current
  one (``==``; for arrays: same shape, dtype and bytes) is *reported, not changed* (Home
  Assistant's semantics): the entry's ``stamp`` and ``writer`` are refreshed, its version
  is not, and nothing wakes. ``stamp`` therefore says how fresh a reading is (a sensor repeating itself
  is still alive), ``version`` whether anything changed.
- **Snapshots are copy-on-write.** ``snapshot()`` hands out the live dict and marks it
  shared; the next write copies it (one shallow dict copy) before changing anything. So a
  snapshot costs O(1), a write O(1), and only the first write after a snapshot O(keys).
- **Waiting costs nothing when nobody waits.** ``changed()`` parks a future; a commit
  looks at the waiters only if there are any, with one dict lookup per watched pattern
  (per-prefix versions are kept for ``"prefix/*"`` patterns).

Not thread-safe, by design: the runtime drives everything from one asyncio loop. Sim time
(``now``) is set by the runtime through ``set_time()``; the store never reads a clock.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from blackboard.access import AccessError, AccessRegistry, as_patterns, covers, matches, prefix_of
from blackboard.events import Callback, Event, EventBus, EventQueue
from blackboard.innermodel import (
    IDENTITY,
    ROOT,
    FrameTree,
    NodeInfo,
    NodeType,
    NodeView,
    UnknownNodeError,
    as_transform,
    attr_prefix,
    freeze,
    jsonable,
    map_points,
    node_key,
    node_type,
    tf_key,
)

STORE = "blackboard"  # writer name of what the store writes itself (the root node)
_MISSING: Any = object()
_ROOT_TF = tf_key(ROOT)


@dataclasses.dataclass(frozen=True, slots=True, eq=False)
class Entry:
    """A key's value, the version of its last change, the sim time and writer of its last write."""

    value: Any
    version: int
    stamp: float
    writer: str


def same_value(old: Any, new: Any) -> bool:
    """Whether writing ``new`` over ``old`` changes nothing (a different type always does)."""
    if old is new:
        return True
    if type(old) is not type(new):
        return False
    if isinstance(old, np.ndarray):
        # Bytes, not np.array_equal: 10x faster on small arrays, and a scan repeating the same
        # NaNs is unchanged; the price is that -0.0 over 0.0 counts as a change.
        return bool(
            old.shape == new.shape and old.dtype == new.dtype and old.tobytes() == new.tobytes()
        )
    try:
        return bool(old == new)
    except Exception:  # noqa: BLE001 -- e.g. a dataclass holding arrays: call it a change
        return False


class _View:
    """Reads over a dict of entries: shared by the live store and its snapshots."""

    __slots__ = ()
    _entries: Mapping[str, Entry]
    _tree: FrameTree

    def _note_read(self, key: str) -> None:
        """Hook for client-bound snapshots, which check and record reads."""

    def _note_pattern(self, pattern: str) -> None:
        """Hook for client-bound snapshots: a read of every key matching ``pattern``."""

    def _note_route(self, target: str, source: str) -> None:
        """Hook for client-bound snapshots: a transform reads both nodes and the edges between."""

    def get(self, key: str, default: Any = _MISSING) -> Any:
        """The key's value; ``default`` if absent, or KeyError if no default is given."""
        self._note_read(key)
        entry = self._entries.get(key)
        if entry is not None:
            return entry.value
        if default is _MISSING:
            raise KeyError(key)
        return default

    def entry(self, key: str) -> Entry:
        self._note_read(key)
        return self._entries[key]

    def has(self, key: str) -> bool:
        self._note_read(key)
        return key in self._entries

    def keys(self, prefix: str = "") -> list[str]:
        self._note_pattern(prefix + "*")
        return [key for key in self._entries if key.startswith(prefix)]

    def key_version(self, key: str) -> int:
        """Version of the key's last change; 0 if never written."""
        self._note_read(key)
        entry = self._entries.get(key)
        return 0 if entry is None else entry.version

    def transform(
        self, target: str, source: str, points: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """``target_T_source`` (4x4, read-only), or ``points`` mapped from source to target.

        ``points``: (N, 3) or (3,) metres in the source frame; returns the same shape in the
        target frame. Raises UnknownNodeError for a node unknown (at this version).
        """
        for name in (target, source):
            if node_key(name) not in self._entries:
                raise UnknownNodeError(name)
        self._note_route(target, source)
        target_T_source = self._tree.transform(self._entries, target, source)
        return target_T_source if points is None else map_points(target_T_source, points)


class Snapshot(_View):
    """The store as it was at ``version`` (sim time ``stamp``); later writes never show here.

    A snapshot taken through a ``Client`` applies that client's read restrictions.
    """

    __slots__ = ("_client", "_entries", "_tree", "stamp", "version")

    def __init__(
        self,
        entries: Mapping[str, Entry],
        version: int,
        stamp: float,
        tree: FrameTree,
        client: Client | None = None,
    ) -> None:
        self.version, self.stamp = version, stamp
        self._entries, self._tree, self._client = entries, tree, client

    def _note_read(self, key: str) -> None:
        if self._client is not None:
            self._client._note_read(key)

    def _note_pattern(self, pattern: str) -> None:
        if self._client is not None:
            self._client._note_pattern(pattern)

    def _note_route(self, target: str, source: str) -> None:
        if self._client is not None:
            self._client._note_route(target, source)

    def node(self, name: str) -> NodeView:
        """The node as it was at this snapshot's version (checked like ``Client.node``)."""
        if self._client is not None:
            self._client._note_node(name)
        prefix = attr_prefix(name)
        attributes = {k[len(prefix) :]: e for k, e in self._entries.items() if k.startswith(prefix)}
        info = self._entries.get(node_key(name))
        if info is None:
            raise UnknownNodeError(name)
        tf_entry = self._entries[tf_key(name)]
        every = [info, tf_entry, *attributes.values()]
        return NodeView(
            name=name,
            type=info.value.type,
            parent=info.value.parent,
            children=self._tree.children(name),
            parent_T_node=tf_entry.value,
            attributes=MappingProxyType({a: e.value for a, e in attributes.items()}),
            version=max(e.version for e in every),
            stamp=max(e.stamp for e in every),
        )


@dataclasses.dataclass(eq=False, slots=True)
class _Waiter:
    keys: tuple[str, ...]
    prefixes: tuple[str, ...]
    since: int
    future: asyncio.Future[int] | None = None


class Blackboard(_View):
    """The raw store. Actors hold a ``Client`` (see ``client()``); the runtime, the
    evaluator and the web page use this object directly, unrestricted."""

    def __init__(
        self,
        *,
        restricted_prefixes: Iterable[str] = ("truth/",),
        activity_len: int = 1000,
        event_history: int = 500,
    ) -> None:
        self._entries: dict[str, Entry] = {}
        self._shared = False  # a snapshot holds self._entries: copy before the next write
        self._version = 0
        self._now = 0.0
        self._restricted = tuple(restricted_prefixes)
        self._access = AccessRegistry()
        self._access.declare_writes(STORE, ["node/*"])
        self._reads: dict[str, set[str]] = {}
        self._activity: deque[tuple[float, str, str, str]] = deque(maxlen=activity_len)
        self._events = EventBus(event_history)
        self._key_prefixes: dict[str, tuple[str, ...]] = {}
        self._prefix_versions: dict[str, int] = {}
        self._waiters: dict[_Waiter, None] = {}
        self._tree = FrameTree()
        root = NodeInfo(ROOT, NodeType.TRANSFORM, None)
        self._commit(STORE, {node_key(ROOT): root, tf_key(ROOT): IDENTITY})

    # -- time, versions, access -------------------------------------------------------

    @property
    def now(self) -> float:
        """Sim time, seconds."""
        return self._now

    def set_time(self, t: float) -> None:
        self._now = float(t)

    @property
    def version(self) -> int:
        return self._version

    def client(
        self,
        name: str,
        *,
        writes: str | Iterable[str] = (),
        reads: str | Iterable[str] | None = None,
    ) -> Client:
        """A handle for actor ``name`` that may write ``writes`` and read ``reads``.

        ``reads`` as patterns: exactly those keys (plus its own writes) may be read, anything
        else raises AccessError; ``None``: every unrestricted key (tools and unit tests).
        Restricted keys (``truth/...``) are readable only when declared either way.
        Raises OwnershipError if a write pattern overlaps one declared by another name.
        Declaring again under the same name (an actor restarted) is allowed.
        """
        if not name or name == STORE:
            raise ValueError(f"bad client name {name!r}")
        self._access.declare_writes(name, writes)
        if reads is None:
            return Client(self, name, None)
        patterns = as_patterns(reads)
        self._access.declare_reads(name, patterns)
        return Client(self, name, patterns)

    def access_map(self) -> dict[str, dict[str, list[str]]]:
        """``{"writers": {pattern: [owner]}, "readers": {pattern: [clients]}}`` as declared."""
        return self._access.as_map()

    def activity(self) -> list[tuple[float, str, str, str]]:
        """Recent ``(stamp, client, "read" | "write", key)``: every write, restricted reads."""
        return list(self._activity)

    def readers_of(self, key_prefix: str) -> set[str]:
        """Clients that ever read a key starting with ``key_prefix`` (``"truth/"``)."""
        prefix = key_prefix.removesuffix("*")
        return {
            name for name, keys in self._reads.items() if any(k.startswith(prefix) for k in keys)
        }

    # -- reading ----------------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        """The store at the current version; O(1) (see the module docstring)."""
        return self._snapshot(None)

    def _snapshot(self, client: Client | None) -> Snapshot:
        self._shared = True
        return Snapshot(self._entries, self._version, self._now, self._tree, client)

    async def changed(
        self, keys: str | Iterable[str], since: int, timeout: float | None = None
    ) -> int:
        """Wait until one of ``keys`` (exact or ``"prefix/*"``) changed after version ``since``.

        Returns the global version at that moment (pass it as the next ``since``), at once
        if a key already changed. ``timeout`` is in event-loop seconds (not sim time);
        on expiry raises TimeoutError.
        """
        patterns = as_patterns(keys)
        prefixes = tuple(p for p in map(prefix_of, patterns) if p is not None)
        exact = tuple(p for p in patterns if prefix_of(p) is None)
        waiter = _Waiter(exact, prefixes, since)
        if self._satisfied(waiter):
            return self._version
        waiter.future = asyncio.get_running_loop().create_future()
        self._waiters[waiter] = None
        try:
            async with asyncio.timeout(timeout):
                return await waiter.future
        finally:
            self._waiters.pop(waiter, None)

    def _satisfied(self, waiter: _Waiter) -> bool:
        since, entries = waiter.since, self._entries
        for key in waiter.keys:
            entry = entries.get(key)
            if entry is not None and entry.version > since:
                return True
        for prefix in waiter.prefixes:
            if (self._prefix_versions.get(prefix, 0) if prefix else self._version) > since:
                return True
        return False

    # -- events -----------------------------------------------------------------------

    def subscribe(
        self, types: str | Iterable[str] | None, callback: Callback
    ) -> Callable[[], None]:
        """Call ``callback(event)`` on each event of ``types`` (None: all); returns unsubscribe."""
        return self._events.subscribe(types, callback)

    def queue(self, types: str | Iterable[str] | None, *, maxlen: int = 1000) -> EventQueue:
        return EventQueue(self._events, types, maxlen)

    def recent_events(self, n: int = 100) -> list[Event]:
        return self._events.recent(n)

    def _post(
        self, source: str, type: str, data: Mapping[str, Any] | None, parent: Event | None
    ) -> Event:
        return self._events.post(
            type, data, source=source, stamp=self._now, version=self._version, parent=parent
        )

    # -- InnerModel -------------------------------------------------------------------

    def add_node(
        self,
        name: str,
        type: NodeType | str,
        parent: str | None,
        parent_T_node: ArrayLike | None = None,
        attributes: Mapping[str, Any] | None = None,
        *,
        writer: str,
    ) -> None:
        """Add node ``name`` under ``parent`` (None: the root, ``"world"``), one version bump.

        ``writer`` becomes the owner of ``tf/<name>`` and ``attr/<name>/*``. Raises
        ValueError for a bad or duplicate name, UnknownNodeError for an unknown parent,
        OwnershipError if another client already owns those keys.
        """
        parent = ROOT if parent is None else parent
        if not name or "/" in name or "*" in name:
            raise ValueError(f"bad node name {name!r}: non-empty, without '/' or '*'")
        if name in self._tree:
            raise ValueError(f"node {name!r} already exists")
        if parent not in self._tree:
            raise UnknownNodeError(parent)
        values: dict[str, Any] = {
            node_key(name): NodeInfo(name, node_type(type), parent),
            tf_key(name): as_transform(parent_T_node),
        }
        for attribute, value in (attributes or {}).items():
            values[attr_prefix(name) + attribute] = _prepare_value(value)
        self._access.declare_writes(writer, [tf_key(name), attr_prefix(name) + "*"])
        self._tree.add(name, parent)
        self._commit(writer, values)

    def node(self, name: str) -> NodeView:
        prefix = attr_prefix(name)
        attributes = {k[len(prefix) :]: e for k, e in self._entries.items() if k.startswith(prefix)}
        return self._view(name, attributes)

    def _view(self, name: str, attributes: Mapping[str, Entry]) -> NodeView:
        info_entry = self._node_entry(name)
        tf_entry = self._entries[tf_key(name)]
        every = [info_entry, tf_entry, *attributes.values()]
        return NodeView(
            name=name,
            type=info_entry.value.type,
            parent=info_entry.value.parent,
            children=self._tree.children(name),
            parent_T_node=tf_entry.value,
            attributes=MappingProxyType({a: e.value for a, e in attributes.items()}),
            version=max(e.version for e in every),
            stamp=max(e.stamp for e in every),
        )

    def nodes(self) -> list[str]:
        """Node names, parents before children."""
        return [k[len("node/") :] for k in self._entries if k.startswith("node/")]

    def to_dict(self) -> dict[str, Any]:
        """The InnerModel as plain JSON types (for ``GET /api/innermodel``)."""
        attributes: dict[str, dict[str, Entry]] = {}
        for key, entry in self._entries.items():
            if key.startswith("attr/"):
                node, _, attribute = key[len("attr/") :].partition("/")
                attributes.setdefault(node, {})[attribute] = entry
        nodes = {
            name: _node_dict(self._view(name, attributes.get(name, {}))) for name in self.nodes()
        }
        return {"root": ROOT, "version": self._version, "stamp": self._now, "nodes": nodes}

    def _node_entry(self, name: str) -> Entry:
        entry = self._entries.get(node_key(name))
        if entry is None:
            raise UnknownNodeError(name)
        return entry

    # -- writing ----------------------------------------------------------------------

    def _write(self, client: Client, values: Mapping[str, Any]) -> int:
        prepared = {}
        for key, value in values.items():
            if key not in client._writable:
                self._access.check_write(client.name, key)
                client._writable.add(key)
            prepared[key] = _prepare(key, value)
        return self._commit(client.name, prepared)

    def _commit(self, writer: str, values: Mapping[str, Any]) -> int:
        """Store prepared ``values`` as one version; equal values only refresh the stamp."""
        if self._shared:
            self._entries = dict(self._entries)
            self._shared = False
        entries, now, version = self._entries, self._now, self._version + 1
        changed = []
        for key, value in values.items():
            old = entries.get(key)
            if old is not None and same_value(old.value, value):
                entries[key] = Entry(old.value, old.version, now, writer)
            else:
                entries[key] = Entry(value, version, now, writer)
                changed.append(key)
            self._activity.append((now, writer, "write", key))
        if changed:
            self._version = version
            self._bump_prefixes(changed, version)
            if self._waiters:
                self._wake()
        return self._version

    def _bump_prefixes(self, keys: list[str], version: int) -> None:
        versions = self._prefix_versions
        for key in keys:
            prefixes = self._key_prefixes.get(key)
            if prefixes is None:
                prefixes = self._key_prefixes[key] = _prefixes(key)
            for prefix in prefixes:
                versions[prefix] = version

    def _wake(self) -> None:
        for waiter in [w for w in self._waiters if self._satisfied(w)]:
            del self._waiters[waiter]
            if waiter.future is not None and not waiter.future.done():
                waiter.future.set_result(self._version)

    def _restricted_read(self, client: Client, key: str) -> None:
        if key not in client._readable:
            if not self._access.may_read(client.name, key):
                raise AccessError(
                    f"{client.name!r} read restricted key {key!r} without declaring it "
                    f"(declare it with bb.client({client.name!r}, reads=[...]))"
                )
            client._readable.add(key)
        self._activity.append((self._now, client.name, "read", key))


def _node_dict(view: NodeView) -> dict[str, Any]:
    return {
        "type": jsonable(view.type),
        "parent": view.parent,
        "children": list(view.children),
        "transform": view.parent_T_node.tolist(),
        "attributes": jsonable(view.attributes),
        "version": view.version,
        "stamp": view.stamp,
    }


def _prefixes(key: str) -> tuple[str, ...]:
    """``"a/b/c"`` -> ``("a/", "a/b/")``."""
    parts = key.split("/")[:-1]
    return tuple("/".join(parts[: i + 1]) + "/" for i in range(len(parts)))


def _prepare_value(value: Any) -> Any:
    return freeze(value) if isinstance(value, np.ndarray) else value


def _prepare(key: str, value: Any) -> Any:
    if key.startswith("tf/"):
        if key == _ROOT_TF:
            raise ValueError(f"{ROOT!r} is the root: its transform is the identity")
        return as_transform(value)
    return _prepare_value(value)


class Client:
    """What an actor holds: the blackboard seen through its declared access.

    Writes are checked against the client's write declarations (OwnershipError). Reads are
    checked on every path (``get``, ``entry``, ``has``, ``key_version``, ``transform``,
    ``node``, ``changed``, and the same on a ``snapshot()``): restricted keys (``truth/...``)
    need a read declaration in the registry; a client made with ``reads`` given as patterns
    (the runtime builds every actor's client that way) may read only those patterns and the
    keys it writes itself, and anything else raises AccessError. ``reads=None`` (tools and
    unit tests) may read every unrestricted key. Every read is remembered for
    ``readers_of``; reads of restricted keys also go into the activity stream.
    """

    __slots__ = (
        "_board",
        "_patterns",
        "_read_keys",
        "_readable",
        "_restricted",
        "_writable",
        "name",
    )

    def __init__(
        self, board: Blackboard, name: str, reads: tuple[str, ...] | None = None
    ) -> None:
        self.name = name
        self._board = board
        self._writable: set[str] = set()  # keys already checked: permissions only grow
        self._readable: set[str] = set()
        self._patterns = reads  # None: every unrestricted key
        self._read_keys = board._reads.setdefault(name, set())
        self._restricted = board._restricted

    def __repr__(self) -> str:
        return f"Client({self.name!r})"

    @property
    def now(self) -> float:
        return self._board.now

    @property
    def version(self) -> int:
        return self._board.version

    @property
    def declared_reads(self) -> tuple[str, ...] | None:
        return self._patterns

    # -- reading ----------------------------------------------------------------------

    def _note_read(self, key: str) -> None:
        if key not in self._readable:
            if key.startswith(self._restricted):
                self._board._restricted_read(self, key)
            elif self._patterns is not None and not self._may_read(key):
                raise AccessError(
                    f"{self.name!r} read {key!r}, which it does not declare "
                    f"(reads = {list(self._patterns)})"
                )
            self._readable.add(key)
        elif key.startswith(self._restricted):
            self._board._activity.append((self._board.now, self.name, "read", key))
        self._read_keys.add(key)

    def _may_read(self, key: str) -> bool:
        assert self._patterns is not None
        return any(matches(p, key) for p in self._patterns) or (
            self._board._access.owner_of(key) == self.name
        )

    def _note_pattern(self, pattern: str) -> None:
        """A read of every key matching ``pattern``: it must be covered by one declaration."""
        prefix = prefix_of(pattern)
        if prefix is None:
            self._note_read(pattern)
            return
        if pattern not in self._readable:
            restricted = any(r.startswith(prefix) or prefix.startswith(r) for r in self._restricted)
            if restricted and not self._board._access.may_read_pattern(self.name, pattern):
                raise AccessError(f"{self.name!r} read restricted keys {pattern!r} without declaring them")
            if self._patterns is not None and not (
                any(covers(p, pattern) for p in self._patterns)
                or self._board._access.owns_pattern(self.name, pattern)
            ):
                raise AccessError(
                    f"{self.name!r} read {pattern!r}, which it does not declare "
                    f"(reads = {list(self._patterns)})"
                )
            self._readable.add(pattern)
        self._read_keys.add(pattern)

    def _note_route(self, target: str, source: str) -> None:
        self._note_read(node_key(target))
        self._note_read(node_key(source))
        for key in self._board._tree._route(target, source).keys:
            self._note_read(key)

    def _note_node(self, name: str) -> None:
        self._note_read(node_key(name))
        self._note_read(tf_key(name))
        self._note_pattern(attr_prefix(name) + "*")

    def get(self, key: str, default: Any = _MISSING) -> Any:
        self._note_read(key)
        return self._board.get(key, default)

    def entry(self, key: str) -> Entry:
        self._note_read(key)
        return self._board.entry(key)

    def has(self, key: str) -> bool:
        self._note_read(key)
        return self._board.has(key)

    def key_version(self, key: str) -> int:
        self._note_read(key)
        return self._board.key_version(key)

    def snapshot(self) -> Snapshot:
        """A snapshot whose reads are checked and recorded as this client's."""
        return self._board._snapshot(self)

    def transform(
        self, target: str, source: str, points: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """As ``Blackboard.transform``; reads both nodes and every edge between them."""
        for name in (target, source):
            if name not in self._board._tree:
                raise UnknownNodeError(name)
        self._note_route(target, source)
        return self._board.transform(target, source, points)

    def node(self, name: str) -> NodeView:
        """As ``Blackboard.node``; reads the node, its transform and its attributes."""
        self._note_node(name)
        return self._board.node(name)

    async def changed(
        self, keys: str | Iterable[str], since: int, timeout: float | None = None
    ) -> int:
        """As ``Blackboard.changed``; every watched key or pattern must be declared."""
        for pattern in as_patterns(keys):
            self._note_pattern(pattern)
        return await self._board.changed(keys, since, timeout)

    # -- writing ----------------------------------------------------------------------

    def set(self, key: str, value: Any) -> int:
        """Commit one write; returns the global version (unchanged if ``value`` is equal)."""
        return self._board._write(self, {key: value})

    def update(self, values: Mapping[str, Any]) -> int:
        """Commit several keys atomically as one version; nothing is written on error."""
        return self._board._write(self, values)

    def set_transform(self, node: str, parent_T_node: ArrayLike) -> int:
        self._board._node_entry(node)
        return self.set(tf_key(node), parent_T_node)

    def set_attribute(self, node: str, attribute: str, value: Any) -> int:
        return self.set_attributes(node, {attribute: value})

    def set_attributes(self, node: str, values: Mapping[str, Any]) -> int:
        self._board._node_entry(node)
        prefix = attr_prefix(node)
        return self.update({prefix + attribute: value for attribute, value in values.items()})

    def add_node(
        self,
        name: str,
        type: NodeType | str,
        parent: str | None,
        parent_T_node: ArrayLike | None = None,
        attributes: Mapping[str, Any] | None = None,
    ) -> None:
        self._board.add_node(name, type, parent, parent_T_node, attributes, writer=self.name)

    # -- events -----------------------------------------------------------------------

    def post(
        self, type: str, data: Mapping[str, Any] | None = None, *, parent: Event | None = None
    ) -> Event:
        """Post an event from this client; ``parent`` links it into a trace."""
        return self._board._post(self.name, type, data, parent)

    def subscribe(
        self, types: str | Iterable[str] | None, callback: Callback
    ) -> Callable[[], None]:
        return self._board.subscribe(types, callback)

    def queue(self, types: str | Iterable[str] | None, *, maxlen: int = 1000) -> EventQueue:
        return self._board.queue(types, maxlen=maxlen)
