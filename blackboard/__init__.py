"""The versioned InnerModel store shared by every actor.

``Blackboard`` is the raw store (the runtime and the web server); actors hold a ``Client``
from ``Blackboard.client(name, writes=..., reads=...)`` that checks every read and write
against those declarations. See ``store`` for the semantics of
versions, snapshots and waiting, ``innermodel`` for frames and transforms, ``events`` for
the event bus and ``access`` for ownership and restricted reads.
"""

from __future__ import annotations

from blackboard.access import AccessError, OwnershipError
from blackboard.events import Event, EventQueue
from blackboard.innermodel import ROOT, NodeType, NodeView, UnknownNodeError
from blackboard.store import Blackboard, Client, Entry, Snapshot

__all__ = [
    "ROOT",
    "AccessError",
    "Blackboard",
    "Client",
    "Entry",
    "Event",
    "EventQueue",
    "NodeType",
    "NodeView",
    "OwnershipError",
    "Snapshot",
    "UnknownNodeError",
]
