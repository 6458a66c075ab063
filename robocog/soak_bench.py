"""Soak benchmark: a tour of many simulated hours, with the roadmap, memory and speed watched.

``python -m robocog bench soak [--hours H] [--scenario FILE]`` runs the scenario's world (the
apartment by default) with a single ``tour`` task for H simulated hours at ``--speed max``, on
a fresh roadmap in a temporary data directory, and prints one row per simulated half hour:
roadmap nodes, edges, components; the query p50 / p99 (CPU ms of the probing thread, so
other processes on the machine do not enter it; each pair's least of REPEATS passes) and path length / shortest of
a fixed set of 100 start/goal pairs (the planning benchmark's, so the numbers compare), planned
on a copy of the live roadmap; RRT calls so far; the process's resident memory; the real-time
factor of that half hour (the probe's own time excluded). At the end: distance, collisions,
localization mean / max, tour goals reached / given up. AprilLoc (an evaluation-only camera
estimator) is switched off to save its renders; the localizer, band, controller, people and
boxes all run as in the scenario.

The probe runs from the runtime's progress callback, between instants, and only reads the
blackboard, like the web page: the roadmap from the InnerModel's ``freespace_base`` node
(rebuilt as a graph of its own before it is queried), ``planner/stats`` (components, RRT
calls, goals), ``eval/summary`` (distance, collisions, localization). So the run itself is the
same as without the probe (the same seed gives the same tour). "Gave up" per row is the
planner's unreachable + refused + aborted goals (a timed-out goal is cancelled, so aborted);
the totals take the tour's own count from the report. ``--tracemalloc`` adds the ten allocation
sites that grew most since the previous row (slow: for finding leaks, not for timing).
"""

from __future__ import annotations

import asyncio
import gc
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from robocog.navigation.freespace import MapCollision
from robocog.navigation.planner import GraphPlanner, PlanningError
from robocog.navigation.rrt import RRTBudget
from robocog.planning_bench import main_region_points, reference_lengths

PERIOD_S = 1800.0  # one row per simulated half hour
PAIRS = 100
REPEATS = 3  # each pair's least CPU time of this many passes is its query time


def rss_mb() -> float:
    """Resident memory of this process, MB (Linux /proc; nan elsewhere)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


@dataclass
class QueryProbe:
    """The fixed pairs and their near-true shortest lengths on one map."""

    collision: MapCollision
    starts: np.ndarray
    goals: np.ndarray
    shortest: np.ndarray

    @classmethod
    def for_map(cls, collision: MapCollision, pairs: int = PAIRS, seed: int = 0) -> QueryProbe:
        points = main_region_points(collision, 2 * pairs, np.random.default_rng(seed + 1))
        starts, goals = points[0::2], points[1::2]
        return cls(collision, starts, goals, reference_lengths(collision, starts, goals))

    def measure(self, graph: Any, repeats: int = REPEATS) -> dict[str, float]:
        """Query the pairs on a copy of ``graph``: p50 / p99 CPU ms (this thread's), mean and
        max ratio. The pairs are planned ``repeats`` times, each time by a fresh planner on a
        fresh copy (so its caches start as cold as the first time), and each pair's least
        time is kept: the machine's other jobs still slow a CPU-timed query (caches, memory
        bandwidth) by up to a few tens of per cent, which a p99 of one pass would show."""
        best_times = np.full(len(self.starts), np.inf)
        ratios, failures = [], 0
        for repeat in range(repeats):
            planner = GraphPlanner(
                graph.copy(), self.collision, np.random.default_rng(0), RRTBudget(5000)
            )
            for index, (start, goal, best) in enumerate(
                zip(self.starts, self.goals, self.shortest, strict=True)
            ):
                began = time.thread_time()
                try:
                    result = planner.plan(start, goal)
                except PlanningError:
                    failures += repeat == 0
                    continue
                best_times[index] = min(best_times[index], time.thread_time() - began)
                if repeat == 0 and np.isfinite(best):
                    ratios.append(result.length / best)
        times = best_times[np.isfinite(best_times)]
        ms = times * 1e3 if times.size else np.full(1, np.nan)
        return {
            "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)),
            "ratio_mean": float(np.mean(ratios)) if ratios else float("nan"),
            "ratio_max": float(np.max(ratios)) if ratios else float("nan"),
            "failures": failures,
            "rrt": planner.stats.rrt_calls,
        }


HEADER = (
    f"{'sim h':>5s} {'nodes':>6s} {'edges':>6s} {'comp':>4s} {'p50 ms':>7s} {'p99 ms':>7s} "
    f"{'len/sh':>6s} {'RRT':>5s} {'RSS MB':>7s} {'RTF':>5s} {'goals':>6s} {'gave up':>7s} "
    f"{'dist m':>7s} {'coll':>4s} {'loc mm':>6s}"
)


class SoakProbe:
    """Progress callback: one row per ``period_s`` of sim time, printed by ``out``."""

    def __init__(
        self,
        probe: QueryProbe,
        period_s: float = PERIOD_S,
        out: Callable[[str], None] = print,
        trace_memory: bool = False,
    ) -> None:
        self.probe = probe
        self.period_s = period_s
        self.out = out
        self.trace_memory = trace_memory
        self.rows: list[dict[str, Any]] = []
        self._next = 0.0
        self._wall = time.perf_counter()
        self._sim = 0.0
        self._probe_wall = 0.0
        self._snapshot: Any = None

    def __call__(self, runtime: Any) -> None:
        if runtime.now < self._next:
            return
        status = runtime.bb.get("planner/status", None)
        if not status or status.get("state") != "ready":
            return  # not set up yet
        began = time.perf_counter()
        self._next = (np.floor(runtime.now / self.period_s) + 1) * self.period_s
        self.row(runtime)
        self._probe_wall = time.perf_counter() - began

    def row(self, runtime: Any) -> None:
        bb = runtime.bb
        graph = roadmap_graph(bb)
        stats = bb.get("planner/stats", None) or {}
        summary = bb.get("eval/summary", None) or {}
        wall = time.perf_counter()
        span_wall = wall - self._wall - self._probe_wall
        rtf = (runtime.now - self._sim) / span_wall if span_wall > 0 and self.rows else float("nan")
        self._wall, self._sim = wall, runtime.now
        queries = self.probe.measure(graph)
        gc.collect()
        loc_mean = (summary.get("localization") or {}).get("mean_m")
        row = {
            "sim_h": runtime.now / 3600.0,
            "nodes": graph.number_of_nodes(),
            "edges": graph.number_of_edges(),
            "components": int(stats.get("graph_components", 0)),
            **queries,
            "rrt_calls": int(stats.get("rrt_calls", 0)),
            "rss_mb": rss_mb(),
            "rtf": rtf,
            "goals_reached": int(stats.get("goals_reached", 0)),
            "goals_given_up": sum(
                int(stats.get(k, 0))
                for k in ("goals_unreachable", "goals_refused", "goals_aborted")
            ),
            "distance_m": float(summary.get("distance_m", 0.0)),
            "collisions": int(summary.get("collisions", 0)),
            "loc_mean_mm": 1e3 * loc_mean if loc_mean is not None else 0.0,
        }
        self.rows.append(row)
        if len(self.rows) == 1:
            self.out(HEADER)
        self.out(
            f"{row['sim_h']:5.2f} {row['nodes']:6d} {row['edges']:6d} {row['components']:4d} "
            f"{row['p50_ms']:7.2f} {row['p99_ms']:7.2f} {row['ratio_mean']:6.3f} "
            f"{row['rrt_calls']:5d} {row['rss_mb']:7.1f} {row['rtf']:5.1f} "
            f"{row['goals_reached']:6d} {row['goals_given_up']:7d} {row['distance_m']:7.0f} "
            f"{row['collisions']:4d} {row['loc_mean_mm']:6.2f}"
        )
        if self.trace_memory:
            self._memory_growth()

    def _memory_growth(self) -> None:
        snapshot = tracemalloc.take_snapshot().filter_traces(
            [tracemalloc.Filter(False, tracemalloc.__file__)]
        )
        if self._snapshot is not None:
            for stat in snapshot.compare_to(self._snapshot, "lineno")[:10]:
                self.out(f"      {stat.size_diff / 1024:+9.0f} KiB  {stat.traceback[0]}")
        self._snapshot = snapshot


def roadmap_graph(bb: Any) -> nx.Graph:
    """The roadmap as the planner publishes it (``attr/freespace_base``), as a graph with
    ``x, y`` and ``length`` (learned counts are not published: the probe plans on lengths)."""
    nodes = np.asarray(bb.get("attr/freespace_base/nodes", np.empty((0, 2))), dtype=float)
    edges = np.asarray(bb.get("attr/freespace_base/edges", np.empty((0, 2))), dtype=np.int64)
    edges = edges.reshape(-1, 2)
    graph: nx.Graph = nx.Graph()
    graph.add_nodes_from((i, {"x": float(x), "y": float(y)}) for i, (x, y) in enumerate(nodes))
    lengths = np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1)
    graph.add_edges_from(
        (int(u), int(v), {"length": float(w)})
        for (u, v), w in zip(edges, lengths, strict=True)
    )
    return graph


def run_soak(
    scenario_path: Path,
    hours: float,
    out: Callable[[str], None] = print,
    trace_memory: bool = False,
    period_s: float = PERIOD_S,
) -> list[dict[str, Any]]:
    """Tour the scenario's world for ``hours`` sim hours; print and return the rows."""
    from actors.planner import planning_collision
    from robocog.app import RunOptions, run_loaded
    from robocog.scenario import ExpectSpec, TourTask, load_scenario

    scenario = load_scenario(scenario_path)
    duration = hours * 3600.0
    tour = TourTask(kind="tour", distance_m=1e9, max_failures=50)
    # AprilLoc only scores the belief against tag views (evaluation, not navigation); its
    # camera renders would cost a seventh of the run, so the soak leaves it off.
    scenario = scenario.model_copy(
        update={
            "tasks": [tour],
            "duration_s": duration,
            "expect": ExpectSpec(),
            "apriltag_loc": scenario.apriltag_loc.model_copy(update={"enabled": False}),
        }
    )
    collision = planning_collision(scenario)
    probe = SoakProbe(QueryProbe.for_map(collision), period_s, out, trace_memory)
    out(
        f"soak: {scenario.name} ({scenario_path.name}), tour for {hours:g} sim h at --speed max, "
        f"fresh roadmap of {scenario.planner.prm_nodes} samples"
        f"{' and the door nodes' if scenario.planner.door_nodes else ''}; rows every "
        f"{period_s / 60:g} sim "
        f"min; query columns: {PAIRS} fixed pairs on a copy of the live roadmap"
    )
    if trace_memory:
        tracemalloc.start(1)
    began = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="robocog-soak-") as folder:
        # the probe runs after every sim instant, so its rows fall on the sim period whatever
        # the machine's speed (the progress callback runs once a wall second)
        options = RunOptions(speed=None, data_dir=Path(folder), sim_hook=probe)
        output = asyncio.run(run_loaded(scenario, scenario_path, options))
        probe.row(output.runtime)
    wall = time.perf_counter() - began
    report = output.report
    loc = report["localization"]
    tour = next((t for t in report.get("tasks", []) if t.get("kind") == "tour"), None)
    details = (tour or {}).get("details") or {}
    reached = int(details.get("goals_reached", probe.rows[-1]["goals_reached"]))
    failed = int(details.get("goals_failed", probe.rows[-1]["goals_given_up"]))
    given = reached + failed
    planner = report.get("planner", {})
    out(
        f"totals: {report['sim_time_s'] / 3600:.2f} sim h in {wall / 60:.1f} wall min "
        f"(RTF {report['sim_time_s'] / wall:.1f}); distance {report['distance_m']:.0f} m; "
        f"collisions {report['collisions']}; localization mean {loc['mean_m']} m, max "
        f"{loc['max_m']} m; tour goals reached {reached} / given up {failed}"
        + (f" ({100 * reached / given:.1f} % reached)" if given else "")
    )
    out(
        f"planner: {planner.get('rrt_calls')} RRT calls ({planner.get('rrt_refinements')} "
        f"refinements, {planner.get('rrt_detours')} detours), "
        f"{planner.get('consolidations')} consolidations merged {planner.get('nodes_merged')} "
        f"nodes and pruned {planner.get('edges_pruned')} edges; run: {report['reason']}"
    )
    return probe.rows
