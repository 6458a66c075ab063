"""Who may write, and who may read, which keys.

Shaped after py_trees' blackboard clients: each actor declares up front the keys it writes
(exact keys, or prefixes written ``"laser/*"``) and the restricted keys it reads. Write
declarations are checked against each other when they are made, so a second writer fails at
start-up rather than half-way through a run, and the registry doubles as the reader/writer
map that the status page shows.

Ownership belongs to a client *name*, not to a client object: an actor restarted by the
supervisor declares the same keys again and gets them back. Permissions only ever grow, so
callers may cache a positive answer for a key forever (the clients do, which keeps the
check off the hot path).
"""

from __future__ import annotations

from collections.abc import Iterable


class OwnershipError(Exception):
    """A write to a key owned by another client, or a declaration that overlaps one."""


class AccessError(Exception):
    """A read of a key the client did not declare (always so for restricted ``truth/...``)."""


def as_patterns(patterns: str | Iterable[str]) -> tuple[str, ...]:
    """Validated patterns; a lone string is one pattern, not an iterable of characters."""
    result = (patterns,) if isinstance(patterns, str) else tuple(patterns)
    for pattern in result:
        wildcard_ok = not pattern.endswith("*") or pattern == "*" or pattern.endswith("/*")
        if not pattern or "*" in pattern[:-1] or not wildcard_ok:
            raise ValueError(f"bad key pattern {pattern!r}: use an exact key or 'prefix/*'")
    return result


def prefix_of(pattern: str) -> str | None:
    """``"laser/*"`` -> ``"laser/"``, ``"*"`` -> ``""``; an exact key -> None."""
    return pattern[:-1] if pattern.endswith("*") else None


def matches(pattern: str, key: str) -> bool:
    prefix = prefix_of(pattern)
    return key == pattern if prefix is None else key.startswith(prefix)


def covers(declared: str, requested: str) -> bool:
    """Whether every key matching ``requested`` matches ``declared``."""
    prefix_d, prefix_r = prefix_of(declared), prefix_of(requested)
    if prefix_r is None:
        return matches(declared, requested)
    return prefix_d is not None and prefix_r.startswith(prefix_d)


def overlaps(a: str, b: str) -> bool:
    """Whether some key matches both patterns."""
    prefix_a, prefix_b = prefix_of(a), prefix_of(b)
    if prefix_a is None:
        return matches(b, a)
    if prefix_b is None:
        return matches(a, b)
    return prefix_a.startswith(prefix_b) or prefix_b.startswith(prefix_a)


class AccessRegistry:
    """Declared write patterns (one owner each) and read patterns (any number of readers)."""

    def __init__(self) -> None:
        self._writers: dict[str, str] = {}
        self._readers: dict[str, list[str]] = {}

    def declare_writes(self, name: str, patterns: Iterable[str]) -> None:
        """Give ``name`` the patterns, all or none; raises OwnershipError on any overlap."""
        patterns = as_patterns(patterns)
        for pattern in patterns:
            for existing, owner in self._writers.items():
                if owner != name and overlaps(pattern, existing):
                    raise OwnershipError(
                        f"{name!r} declares writes to {pattern!r}, "
                        f"but {existing!r} is already owned by {owner!r}"
                    )
        for pattern in patterns:
            self._writers.setdefault(pattern, name)

    def declare_reads(self, name: str, patterns: Iterable[str]) -> None:
        for pattern in as_patterns(patterns):
            readers = self._readers.setdefault(pattern, [])
            if name not in readers:
                readers.append(name)

    def owner_of(self, key: str) -> str | None:
        owner = self._writers.get(key)
        if owner is not None:
            return owner
        return next((o for p, o in self._writers.items() if matches(p, key)), None)

    def check_write(self, name: str, key: str) -> None:
        owner = self.owner_of(key)
        if owner != name:
            held = f"owned by {owner!r}" if owner else "not declared by anyone"
            raise OwnershipError(f"{name!r} wrote {key!r}, which is {held}")

    def may_read(self, name: str, key: str) -> bool:
        """Declared readers may read; so may the key's owner (the sim reads its own truth)."""
        if self.owner_of(key) == name:
            return True
        return any(name in names and matches(p, key) for p, names in self._readers.items())

    def may_read_pattern(self, name: str, pattern: str) -> bool:
        """Whether ``name`` may read every key matching ``pattern`` (declared or owned)."""
        return self.owns_pattern(name, pattern) or any(
            name in names and covers(p, pattern) for p, names in self._readers.items()
        )

    def owns_pattern(self, name: str, pattern: str) -> bool:
        return any(o == name and covers(p, pattern) for p, o in self._writers.items())

    def as_map(self) -> dict[str, dict[str, list[str]]]:
        return {
            "writers": {pattern: [owner] for pattern, owner in self._writers.items()},
            "readers": {pattern: list(names) for pattern, names in self._readers.items()},
        }
