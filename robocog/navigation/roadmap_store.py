"""Where the base roadmap G_B lives on disk, and what happens when the file is bad.

The paper (2.3) keeps the PRM on disk so that the robot does not pay for it at every start
and so that what it learns (RRT bridges, driven paths) survives the run. This module decides
*where* and *what to do*; :mod:`robocog.navigation.freespace` knows the GraphML format.

- The folder is ``--data-dir``, by default the user's data directory
  (``$XDG_DATA_HOME/robocog``, else ``~/.local/share/robocog``).
- The file is named by the map: ``roadmap-<map_key>.graphml``, where the key hashes the map's
  segments and the robot's clearance (:func:`robocog.navigation.freespace.map_key`), so two maps never
  share a graph and a changed map starts a new file instead of overwriting the old one.
- A missing file is normal (first run, or the user deleted it): a new roadmap is built and
  saved. A corrupt file, or one whose key does not match its name, is *refused*:
  :class:`RoadmapRefused` carries a message that names the file and tells the user how to
  recover; the file is left exactly as it was.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np

from robocog.atomic import remove_stale_temps
from robocog.navigation.freespace import (
    MapCollision,
    RoadmapCorrupt,
    RoadmapError,
    RoadmapMismatch,
    RoadmapMissing,
    build_prm,
    load_graph,
    save_graph,
)

APP_NAME = "robocog"


class RoadmapRefused(RoadmapError):
    """The stored roadmap exists but cannot be used; the message says how to recover."""


def default_data_dir() -> Path:
    """The user's data directory for robocog: ``$XDG_DATA_HOME/robocog`` or
    ``~/.local/share/robocog``."""
    base = os.environ.get("XDG_DATA_HOME")
    root = Path(base) if base else Path.home() / ".local" / "share"
    return root / APP_NAME


def roadmap_path(data_dir: str | os.PathLike[str], key: str) -> Path:
    """The roadmap file for map ``key`` in ``data_dir``."""
    return Path(data_dir) / f"roadmap-{key}.graphml"


@dataclass(frozen=True)
class LoadedRoadmap:
    """A roadmap ready to plan on. origin: ``"loaded"`` from path, or ``"built"`` now."""

    graph: nx.Graph
    path: Path
    origin: str
    message: str
    build_s: float = 0.0


class RoadmapStore:
    """Loads, builds and saves the roadmap of one map in one folder.

    collision: the map and clearance the roadmap is for (its ``map_key`` names the file).
    data_dir: the folder, created on the first save.
    """

    def __init__(self, collision: MapCollision, data_dir: str | os.PathLike[str]) -> None:
        self.collision = collision
        self.data_dir = Path(data_dir)
        self.key = collision.map_key
        self.path = roadmap_path(self.data_dir, self.key)

    def load_or_build(
        self, n_nodes: int, rng: np.random.Generator, k_neighbors: int = 10, doors: bool = True
    ) -> LoadedRoadmap:
        """The stored roadmap, or a new PRM of ``n_nodes`` (and, with ``doors``, the map's door
        nodes) saved at once if there is none.

        Raises RoadmapRefused (file left in place) when the stored file is corrupt or was
        built for another map. Temporary files a killed writer left are removed first.
        """
        remove_stale_temps(self.path)
        try:
            graph = load_graph(self.path, self.key)
        except RoadmapMissing:
            pass
        except (RoadmapCorrupt, RoadmapMismatch) as error:
            raise RoadmapRefused(self.refusal(error)) from error
        else:
            return LoadedRoadmap(
                graph,
                self.path,
                "loaded",
                f"loaded roadmap {self.path} ({graph.number_of_nodes()} nodes, "
                f"{graph.number_of_edges()} edges)",
            )
        began = time.perf_counter()
        graph = build_prm(self.collision, n_nodes, rng, k_neighbors=k_neighbors, doors=doors)
        build_s = time.perf_counter() - began
        self.save(graph)
        return LoadedRoadmap(
            graph,
            self.path,
            "built",
            f"no stored roadmap at {self.path}; built one with {graph.number_of_nodes()} nodes "
            f"({graph.number_of_edges()} edges) in {build_s:.2f} s and saved it",
            build_s,
        )

    def save(self, graph: nx.Graph) -> None:
        """Write the roadmap atomically (the old file stays valid if the writer dies)."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        save_graph(graph, self.path, self.key)

    def refusal(self, error: RoadmapError) -> str:
        return (
            f"refusing the stored roadmap: {error}. The file was left untouched; delete it to "
            f"build a new roadmap, or pass another --data-dir"
        )
