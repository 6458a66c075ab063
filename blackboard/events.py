"""Events: things that happened, as opposed to state.

State lives in keys, where the latest value wins and readers wait on change. Events are
facts that must not be lost by being overwritten: ``path_blocked``, ``goal_reached``,
``actor_failed``. Shaped after Home Assistant's event bus: events are immutable,
``subscribe()`` returns its own unsubscribe callable, and every event carries a context
(``id``, ``parent_id``) so that "path_blocked -> replan -> new path" can be traced.

Delivery is synchronous, inside ``post()``, in subscription order, so a run stays
deterministic for a seed and a subscriber sees an event before the poster's next line runs.
A callback that raises is logged and skipped: one broken subscriber must not silence the
others or crash the poster. Actors that work on their own schedule use an ``EventQueue``
and ``drain()`` it in their step. Ids are ``"ev<seq>"``, not UUIDs, so that two runs with
the same seed produce the same trace. Not thread-safe: everything runs on one event loop.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

logger = logging.getLogger(__name__)

Callback = Callable[["Event"], None]


@dataclass(frozen=True, slots=True, eq=False)
class Event:
    """One posted event; ``data`` is a read-only copy of the poster's mapping."""

    type: str
    data: Mapping[str, Any]
    source: str
    stamp: float
    version: int
    seq: int
    id: str
    parent_id: str | None


@dataclass(frozen=True, slots=True, eq=False)
class _Subscription:
    types: frozenset[str] | None
    callback: Callback


class EventBus:
    """Subscribers and a bounded history; the blackboard stamps and versions the events."""

    def __init__(self, history: int) -> None:
        self._subscriptions: tuple[_Subscription, ...] = ()
        self._history: deque[Event] = deque(maxlen=history)
        self._seq = 0

    def subscribe(
        self, types: str | Iterable[str] | None, callback: Callback
    ) -> Callable[[], None]:
        """Call ``callback(event)`` for each posted event of ``types`` (None: all types)."""
        wanted = None if types is None else frozenset((types,) if isinstance(types, str) else types)
        subscription = _Subscription(wanted, callback)
        self._subscriptions += (subscription,)

        def unsubscribe() -> None:
            self._subscriptions = tuple(s for s in self._subscriptions if s is not subscription)

        return unsubscribe

    def post(
        self,
        type: str,
        data: Mapping[str, Any] | None,
        *,
        source: str,
        stamp: float,
        version: int,
        parent: Event | None,
    ) -> Event:
        self._seq += 1
        event = Event(
            type=type,
            data=MappingProxyType(dict(data or {})),
            source=source,
            stamp=stamp,
            version=version,
            seq=self._seq,
            id=f"ev{self._seq}",
            parent_id=None if parent is None else parent.id,
        )
        self._history.append(event)
        for subscription in self._subscriptions:
            if subscription.types is None or type in subscription.types:
                _deliver(subscription.callback, event)
        return event

    def recent(self, n: int) -> list[Event]:
        """The last ``n`` events, oldest first."""
        if n <= 0:
            return []
        return list(self._history)[-n:]


def _deliver(callback: Callback, event: Event) -> None:
    try:
        callback(event)
    except Exception:
        logger.exception("event subscriber %r failed on %s (%s)", callback, event.type, event.id)


class EventQueue:
    """A subscription that buffers events until the owner drains them.

    Bounded: when full, the oldest event is dropped and ``dropped`` counts it, so a stalled
    actor costs memory proportional to ``maxlen``, not to the length of the run.
    """

    def __init__(self, bus: EventBus, types: str | Iterable[str] | None, maxlen: int) -> None:
        self._events: deque[Event] = deque(maxlen=maxlen)
        self.dropped = 0
        self._unsubscribe = bus.subscribe(types, self._push)

    def _push(self, event: Event) -> None:
        if len(self._events) == self._events.maxlen:
            self.dropped += 1
        self._events.append(event)

    def drain(self) -> list[Event]:
        """Every buffered event, oldest first; the queue is empty afterwards."""
        events = list(self._events)
        self._events.clear()
        return events

    def close(self) -> None:
        """Stop receiving events (idempotent); events already buffered stay drainable."""
        self._unsubscribe()

    def __len__(self) -> int:
        return len(self._events)
