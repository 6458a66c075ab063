"""Arm free space G_A: a regular 3D grid of hand poses, their IK solutions, and a graph on them.

The paper (2.4) avoids planning the 7-DOF arm from scratch at every reach: the working volume
is sampled once by a regular grid; each cell codes a 6D hand pose (the cell centre with the
most common grasp orientation) and a few collision-free joint configurations reaching it.
Planning (2.5) is then "nearest cell to the hand, nearest cell to the target, a path through
the graph", and a last IK step goes to the exact target. This module is that grid:

- :func:`build_grid` solves the cells in breadth-first order from the middle of the box, each
  seeded with the solutions of its already solved neighbours (fast, and neighbouring cells
  get neighbouring configurations, which is what makes edges possible); cells no neighbour
  helps get a few random restarts. Configurations are deduplicated (two are the same when no
  joint differs by more than ``distinct_rad``) and checked for collision.
- Graph nodes are configurations, not cells (a cell may hold an elbow-up and an elbow-down
  solution). Configurations in neighbouring cells (26- or 6-connectivity) are joined when no
  joint moves more than ``max_joint_step`` and the straight joint-space motion is
  collision-free; the edge cost is the joint-space length ``|dq|`` in radians.
- :meth:`ArmGrid.plan` joins ``q_current`` by a checked straight motion to a configuration
  near the hand in a graph component that holds one of the target's configurations (IK
  families, e.g. elbow up and elbow down, make separate components), runs Dijkstra (scipy, on
  a CSR matrix kept with the grid) to the configurations of the cells nearest the target, and
  finishes with a collision-free IK step to the exact target.
- Learning from repetition: the visual servo's final correction for a target can be
  remembered per cell (:meth:`ArmGrid.remember_correction`) and asked for next time
  (:meth:`ArmGrid.correction_for`); corrections are saved with the grid.

File format (``.npz``, ``numpy.savez`` without pickles), written atomically by
:meth:`ArmGrid.save` (temp file in the same folder, fsync, ``os.replace``, fsync of the folder):

=================== ============ ==========================================================
key                 shape        meaning
=================== ============ ==========================================================
``meta``            () str       JSON: ``kind`` = "robocog.arm_grid", ``format_version``,
                                 ``robot_key``, ``config`` (the :class:`ArmGridConfig`),
                                 ``build_time_s``, ``joints``, ``tip_frame``
``shape``           (3,) int     cells along x, y, z
``centers``         (C, 3) m     cell centres, base frame; cell (i, j, k) along (x, y, z) is
                                 row ``(i * ny + j) * nz + k``
``config_q``        (M, n) rad   the cells' joint configurations
``config_cell``     (M,) int     cell index of each configuration
``edges``           (E, 2) int   pairs of configuration indices
``edge_cost``       (E,) rad     joint-space length of each edge
``correction_cell`` (K,) int     cells with a remembered correction
``correction``      (K, 4, 4)    the corrections ``t^-1 k`` (IK target = target @ correction)
``correction_count``(K,) int     how many servo runs were blended into each
=================== ============ ==========================================================

Loading never modifies the file: a broken file raises :class:`ArmGridCorrupt`, a file for
another robot, grid configuration or format raises :class:`ArmGridMismatch`.

Long: the grid's build, its graph and its path search share the cell layout and
the configuration arrays; split, each half would need the other's internals.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
import zipfile
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from robocog.atomic import atomic_open
from robocog.geometry import Array, Mat4, Points3, make_transform
from robocog.arm.kinematics import ArmKinematics, Box, IKResult

Ints = NDArray[np.int64]

FORMAT_VERSION = 1
"""Layout version written by :meth:`ArmGrid.save`; :meth:`ArmGrid.load` reads only this one."""

GRID_KIND = "robocog.arm_grid"

Progress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``; stage is "cells" then "edges"."""


class ArmGridError(Exception):
    """An arm grid file cannot be used; the message names the file and why."""


class ArmGridMissing(ArmGridError, FileNotFoundError):
    """The grid file does not exist."""


class ArmGridCorrupt(ArmGridError):
    """The file is not a complete, consistent arm grid."""


class ArmGridMismatch(ArmGridError):
    """The file is a valid grid, but for another robot, grid configuration or format."""


class ArmPlanningError(Exception):
    """The grid found no motion; subclasses say why."""


class StartInCollision(ArmPlanningError):
    """``q_current`` itself is in collision."""


class NoArmPath(ArmPlanningError):
    """The current configuration cannot be joined to the grid, or the target cells are not
    connected to the start in the graph."""


class TargetUnreachable(ArmPlanningError):
    """No collision-free IK solution for the exact target near the target's cells."""


@dataclass(frozen=True)
class ArmGridConfig:
    """How the grid is laid out and built. Lengths in metres, angles in radians, base frame.

    lower, upper: corners of the box; cell centres are ``lower + i * resolution`` up to
    ``upper``. The default box is in front of the chest, right of the torso, where Ursus'
    right arm (shoulder at 0.06, -0.22, 1.05) reaches with the default grasp orientation.
    grasp_z, grasp_x: the tip frame's z and x axes in the base frame for every cell. Default:
    fingers (z, the approach) forward and the back of the hand (x, where the tag is) up, i.e.
    palm down: the usual grasp of a small object on a table, with the tag facing the head.
    max_configs_per_cell: at most this many configurations per cell, pairwise more than
    ``distinct_rad`` apart on some joint. max_joint_step: neighbouring configurations are
    joined only if no joint moves more than this. check_step_rad: spacing of the collision
    checks along a motion. connectivity: 26 (faces, edges, corners) or 6 (faces).
    """

    lower: tuple[float, float, float] = (0.30, -0.55, 0.70)
    upper: tuple[float, float, float] = (0.65, 0.10, 1.20)
    resolution: float = 0.05
    grasp_z: tuple[float, float, float] = (1.0, 0.0, 0.0)
    grasp_x: tuple[float, float, float] = (0.0, 0.0, 1.0)
    max_configs_per_cell: int = 3
    distinct_rad: float = 0.5
    max_joint_step: float = 0.5
    check_step_rad: float = 0.1
    connectivity: int = 26
    ik_max_iters: int = 60
    random_restarts: int = 3
    start_restarts: int = 30
    seed: int = 0

    def __post_init__(self) -> None:
        lower, upper = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lower.shape != (3,) or upper.shape != (3,) or np.any(upper < lower):
            raise ValueError(
                f"ArmGridConfig needs lower <= upper, 3 values each, got {lower}, {upper}"
            )
        if self.resolution <= 0.0:
            raise ValueError(f"ArmGridConfig.resolution must be > 0, got {self.resolution}")
        if self.connectivity not in (6, 26):
            raise ValueError(f"ArmGridConfig.connectivity must be 6 or 26, got {self.connectivity}")
        if self.max_configs_per_cell < 1:
            raise ValueError("ArmGridConfig.max_configs_per_cell must be >= 1")

    def grasp_rotation(self) -> Array:
        """base_R_tip (3x3) of every cell, from ``grasp_z`` and ``grasp_x`` (orthonormalised)."""
        z = np.asarray(self.grasp_z, dtype=float)
        z = z / np.linalg.norm(z)
        x = np.asarray(self.grasp_x, dtype=float)
        x = x - np.dot(x, z) * z
        norm = np.linalg.norm(x)
        if norm < 1e-9:
            raise ValueError("ArmGridConfig.grasp_x must not be parallel to grasp_z")
        x = x / norm
        return np.column_stack([x, np.cross(z, x), z])

    def shape(self) -> tuple[int, int, int]:
        counts = np.floor(
            (np.asarray(self.upper) - np.asarray(self.lower)) / self.resolution + 1e-9
        )
        nx, ny, nz = (int(c) + 1 for c in counts)
        return nx, ny, nz

    def to_json(self) -> dict[str, Any]:
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ArmGridConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in names
        }
        return cls(**values)


def arm_grid_key(kinematics: ArmKinematics, config: ArmGridConfig) -> str:
    """The ``robot_key`` of a grid: hash of the URDF text, the arm joints, tip and config."""
    text = kinematics.identity_key() + json.dumps(config.to_json(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class ArmPath:
    """A planned arm motion.

    configs: (N, n) rad, from ``q_current`` to the exact-target IK solution; consecutive
    configurations are joined by straight joint-space motions checked free of collision.
    cells: (N,) the grid cell of each configuration, -1 for the start and the final IK step.
    final: the last IK step (its pose errors are those of ``configs[-1]``).
    """

    configs: Array
    cells: Ints
    final: IKResult

    @property
    def length_rad(self) -> float:
        """Joint-space length of the path, sum of |dq| (rad)."""
        return float(np.sum(np.linalg.norm(np.diff(self.configs, axis=0), axis=1)))


@dataclass
class ArmGrid:
    """The grid G_A (see the module docstring); build with :func:`build_grid` or :meth:`load`.

    ``kinematics`` is needed by :meth:`plan` (it is not stored in the file).
    """

    config: ArmGridConfig
    robot_key: str
    centers: Points3
    config_q: Array
    config_cell: Ints
    edges: Ints
    edge_cost: Array
    build_time_s: float = 0.0
    kinematics: ArmKinematics | None = None
    corrections: dict[int, tuple[Mat4, int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.shape = self.config.shape()
        self.rotation = self.config.grasp_rotation()
        n = len(self.config_q)
        self._graph = _symmetric_csr(self.edges, self.edge_cost, n)
        self._edge_index: dict[tuple[int, int], int] | None = None
        order = np.argsort(self.config_cell, kind="stable")
        starts = np.searchsorted(self.config_cell[order], np.arange(len(self.centers) + 1))
        self._by_cell = [order[starts[c] : starts[c + 1]] for c in range(len(self.centers))]
        self.covered_cells = np.unique(self.config_cell)
        self._tree = cKDTree(self.centers[self.covered_cells]) if len(self.covered_cells) else None
        self._component = (
            connected_components(self._graph, directed=False)[1] if n else np.zeros(0, np.int64)
        )

    # --- what is in it ------------------------------------------------------------------------

    @property
    def coverage(self) -> float:
        """Share of cells holding at least one configuration."""
        return len(self.covered_cells) / max(len(self.centers), 1)

    def cell_pose(self, cell: int) -> Mat4:
        """base_T_tip (4x4) coded by ``cell``: its centre with the grasp orientation."""
        return make_transform(self.rotation, self.centers[cell])

    def cell_configs(self, cell: int) -> Array:
        """(k, n) rad configurations of ``cell`` (k may be 0)."""
        return self.config_q[self._by_cell[cell]]

    def nearest_cell(self, position: Array) -> int | None:
        """Index of the lattice cell containing ``position`` (3,) metres, None outside the box."""
        index = np.rint(
            (np.asarray(position, float) - np.asarray(self.config.lower)) / self.config.resolution
        )
        if np.any(index < 0) or np.any(index >= np.asarray(self.shape)):
            return None
        i, j, k = (int(v) for v in index)
        return (i * self.shape[1] + j) * self.shape[2] + k

    def stats(self) -> dict[str, float | int]:
        """Numbers for the report: cells, coverage, configurations, edges, components, time."""
        components = len(np.unique(self._component))
        return {
            "cells": len(self.centers),
            "covered_cells": len(self.covered_cells),
            "coverage": self.coverage,
            "configurations": len(self.config_q),
            "edges": len(self.edges),
            "components": int(components),
            "corrections": len(self.corrections),
            "build_time_s": self.build_time_s,
        }

    # --- planning -----------------------------------------------------------------------------

    def plan(
        self,
        q_current: Array,
        target: Mat4,
        extra_obstacles: Sequence[Box] | None = None,
        near_cells: int = 6,
        tol_m: float = 1e-4,
        tol_rad: float = 1e-3,
        max_repairs: int = 10,
    ) -> ArmPath:
        """A collision-free joint path from ``q_current`` (n,) rad to the tip pose ``target``.

        target: base_T_tip 4x4. The path enters the grid at a configuration of one of the
        ``near_cells`` cells nearest the hand (the one closest in joint space whose straight
        motion is free), follows the graph, and leaves it from one of the ``near_cells``
        cells nearest the target by an IK step to the exact target. The grid knows the robot
        alone: ``extra_obstacles`` (boxes in the base frame) are checked on the entry and exit
        motions and, lazily, on the graph path found; blocked edges are dropped and the
        search repeated, at most ``max_repairs`` times.
        Raises :class:`StartInCollision`, :class:`NoArmPath` or :class:`TargetUnreachable`.
        """
        kin = self._require_kinematics()
        q_current = kin.clip(q_current)
        if kin.in_collision(q_current, extra_obstacles):
            raise StartInCollision(f"the arm is in collision at q={np.round(q_current, 3)}")
        if self._tree is None:
            raise NoArmPath("the grid has no configurations")
        goal_nodes, goal_rank = self._nodes_near(np.asarray(target, float)[:3, 3], near_cells)
        components = np.unique(self._component[goal_nodes])
        hand = kin.fk(q_current)[:3, 3]
        start = self._entry_node(kin, q_current, hand, near_cells, components, extra_obstacles)
        usable = np.ones(len(self.edges), dtype=bool)
        graph = self._graph
        for _ in range(max_repairs + 1):
            costs, predecessors = dijkstra(
                graph, directed=True, indices=start, return_predecessors=True
            )
            node, final = self._exit(
                kin,
                target,
                goal_nodes,
                goal_rank,
                costs,
                extra_obstacles,
                tol_m,
                tol_rad,
                near_cells,
            )
            nodes = _walk_back(predecessors, start, node)
            blocked = self._blocked_edges(kin, nodes, extra_obstacles) if extra_obstacles else []
            if not blocked:
                configs = np.vstack([q_current, self.config_q[nodes], final.q])
                cells = np.concatenate([[-1], self.config_cell[nodes], [-1]]).astype(np.int64)
                return ArmPath(configs, cells, final)
            usable[blocked] = False  # lazy checking: drop what the obstacles block, search again
            graph = _symmetric_csr(self.edges[usable], self.edge_cost[usable], len(self.config_q))
        raise NoArmPath(f"the obstacles still block the grid path after {max_repairs} repairs")

    def _exit(
        self,
        kin: ArmKinematics,
        target: Mat4,
        goal_nodes: Ints,
        goal_rank: Ints,
        costs: Array,
        extra_obstacles: Sequence[Box] | None,
        tol_m: float,
        tol_rad: float,
        near_cells: int,
    ) -> tuple[int, IKResult]:
        """The configuration the path leaves the grid from, and the IK step to the target:
        nearest cell first, then the cheapest of its configurations reachable from the start."""
        order = np.lexsort((costs[goal_nodes], goal_rank))
        candidates = [int(node) for node in goal_nodes[order] if np.isfinite(costs[node])]
        if not candidates:
            raise NoArmPath("the cells near the target are not connected to the hand's cell")
        for node in candidates[:8]:
            final = kin.ik(
                target,
                q_init=self.config_q[node],
                random_restarts=0,
                tol_m=tol_m,
                tol_rad=tol_rad,
                max_iters=100,
                collision_free=True,
                extra_obstacles=extra_obstacles,
            )
            if final.success and kin.motion_free(
                self.config_q[node], final.q, self.config.check_step_rad, extra_obstacles
            ):
                return node, final
        raise TargetUnreachable(
            f"no collision-free IK solution for the target at {np.round(target[:3, 3], 3)} m "
            f"from the {near_cells} cells nearest to it"
        )

    def _blocked_edges(
        self, kin: ArmKinematics, nodes: Ints, extra_obstacles: Sequence[Box]
    ) -> list[int]:
        """Indices of the graph edges along ``nodes`` that ``extra_obstacles`` block (every
        edge of a configuration that itself touches an obstacle); empty if the path is free."""
        if self._edge_index is None:
            self._edge_index = {}
            for index, (a, b) in enumerate(self.edges.tolist()):
                self._edge_index[(a, b)] = self._edge_index[(b, a)] = index
        for node in nodes.tolist():
            if kin.in_collision(self.config_q[node], extra_obstacles):
                touching = (self.edges[:, 0] == node) | (self.edges[:, 1] == node)
                return np.flatnonzero(touching).tolist()
        blocked = [
            self._edge_index[(a, b)]
            for a, b in zip(nodes[:-1].tolist(), nodes[1:].tolist(), strict=True)
            if not kin.motion_free(
                self.config_q[a], self.config_q[b], self.config.check_step_rad, extra_obstacles
            )
        ]
        return blocked

    def _nodes_near(self, position: Array, near_cells: int) -> tuple[Ints, Ints]:
        """Configurations of the ``near_cells`` covered cells nearest ``position`` and the
        distance rank of their cell (0 for the nearest cell)."""
        assert self._tree is not None
        count = min(near_cells, len(self.covered_cells))
        _, nearest = self._tree.query(position, k=count)
        groups = [self._by_cell[cell] for cell in self.covered_cells[np.atleast_1d(nearest)]]
        ranks = [np.full(len(group), rank) for rank, group in enumerate(groups)]
        return np.concatenate(groups), np.concatenate(ranks)

    def _entry_node(
        self,
        kin: ArmKinematics,
        q_current: Array,
        hand: Array,
        near_cells: int,
        components: Ints,
        extra_obstacles: Sequence[Box] | None,
    ) -> int:
        """The configuration the path enters the grid at: in a graph component that holds
        one of the target's configurations, near the hand, closest in joint space to
        ``q_current`` and joined to it by a free straight motion."""
        useful = np.isin(self._component, components)
        near, _ = self._nodes_near(hand, near_cells)
        tries = [near[useful[near]], np.flatnonzero(useful)]  # then anywhere in the components
        for nodes in tries:
            distances = np.linalg.norm(self.config_q[nodes] - q_current, axis=1)
            for node in nodes[np.argsort(distances, kind="stable")][:8]:
                if kin.motion_free(
                    q_current,
                    self.config_q[node],
                    self.config.check_step_rad,
                    extra_obstacles,
                    check_ends=bool(extra_obstacles),  # the grid knows only the robot
                ):
                    return int(node)
        raise NoArmPath(
            f"no free straight motion from q={np.round(q_current, 3)} into the part of the "
            f"grid that leads to the target"
        )

    def _require_kinematics(self) -> ArmKinematics:
        if self.kinematics is None:
            raise ValueError("ArmGrid.plan needs the grid's kinematics (load(..., kinematics=kin))")
        return self.kinematics

    # --- learning from repetition -----------------------------------------------------------

    def remember_correction(self, cell: int, correction: Mat4, blend: float = 0.5) -> None:
        """Store the visual servo's correction ``t^-1 k`` (4x4) for ``cell``.

        A first correction is stored as is; later ones are blended in on SE(3) with weight
        ``blend`` (an exponential average: one noisy run does not overwrite what was learned,
        a slowly drifting error is still followed). Saved with the grid by :meth:`save`.
        """
        if not 0 <= cell < len(self.centers):
            raise ValueError(f"cell {cell} is not in the grid (0..{len(self.centers) - 1})")
        new = pin.SE3(np.asarray(correction, dtype=float))
        if cell in self.corrections:
            old_matrix, count = self.corrections[cell]
            old = pin.SE3(old_matrix)
            new = old * pin.exp6(blend * pin.log6(old.actInv(new)))
            self.corrections[cell] = (new.homogeneous, count + 1)
        else:
            self.corrections[cell] = (new.homogeneous, 1)

    def correction_for(self, target: Mat4, radius: float | None = None) -> Mat4 | None:
        """The remembered correction of the cell nearest ``target`` within ``radius`` metres.

        radius defaults to the grid resolution; None when no remembered cell is that close.
        """
        if not self.corrections:
            return None
        radius = self.config.resolution if radius is None else radius
        cells = np.fromiter(self.corrections, dtype=np.int64)
        distances = np.linalg.norm(self.centers[cells] - np.asarray(target, float)[:3, 3], axis=1)
        best = int(np.argmin(distances))
        if distances[best] > radius:
            return None
        return self.corrections[int(cells[best])][0].copy()

    # --- persistence --------------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the grid (and its corrections) to ``path`` atomically; see the module docstring."""
        target = Path(path)
        kin = self.kinematics
        meta = {
            "kind": GRID_KIND,
            "format_version": FORMAT_VERSION,
            "robot_key": self.robot_key,
            "config": self.config.to_json(),
            "build_time_s": self.build_time_s,
            "joints": list(kin.joints) if kin else None,
            "tip_frame": kin.tip_frame if kin else None,
        }
        cells = np.fromiter(self.corrections, dtype=np.int64, count=len(self.corrections))
        arrays = {
            "meta": np.array(json.dumps(meta)),
            "shape": np.asarray(self.shape, dtype=np.int64),
            "centers": self.centers,
            "config_q": self.config_q,
            "config_cell": self.config_cell,
            "edges": self.edges,
            "edge_cost": self.edge_cost,
            "correction_cell": cells,
            "correction": np.array([self.corrections[int(c)][0] for c in cells]).reshape(-1, 4, 4),
            "correction_count": np.array(
                [self.corrections[int(c)][1] for c in cells], dtype=np.int64
            ),
        }
        with atomic_open(target) as handle:
            np.savez(handle, allow_pickle=False, **arrays)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        robot_key: str,
        kinematics: ArmKinematics | None = None,
    ) -> ArmGrid:
        """Read a grid written by :meth:`save`, checking it was built for ``robot_key``.

        Raises ArmGridMissing, ArmGridCorrupt (unreadable or inconsistent) or ArmGridMismatch
        (another robot_key or format version). The file is only read, never changed.
        """
        source = Path(path)
        if not source.exists():
            raise ArmGridMissing(f"arm grid file {source} does not exist")
        try:
            with np.load(source, allow_pickle=False) as archive:
                arrays = {key: archive[key] for key in archive.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as error:
            raise ArmGridCorrupt(
                f"arm grid file {source} is not a readable .npz: {error}"
            ) from error
        try:
            meta = json.loads(str(arrays["meta"]))
        except (KeyError, ValueError) as error:
            raise ArmGridCorrupt(
                f"arm grid file {source} has no readable 'meta': {error}"
            ) from error
        if not isinstance(meta, dict) or meta.get("kind") != GRID_KIND:
            raise ArmGridCorrupt(f"arm grid file {source} is not a robocog arm grid")
        if meta.get("format_version") != FORMAT_VERSION:
            raise ArmGridMismatch(
                f"arm grid file {source} has format version {meta.get('format_version')!r}; "
                f"this robocog reads version {FORMAT_VERSION}"
            )
        if meta.get("robot_key") != robot_key:
            raise ArmGridMismatch(
                f"arm grid file {source} was built for robot_key {meta.get('robot_key')!r}, "
                f"not for the current robot and grid configuration ({robot_key!r}); rebuild "
                f"it or point to another file"
            )
        try:
            config = ArmGridConfig.from_json(meta["config"])
            grid = _grid_from_arrays(config, robot_key, float(meta["build_time_s"]), arrays)
        except (KeyError, TypeError, ValueError, IndexError) as error:
            raise ArmGridCorrupt(f"arm grid file {source} is inconsistent: {error}") from error
        grid.kinematics = kinematics
        return grid


def _grid_from_arrays(
    config: ArmGridConfig, robot_key: str, build_time_s: float, arrays: dict[str, np.ndarray]
) -> ArmGrid:
    shape = tuple(int(v) for v in arrays["shape"])
    centers = np.asarray(arrays["centers"], dtype=float)
    q = np.asarray(arrays["config_q"], dtype=float)
    cell = np.asarray(arrays["config_cell"], dtype=np.int64)
    edges = np.asarray(arrays["edges"], dtype=np.int64)
    cost = np.asarray(arrays["edge_cost"], dtype=float)
    corr_cell = np.asarray(arrays["correction_cell"], dtype=np.int64)
    corr = np.asarray(arrays["correction"], dtype=float)
    corr_count = np.asarray(arrays["correction_count"], dtype=np.int64)
    n_cells = int(np.prod(shape))
    checks = [
        (shape == config.shape(), f"shape {shape} differs from the config's {config.shape()}"),
        (centers.shape == (n_cells, 3), f"centers has shape {centers.shape}"),
        (q.ndim == 2 and len(q) == len(cell), f"config_q {q.shape} vs config_cell {cell.shape}"),
        (
            edges.ndim == 2 and edges.shape[1:] == (2,) and len(cost) == len(edges),
            "edges/edge_cost",
        ),
        (
            len(corr_cell) == len(corr) == len(corr_count) and corr.shape[1:] == (4, 4),
            "corrections",
        ),
        (bool(np.isfinite(centers).all() and np.isfinite(q).all()), "non-finite poses"),
        (bool(np.isfinite(cost).all() and (cost >= 0).all()), "invalid edge costs"),
        (bool(np.isfinite(corr).all()), "non-finite corrections"),
        (bool(((cell >= 0) & (cell < n_cells)).all()), "configuration cell out of range"),
        (bool(((edges >= 0) & (edges < len(q))).all()), "edge endpoint out of range"),
        (bool(((corr_cell >= 0) & (corr_cell < n_cells)).all()), "correction cell out of range"),
    ]
    for ok, what in checks:
        if not ok:
            raise ValueError(what)
    corrections = {
        int(c): (m.copy(), int(k)) for c, m, k in zip(corr_cell, corr, corr_count, strict=True)
    }
    return ArmGrid(
        config, robot_key, centers, q, cell, edges, cost, build_time_s, None, corrections
    )


def _symmetric_csr(edges: Ints, cost: Array, n: int) -> csr_matrix:
    """(n, n) CSR matrix holding each edge's cost both ways."""
    weights = np.maximum(cost, 1e-9)  # a zero would read as "no edge"
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    return csr_matrix((np.concatenate([weights, weights]), (rows, cols)), shape=(n, n))


def _walk_back(predecessors: Array, start: int, node: int) -> Ints:
    nodes = [node]
    while nodes[-1] != start:
        nodes.append(int(predecessors[nodes[-1]]))
    return np.array(nodes[::-1], dtype=np.int64)


# --- building -----------------------------------------------------------------------------------


def _neighbour_offsets(connectivity: int) -> Ints:
    offsets = np.array(
        [
            (i, j, k)
            for i in (-1, 0, 1)
            for j in (-1, 0, 1)
            for k in (-1, 0, 1)
            if (i, j, k) != (0, 0, 0)
        ]
    )
    if connectivity == 6:
        offsets = offsets[np.abs(offsets).sum(axis=1) == 1]
    # face neighbours first: they are the best seeds
    return offsets[np.argsort(np.abs(offsets).sum(axis=1), kind="stable")]


def build_grid(
    kinematics: ArmKinematics,
    config: ArmGridConfig | None = None,
    progress: Progress | None = None,
) -> ArmGrid:
    """Build G_A for ``kinematics`` (see the module docstring); deterministic for a config."""
    config = config or ArmGridConfig()
    began = time.perf_counter()
    kin = kinematics
    shape = config.shape()
    lower = np.asarray(config.lower, dtype=float)
    index = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1).reshape(
        -1, 3
    )
    centers = lower + index * config.resolution
    rotation = config.grasp_rotation()
    offsets = _neighbour_offsets(config.connectivity)
    rng = np.random.default_rng(config.seed)
    solved: dict[int, list[Array]] = {}

    def flat(ijk: Array) -> int:
        return int((ijk[0] * shape[1] + ijk[1]) * shape[2] + ijk[2])

    def neighbours(cell: int) -> list[int]:
        ijk = index[cell] + offsets
        inside = np.all((ijk >= 0) & (ijk < np.asarray(shape)), axis=1)
        return [flat(v) for v in ijk[inside]]

    def solve(cell: int, seeds: list[Array], restarts: int) -> list[Array]:
        target = make_transform(rotation, centers[cell])
        kept: list[Array] = []
        tries = [*seeds, *(kin.random_configuration(rng) for _ in range(restarts))]
        for seed in tries:
            if len(kept) >= config.max_configs_per_cell:
                break
            if any(np.max(np.abs(seed - q)) < config.distinct_rad for q in kept):
                continue  # this seed would land on a solution we have
            result = kin.ik(target, q_init=seed, random_restarts=0, max_iters=config.ik_max_iters)
            if not result.success or kin.in_collision(result.q):
                continue
            if any(np.max(np.abs(result.q - q)) < config.distinct_rad for q in kept):
                continue
            kept.append(result.q)
        return kept

    start = flat(np.asarray(shape) // 2)
    order = deque([start])
    queued = {start}
    done = 0
    while order:
        cell = order.popleft()
        seeds = [q for n in neighbours(cell) for q in solved.get(n, [])]
        if cell == start:
            found = solve(cell, [kin.home], config.start_restarts)
        else:
            found = solve(cell, seeds, 0)
            if not found:
                found = solve(cell, [], config.random_restarts)
        solved[cell] = found
        for n in neighbours(cell):
            if n not in queued:
                queued.add(n)
                order.append(n)
        done += 1
        if progress is not None:
            progress("cells", done, len(centers))

    q_list: list[Array] = []
    cell_list: list[int] = []
    for cell in sorted(solved):
        for q in solved[cell]:
            q_list.append(q)
            cell_list.append(cell)
    config_q = np.array(q_list, dtype=float).reshape(-1, kin.n_joints)
    config_cell = np.array(cell_list, dtype=np.int64)
    edges, cost = _connect(kin, config, index, shape, config_q, config_cell, progress)
    grid = ArmGrid(
        config,
        arm_grid_key(kin, config),
        centers,
        config_q,
        config_cell,
        edges,
        cost,
        build_time_s=time.perf_counter() - began,
        kinematics=kin,
    )
    return grid


def _connect(
    kin: ArmKinematics,
    config: ArmGridConfig,
    index: Ints,
    shape: tuple[int, int, int],
    config_q: Array,
    config_cell: Ints,
    progress: Progress | None,
) -> tuple[Ints, Array]:
    """Edges between configurations of neighbouring cells whose straight motion is free."""
    offsets = _neighbour_offsets(config.connectivity)
    half = offsets[[tuple(-o) > tuple(o) for o in offsets]]  # each neighbour pair once
    by_cell: dict[int, list[int]] = {}
    for node, cell in enumerate(config_cell):
        by_cell.setdefault(int(cell), []).append(node)
    edges: list[tuple[int, int]] = []
    costs: list[float] = []
    cells = sorted(by_cell)
    for done, cell in enumerate(cells, start=1):
        for offset in half:
            ijk = index[cell] + offset
            if np.any(ijk < 0) or np.any(ijk >= np.asarray(shape)):
                continue
            other = int((ijk[0] * shape[1] + ijk[1]) * shape[2] + ijk[2])
            for a in by_cell[cell]:
                for b in by_cell.get(other, []):
                    delta = config_q[b] - config_q[a]
                    if np.max(np.abs(delta)) >= config.max_joint_step:
                        continue
                    if kin.motion_free(config_q[a], config_q[b], config.check_step_rad):
                        edges.append((a, b))
                        costs.append(float(np.linalg.norm(delta)))
        if progress is not None:
            progress("edges", done, len(cells))
    return (
        np.array(edges, dtype=np.int64).reshape(-1, 2),
        np.array(costs, dtype=float),
    )
