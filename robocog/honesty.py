"""The dynamic honesty check: do the algorithm actors' outputs depend on anything but knowledge?

Static rules (actors built from :class:`robocog.scenario.Knowledge`, declared blackboard
reads, ``truth/`` only with a granted capability) make cheating hard; this module makes it
measurable. A run with an :class:`HonestyProbe` records, for every actor that is neither the
simulator nor an evaluation actor, every key it writes and every event it posts, as digests
(stamp, writer, key, hash of the value). With ``poison=True`` the same run is made with

* every ``truth/*`` value replaced by a plausible wrong one (:func:`poison`) for every client
  but the simulator and the evaluation actors, and
* the world (true start, boxes, people, tag placements, object placements and masses, arm
  errors, bounds) replaced by a wrong
  one (:func:`redacted`) everywhere after the simulator and the evaluator have been built: in
  ``robocog/app.py`` the names ``scenario`` and ``world`` are rebound before any algorithm
  actor is constructed.

Fields that depend on the wall clock (``robocog.keys.Key.wall_clock``) are left out, and
both runs must use the same data-directory path (it appears in messages). An honest agent
gives identical records in both runs, because the simulator still simulates
the real world; an algorithm that reads the truth, or was handed a world field, diverges.
Actors are covered by what they are not (trusted names), so a new actor is covered without
being listed anywhere. The test is ``tests/test_honesty.py``.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Iterable, Mapping
from enum import Enum
from typing import Any

import numpy as np

from blackboard import Blackboard, Event
from robocog.keys import wall_clock_fields
from robocog.scenario import Scenario

RUNTIME = "runtime"  # writes wall-clock statistics: not an algorithm output


def poison(value: Any) -> Any:
    """A wrong value of the same shape: numbers moved and scaled, flags flipped."""
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 7
    if isinstance(value, float):
        return value * 1.37 + 0.71
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            result = value * 1.37 + 0.71
        elif value.dtype.kind in "iu":
            result = value + 7
        else:
            result = value.copy()
        result.flags.writeable = False
        return result
    if isinstance(value, np.generic):
        return poison(value.item())
    if isinstance(value, Mapping):
        return {k: poison(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(poison(v) for v in value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        changes = {f.name: poison(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
        return dataclasses.replace(value, **changes)
    return None


def _feed(h: Any, value: Any) -> None:
    if isinstance(value, np.ndarray):
        h.update(f"nd{value.dtype.str}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, np.generic):
        _feed(h, value.item())
    elif value is None or isinstance(value, (bool, int, float, str, bytes)):
        h.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, Enum):
        h.update(f"enum:{value!r};".encode())
    elif isinstance(value, Mapping):
        h.update(b"{")
        for key, item in value.items():
            _feed(h, key)
            _feed(h, item)
        h.update(b"}")
    elif isinstance(value, (list, tuple, set, frozenset)):
        items = sorted(value, key=repr) if isinstance(value, (set, frozenset)) else value
        h.update(f"{type(value).__name__}[".encode())
        for item in items:
            _feed(h, item)
        h.update(b"]")
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        h.update(f"dc:{type(value).__name__}(".encode())
        for f in dataclasses.fields(value):
            _feed(h, f.name)
            _feed(h, getattr(value, f.name))
        h.update(b")")
    elif hasattr(value, "model_dump"):
        _feed(h, value.model_dump())
    elif hasattr(value, "__dict__"):
        h.update(f"obj:{type(value).__name__}".encode())
        _feed(h, vars(value))
    else:
        h.update(f"{type(value).__name__}:{value!r};".encode())


def digest(value: Any) -> str:
    """A stable hash of a value (arrays by bytes, containers element by element)."""
    h = hashlib.blake2b(digest_size=16)
    _feed(h, value)
    return h.hexdigest()


def redacted(scenario: Scenario) -> Scenario:
    """The scenario with every world field wrong (the knowledge parts untouched)."""
    world = scenario.world
    robot = scenario.robot
    x, y, yaw = robot.start
    boxes = [
        b.model_copy(update={"center": (b.center[0] + 0.9, b.center[1] - 0.6), "yaw": b.yaw + 0.5})
        for b in world.boxes
    ]
    people = [
        p.model_copy(update={"path": list(reversed(p.path)), "speed": p.speed * 1.3})
        for p in world.people
    ]
    tags = [
        t.model_copy(update={"position": (t.position[0] + 0.2, t.position[1] - 0.2, t.position[2])})
        for t in world.tags
    ]
    objects = [  # where they stand and their mass; what the robot knows of them stays
        o.model_copy(update={"position": (o.position[0] + 0.05, o.position[1] - 0.04),
                             "yaw": o.yaw + 0.5, "mass": o.mass * 1.3 + 0.1})
        for o in world.objects
    ]
    arm = scenario.arm.model_copy(
        update={
            "level": scenario.arm.level + 2,
            "backlash_rad": scenario.arm.backlash_rad + 0.01,
            "calibration_seed": (scenario.arm.calibration_seed or scenario.seed) + 1,
        }
    )
    faults = [fault.model_copy(update={"at_s": fault.at_s + 0.7}) for fault in scenario.faults]
    expect = scenario.expect.model_copy(
        update={name: None for name in type(scenario.expect).model_fields if name != "max_collisions"}
    )
    return scenario.model_copy(
        update={
            "robot": robot.model_copy(update={"start": (x + 0.37, y - 0.21, yaw + 0.4)}),
            "world": world.model_copy(
                update={"boxes": boxes, "people": people, "tags": tags, "objects": objects}
            ),
            "arm": arm,
            "expect": expect,
            "faults": faults,
        }
    )


@dataclasses.dataclass
class HonestyProbe:
    """Records the algorithm actors' outputs of one run; ``poison`` makes it the second run."""

    poison: bool = False
    writes: list[tuple[float, str, str, str]] = dataclasses.field(default_factory=list)
    events: list[tuple[float, str, str, str, str, str | None]] = dataclasses.field(
        default_factory=list
    )
    trusted: frozenset[str] = frozenset()

    def attach(self, bb: Blackboard, trusted: Iterable[str]) -> None:
        """Watch ``bb``; ``trusted``: the simulator and the evaluation actors."""
        self.trusted = frozenset(trusted)
        bb.watch_writes(self._on_write)
        bb.subscribe(None, self._on_event)
        if self.poison:
            bb.poison_restricted(self.trusted, poison)

    def _on_write(self, stamp: float, writer: str, key: str, value: Any) -> None:
        if writer in self.trusted or writer == RUNTIME:
            return
        wall_clock = wall_clock_fields(key)
        if wall_clock and isinstance(value, Mapping):
            value = {k: v for k, v in value.items() if k not in wall_clock}
        self.writes.append((stamp, writer, key, digest(value)))

    def _on_event(self, event: Event) -> None:
        if event.source not in self.trusted:
            self.events.append(
                (event.stamp, event.source, event.type, event.id, digest(dict(event.data)),
                 event.parent_id)
            )

    def writers(self) -> set[str]:
        return {writer for _, writer, _, _ in self.writes}


def first_difference(a: list[Any], b: list[Any]) -> str | None:
    """Where two records part, for a readable failure; None when they are equal."""
    for index, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return f"entry {index}: {x} != {y}"
    if len(a) != len(b):
        return f"lengths differ: {len(a)} != {len(b)} (next: {(a if len(a) > len(b) else b)[min(len(a), len(b))]})"
    return None
