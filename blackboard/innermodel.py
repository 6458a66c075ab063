"""The InnerModel: a tree of frames whose edges and attributes are ordinary blackboard keys.

A node ``n`` is three kinds of key: ``node/n`` (its name, type and parent, written once by
``add_node``), ``tf/n`` (``parent_T_n``, a read-only 4x4) and ``attr/n/<name>``. Keeping
them as keys means versions, ownership, snapshots and ``changed()`` work for the model
exactly as for any other state; this module only adds the tree structure and the maths.

The structure is static: nodes are added, never removed or re-parented, so the route
between two frames (up from each to their lowest common ancestor) is computed once per
pair. ``target_T_source`` is composed through that ancestor from the edges below it only,
so e.g. ``base_T_laser`` neither loses precision far from the origin nor goes stale when
the robot moves. The result is cached per pair together with the edge arrays it was built
from; a lookup is valid when the store still holds *the same array objects* (identity,
not equality; an equal write keeps the old array), which also makes the cache correct for
every snapshot, old or new.

Transforms are assumed rigid: the inverse is ``[R.T, -R.T t]``.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Mapping
from enum import Enum
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from blackboard.store import Entry

Mat4 = NDArray[np.float64]
Points = NDArray[np.float64]

ROOT = "world"


class NodeType(str, Enum):
    """The paper's node types; a node's type may also be any other string."""

    ROBOT = "Robot"
    JOINT = "Joint"
    LASER = "Laser"
    IMU = "IMU"
    RGBD = "RGBD"
    OBJECT = "Object"
    MESH = "Mesh"
    FREESPACE = "FreeSpace"
    TRANSFORM = "Transform"
    LINK = "Link"


class UnknownNodeError(KeyError):
    """No node of that name (in this store, or in this snapshot)."""


@dataclasses.dataclass(frozen=True, slots=True)
class NodeInfo:
    """The value of key ``node/<name>``."""

    name: str
    type: NodeType | str
    parent: str | None


@dataclasses.dataclass(frozen=True, eq=False)
class NodeView:
    """A node as it was when ``Blackboard.node()`` was called."""

    name: str
    type: NodeType | str
    parent: str | None
    children: tuple[str, ...]
    parent_T_node: Mat4
    attributes: Mapping[str, Any]
    version: int
    stamp: float


def node_key(name: str) -> str:
    return "node/" + name


def tf_key(name: str) -> str:
    return "tf/" + name


def attr_prefix(name: str) -> str:
    return "attr/" + name + "/"


def node_type(value: NodeType | str) -> NodeType | str:
    try:
        return NodeType(value)
    except ValueError:
        return str(value)


def freeze(value: ArrayLike, dtype: Any = None) -> NDArray[Any]:
    array = np.array(value, dtype=dtype, copy=True)
    array.flags.writeable = False
    return array


IDENTITY: Mat4 = freeze(np.eye(4))


def as_transform(value: ArrayLike | None) -> Mat4:
    """A read-only float64 copy of a 4x4 homogeneous transform (None: identity)."""
    if value is None:
        return IDENTITY
    matrix = freeze(value, float)
    if matrix.shape != (4, 4) or matrix[3].tolist() != [0.0, 0.0, 0.0, 1.0]:
        raise ValueError(f"a transform is 4x4 with last row 0 0 0 1, got {matrix.tolist()}")
    return matrix


def rigid_inverse(a_T_b: Mat4) -> Mat4:
    """``b_T_a`` for a rigid ``a_T_b``."""
    rotation_t = a_T_b[:3, :3].T
    b_T_a = np.eye(4)
    b_T_a[:3, :3] = rotation_t
    b_T_a[:3, 3] = -rotation_t @ a_T_b[:3, 3]
    return b_T_a


def map_points(target_T_source: Mat4, points: ArrayLike) -> Points:
    """``points``: (N, 3) or (3,), metres, source frame -> the same shape in target frame."""
    points = np.asarray(points, dtype=float)
    if points.shape[-1:] != (3,) or points.ndim > 2:
        raise ValueError(f"points must be (N, 3) or (3,), got shape {points.shape}")
    result: Points = np.dot(points, target_T_source[:3, :3].T)
    result += target_T_source[:3, 3]
    return result


def _compose(edges: list[Mat4]) -> Mat4:
    """The product of the edges, top-down; the single edge itself when there is one."""
    if not edges:
        return IDENTITY
    result = edges[0]
    for edge in edges[1:]:
        result = result @ edge
    return result


@dataclasses.dataclass(frozen=True, slots=True)
class _Route:
    keys: tuple[str, ...]  # tf keys down from the common ancestor: to the target, then source
    split: int  # keys[:split] lead to the target, keys[split:] to the source


class FrameTree:
    """Parents and children of the nodes, and the cached routes and transforms."""

    def __init__(self) -> None:
        self._parent: dict[str, str | None] = {ROOT: None}
        self._children: dict[str, list[str]] = {ROOT: []}
        self._routes: dict[tuple[str, str], _Route] = {}
        self._cache: dict[tuple[str, str], tuple[list[Mat4], Mat4]] = {}

    def __contains__(self, name: object) -> bool:
        return name in self._parent

    def add(self, name: str, parent: str) -> None:
        self._parent[name] = parent
        self._children[name] = []
        self._children[parent].append(name)

    def children(self, name: str) -> tuple[str, ...]:
        return tuple(self._children[name])

    def _chain(self, name: str) -> list[str]:
        """``name``, its parent, ..., the root."""
        if name not in self._parent:
            raise UnknownNodeError(name)
        chain = [name]
        while (parent := self._parent[chain[-1]]) is not None:
            chain.append(parent)
        return chain

    def _route(self, target: str, source: str) -> _Route:
        route = self._routes.get((target, source))
        if route is None:
            target_chain, source_chain = self._chain(target), self._chain(source)
            above_target = set(target_chain)
            common = next(n for n in source_chain if n in above_target)
            to_target = target_chain[: target_chain.index(common)][::-1]
            to_source = source_chain[: source_chain.index(common)][::-1]
            keys = tuple(tf_key(n) for n in to_target + to_source)
            route = self._routes[(target, source)] = _Route(keys, len(to_target))
        return route

    def transform(self, entries: Mapping[str, Entry], target: str, source: str) -> Mat4:
        """``target_T_source`` from the edges in ``entries`` (read-only; do not modify)."""
        route = self._route(target, source)
        edges = [entries[key].value for key in route.keys]
        cached = self._cache.get((target, source))
        if cached is not None and all(map(operator.is_, edges, cached[0])):
            return cached[1]
        target_T_source = _compose(edges[route.split :])
        if route.split:
            target_T_source = rigid_inverse(_compose(edges[: route.split])) @ target_T_source
        target_T_source.flags.writeable = False
        self._cache[(target, source)] = (edges, target_T_source)
        return target_T_source


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON types: arrays to lists, non-finite floats to None."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            cleaned = value.astype(object)
            cleaned[~np.isfinite(value)] = None
            return cleaned.tolist()
        return value.tolist()
    if isinstance(value, Enum):
        return jsonable(value.value)
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (str, int)):
        return value
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if hasattr(value, "model_dump"):
        return jsonable(value.model_dump())
    return repr(value)
