"""``python -m robocog bench scale``: how every cost grows with the building.

The three bundled ROS maps (``tb3_sandbox`` ~20 m^2 free, ``depot`` ~450 m^2, ``warehouse``
~1300 m^2) side by side: segments, free area, map load time, PRM build time and size,
roadmap query p50 / p99, CGR update p50 / p99 at 30 particles (replayed on the scans of a
60 s drive of the whole agent on that map), the band actor's step p99 and the drive's
real-time factor; then, for each cost, the least-squares slope against the free area (per
1000 m^2) and the ratio warehouse / tb3_sandbox. A cost that does not grow with the
building has a slope near zero and a ratio near one.

Numbers from this machine, judged by nobody here: the targets are read off the printout.
"""

from __future__ import annotations

import resource
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robocog.scenario import bundled_scenarios_dir

MAPS = ("tb3_sandbox", "depot", "warehouse")
DENSITY = 1.5  # PRM nodes per m^2 of free space
QUERIES = 60
WARMUP = 30  # queries before timing: a fresh roadmap learns shortcuts on its first ones
PARTICLES = 30

SCENARIO = """\
name = "scale_{name}"
seed = 1
duration_s = {seconds}

[map]
ros_map = "{ros_map}"

[robot]
start = [{x:.3f}, {y:.3f}, 0.0]

[planner]
prm_density = {density}
prm_nodes = 20000

[[tasks]]
kind = "tour"
distance_m = 1000.0
min_goal_distance_m = 1.0
goal_clearance_m = 0.05  # the small arena's gaps between pillars are narrow
"""


@dataclass
class Row:
    name: str
    segments: int
    free_m2: float
    load_s: float
    prm_build_s: float
    prm_nodes: int
    prm_edges: int
    query_p50_ms: float
    query_p99_ms: float
    query_cpu_p50_ms: float
    query_cpu_p99_ms: float
    cgr_p50_ms: float
    cgr_p99_ms: float
    cgr_mean_m: float
    band_p99_ms: float
    rtf: float
    travelled_m: float


def _roadmap(name: str) -> tuple[float, int, int, float, float, float, float]:
    """PRM build seconds, nodes, edges, query p50 / p99 wall milliseconds and the same in CPU
    milliseconds of this thread (what the query itself costs on a shared machine)."""
    from actors.planner import planning_collision, roadmap_size
    from robocog.map_import import start_pose
    from robocog.mapping.ros_map import load_ros_map
    from robocog.navigation.freespace import build_prm, node_positions
    from robocog.navigation.planner import GraphPlanner, PlanningError
    from robocog.scenario import parse_scenario

    path = bundled_scenarios_dir() / "maps" / f"{name}.yaml"
    x, y = start_pose(load_ros_map(path))
    scenario = parse_scenario(
        {
            "name": name,
            "map": {"ros_map": str(path)},
            "robot": {"start": [x, y, 0.0]},
            "planner": {"prm_density": DENSITY, "prm_nodes": 20000},
            "tasks": [{"kind": "idle", "duration_s": 1.0}],
        }
    )
    collision = planning_collision(scenario)
    nodes = roadmap_size(scenario, collision)
    started = time.perf_counter()
    graph = build_prm(collision, nodes, np.random.default_rng(0), k_neighbors=10)
    build_s = time.perf_counter() - started
    rng = np.random.default_rng(1)
    planner = GraphPlanner(graph, collision, rng)
    _, xy = node_positions(graph)
    # Queries between random nodes of the largest component, a few cm off the nodes.
    import networkx as nx

    main = max(nx.connected_components(graph), key=len)
    ids = np.array(sorted(main))
    index = {n: i for i, n in enumerate(graph.nodes)}
    points = xy[[index[n] for n in ids]]
    times: list[float] = []
    cpu: list[float] = []
    for _ in range(QUERIES + WARMUP):
        a, b = points[rng.choice(len(points), 2, replace=False)]
        started, thread = time.perf_counter(), time.thread_time()
        try:
            planner.plan(a, b)
        except PlanningError:
            pass
        times.append(1e3 * (time.perf_counter() - started))
        cpu.append(1e3 * (time.thread_time() - thread))
        while planner.pending_refinements:  # what an idle planner does between queries
            planner.improve()
        while planner.prepare():
            pass
    times, cpu = times[WARMUP:], cpu[WARMUP:]  # the first queries refine the fresh roadmap
    return (build_s, graph.number_of_nodes(), graph.number_of_edges(),
            *np.percentile(times, [50, 99]), *np.percentile(cpu, [50, 99]))


def _drive(name: str, seconds: float, folder: Path) -> tuple[float, float, float, float, float, float]:
    """A ``seconds`` drive of the whole agent touring the map: CGR replay p50 / p99 ms and
    mean error m at 30 particles, the band's step p99 ms, the RTF and the distance."""
    from robocog.bench import record_drive, replay_localization
    from robocog.map_import import start_pose
    from robocog.mapping.ros_map import load_ros_map

    path = bundled_scenarios_dir() / "maps" / f"{name}.yaml"
    x, y = start_pose(load_ros_map(path))
    scenario_path = folder / f"scale_{name}.toml"
    scenario_path.write_text(
        SCENARIO.format(name=name, seconds=seconds + 5.0, ros_map=path.as_posix(), x=x, y=y,
                        density=DENSITY),
        encoding="utf-8",
    )
    drive, report = record_drive(scenario_path, seconds, with_report=True)
    score = replay_localization(drive, PARTICLES, True, seed=0)
    band = report["actors"]["band"]["step_ms_p99"]
    return (score["cpu_ms_p50"], score["cpu_ms_p99"], score["mean_m"], band,
            report["real_time_factor"], report["distance_m"])


def bench_scale(seconds: float | None) -> None:
    from robocog.mapping.ros_map import load_ros_map

    duration = seconds or 60.0
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="robocog-scale-") as folder:
        for name in MAPS:
            path = bundled_scenarios_dir() / "maps" / f"{name}.yaml"
            loads = []
            for _ in range(3):
                occupancy = load_ros_map(path)
                loads.append(occupancy.load_time_s)
            build_s, nodes, edges, q50, q99, qc50, qc99 = _roadmap(name)
            c50, c99, cmean, band, rtf, travelled = _drive(name, duration, Path(folder))
            rows.append(Row(name, occupancy.segments.shape[0], occupancy.free_area_m2,
                            float(np.median(loads)), build_s, nodes, edges, q50, q99,
                            qc50, qc99, c50, c99, cmean, band, rtf, travelled))
            print(f"  done {name}", flush=True)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    load = Path("/proc/loadavg").read_text().split()[:3] if Path("/proc/loadavg").exists() else []
    print(f"bench scale: PRM {DENSITY:g} nodes/m^2, {QUERIES} roadmap queries, CGR "
          f"{PARTICLES} particles replayed on a {duration:g} s drive of the whole agent "
          f"(tour); load average {' '.join(load)}")
    columns = [
        ("segments", "segments", "{:.0f}"),
        ("free_m2", "free m^2", "{:.0f}"),
        ("load_s", "load s", "{:.2f}"),
        ("prm_build_s", "PRM build s", "{:.2f}"),
        ("prm_nodes", "PRM nodes", "{:.0f}"),
        ("prm_edges", "PRM edges", "{:.0f}"),
        ("query_p50_ms", "query p50 ms", "{:.2f}"),
        ("query_p99_ms", "query p99 ms", "{:.2f}"),
        ("query_cpu_p50_ms", "query CPU p50", "{:.2f}"),
        ("query_cpu_p99_ms", "query CPU p99", "{:.2f}"),
        ("cgr_p50_ms", "CGR p50 ms", "{:.2f}"),
        ("cgr_p99_ms", "CGR p99 ms", "{:.2f}"),
        ("cgr_mean_m", "CGR mean err m", "{:.4f}"),
        ("band_p99_ms", "band p99 ms", "{:.2f}"),
        ("rtf", "drive RTF", "{:.2f}"),
        ("travelled_m", "driven m", "{:.1f}"),
    ]
    area = np.array([row.free_m2 for row in rows])
    print(f"  {'':16s}" + "".join(f"{row.name:>12s}" for row in rows)
          + f"{'slope/1000m2':>14s}{'wh/tb3':>9s}")
    for key, label, fmt in columns:
        values = np.array([float(getattr(row, key)) for row in rows])
        slope = float(np.polyfit(area, values, 1)[0]) * 1000.0
        ratio = values[-1] / values[0] if values[0] else float("nan")
        print(f"  {label:16s}" + "".join(f"{fmt.format(v):>12s}" for v in values)
              + f"{slope:14.3f}{ratio:9.2f}")
    print(f"  resident memory (max RSS of this process): {rss_mb:.0f} MB")
    wh = rows[-1]
    tb3 = rows[0]
    checks = [
        ("map load <= 5 s", wh.load_s <= 5.0, f"{wh.load_s:.2f} s"),
        ("CGR update p50 <= 3 ms", wh.cgr_p50_ms <= 3.0, f"{wh.cgr_p50_ms:.2f} ms"),
        ("CGR p50 <= 1.5 x tb3_sandbox", wh.cgr_p50_ms <= 1.5 * tb3.cgr_p50_ms,
         f"{wh.cgr_p50_ms / tb3.cgr_p50_ms:.2f} x"),
        ("roadmap query p50 <= 2 ms", wh.query_p50_ms <= 2.0, f"{wh.query_p50_ms:.2f} ms"),
        ("PRM build <= 5 s", wh.prm_build_s <= 5.0, f"{wh.prm_build_s:.2f} s"),
        ("RSS <= 1.5 GB", rss_mb <= 1536.0, f"{rss_mb:.0f} MB"),
    ]
    print("warehouse targets: " + "; ".join(
        f"{label}: {'met' if ok else 'NOT met'} ({value})" for label, ok, value in checks))
