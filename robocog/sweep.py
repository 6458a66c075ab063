"""``python -m robocog sweep``: many seeds of one or more scenarios, each run its own process.

Why shaped so: a planner or a controller is judged over hundreds of seeds, and the runs are
independent, so they spread over processes (a local pool) or machines (Ray tasks) without
any coordination beyond a result per run. Each run is a fresh process (the pool's workers
and Ray's workers serve one run each), so no pybullet or module state leaks between runs.
The stored roadmaps and arm grids of ``--data-dir`` (default: the user's data directory) are
read once by the driver and *copied* into a private temporary folder of every run, so runs
never race on the data directory and never change it; the same copy is what each seed's
reproducing command uses (``--data-dir`` of the sweep, i.e. the same stored files).

The result per scenario: the success rate with a 95 % Wilson interval, the mean / p95 / max
of the report's key numbers, and the failing seeds, each with the command that reproduces
it. ``--out DIR`` gets ``sweep.json``, ``sweep.csv`` and every run's report and log.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
STORED_PATTERNS = ("roadmap-*.graphml", "armgrid-*.npz")


class SweepError(ValueError):
    """Bad sweep arguments (seeds, output folder); one line, exit 2."""


def add_sweep_parser(commands: Any, positive_int: Callable[[str], int]) -> None:
    sweep = commands.add_parser("sweep", help="run scenarios over many seeds, in parallel")
    sweep.add_argument("scenarios", type=Path, nargs="+", metavar="SCENARIO")
    sweep.add_argument("--seeds", default="0:10", type=parse_seeds, metavar="A:B",
                       help="seeds A..B-1 (also N, or a comma list); default 0:10")
    sweep.add_argument("--workers", type=positive_int, default=None, metavar="N",
                       help="parallel runs (default: the number of CPUs)")
    sweep.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                       help="submit the runs as Ray tasks: to the cluster at ADDRESS, or "
                            "without one to $RAY_ADDRESS or a new local instance "
                            "(needs the 'cluster' extra)")
    sweep.add_argument("--out", type=Path, default=None, metavar="DIR",
                       help="write sweep.json, sweep.csv, and each run's report and log here")
    sweep.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                       help="override the scenarios' sim-time limit")
    sweep.add_argument("--data-dir", type=Path, default=None, metavar="DIR",
                       help="the stored roadmaps/grids every run starts from (copied per run)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument("--log-json", action="store_true", help="progress as JSON lines")


def parse_seeds(text: str) -> list[int]:
    """``"0:100"`` -> 0..99; ``"7"`` -> [7]; ``"1,4,9"`` -> [1, 4, 9]."""
    try:
        if ":" in text:
            start, stop = (int(part) for part in text.split(":", 1))
            seeds = list(range(start, stop))
        else:
            seeds = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seeds as A:B, N or a comma list, got {text!r}")
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"no non-negative seeds in {text!r}")
    return seeds


# --- one run (in a worker process) ---------------------------------------------------------


def run_one(scenario: str, seed: int, stored: Mapping[str, bytes], duration: float | None,
            out: str | None) -> dict[str, Any]:
    """Run one scenario and seed in this process; returns the summary row (never raises)."""
    import asyncio

    import structlog

    started = time.perf_counter()
    name = Path(scenario).stem
    log_file = None if out is None else Path(out) / "runs" / f"{name}-seed{seed}.log"
    report_file = None if out is None else Path(out) / "runs" / f"{name}-seed{seed}.json"
    with tempfile.TemporaryDirectory(prefix="robocog-sweep-") as data_dir:
        for file_name, content in stored.items():
            (Path(data_dir) / file_name).write_bytes(content)
        sink = open(log_file or os.devnull, "w", encoding="utf-8")
        _redirect_fds(sink)
        structlog.configure(
            processors=[structlog.processors.add_log_level,
                        structlog.processors.TimeStamper(fmt="iso", utc=True),
                        structlog.processors.JSONRenderer()],
            wrapper_class=structlog.make_filtering_bound_logger(30),  # warnings and up
            logger_factory=structlog.PrintLoggerFactory(sink),
        )
        try:
            from robocog.app import RunOptions, run_scenario

            # one ray thread: a sweep keeps every core busy with a run of its own
            options = RunOptions(seed=seed, duration_s=duration, data_dir=Path(data_dir),
                                 report_path=report_file, ray_threads=1)
            report = asyncio.run(run_scenario(scenario, options)).report
            row = summarize(report)
        except Exception as exc:  # a crash is a failed run with its reason, not a lost sweep
            row = {"success": False, "reason": f"crashed: {type(exc).__name__}: {exc}"}
        finally:
            sink.flush()
    row.update(scenario=scenario, name=name, seed=seed,
               process_wall_s=round(time.perf_counter() - started, 3), pid=os.getpid())
    return row


def _redirect_fds(sink: IO[str]) -> None:
    """Point fd 1/2 (pybullet's banner, any native output) and Python's streams at ``sink``."""
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(sink.fileno(), 1)
    os.dup2(sink.fileno(), 2)
    sys.stdout = sys.stderr = sink


def summarize(report: Mapping[str, Any]) -> dict[str, Any]:
    """The key numbers of one report (absent ones are left out)."""
    row: dict[str, Any] = {
        "success": bool(report["success"]),
        "reason": str(report["reason"]),
        "sim_time_s": report.get("sim_time_s"),
        "wall_time_s": report.get("wall_time_s"),
        "distance_m": report.get("distance_m"),
        "collisions": report.get("collisions"),
    }
    localization = report.get("localization") or {}
    for key in ("mean_m", "max_m"):
        if localization.get(key) is not None:
            row[f"localization_{key}"] = localization[key]
    goals, goal_time, bring, bring_ok = 0, 0.0, 0, 0
    for task in report.get("tasks") or []:
        details = task.get("details") or {}
        reached = int(details.get("goals_reached") or 0)
        if reached and task.get("ended_s") is not None:
            goals += reached
            goal_time += float(task["ended_s"]) - float(task.get("started_s") or 0.0)
        if str(task.get("kind", "")).replace("_", "").lower().startswith("bringme"):
            bring += 1
            bring_ok += bool(task.get("success"))
    if goals:
        row["time_per_goal_s"] = round(goal_time / goals, 3)
    if bring:
        row["bringme_success"] = bring_ok / bring
    levels = ((report.get("arm") or {}).get("levels")) or {}
    for level, block in sorted(levels.items(), key=lambda kv: str(kv[0])):
        if isinstance(block, Mapping) and block.get("success_rate") is not None:
            row[f"arm_success_L{level}"] = block["success_rate"]
    return row


# --- statistics ----------------------------------------------------------------------------


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a binomial rate (95 % by default)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


METRICS = ("localization_mean_m", "localization_max_m", "collisions", "time_per_goal_s",
           "bringme_success", "distance_m", "sim_time_s", "wall_time_s")


def aggregate(rows: Sequence[Mapping[str, Any]], *, duration: float | None = None,
              data_dir: Path | None = None) -> dict[str, Any]:
    """Per scenario: rate, interval, metric statistics, failing seeds with their commands."""
    result: dict[str, Any] = {}
    for scenario in dict.fromkeys(row["scenario"] for row in rows):
        mine = sorted((r for r in rows if r["scenario"] == scenario), key=lambda r: r["seed"])
        ok = sum(bool(r["success"]) for r in mine)
        low, high = wilson(ok, len(mine))
        names = [m for m in METRICS if any(m in r for r in mine)]
        names += sorted({k for r in mine for k in r if k.startswith("arm_success_L")})
        stats = {}
        for metric in names:
            values = np.array([float(r[metric]) for r in mine if r.get(metric) is not None])
            if len(values):
                stats[metric] = {"n": len(values), "mean": float(values.mean()),
                                 "p95": float(np.percentile(values, 95)),
                                 "max": float(values.max())}
        failing = [
            {"seed": r["seed"], "reason": r["reason"],
             "command": reproduce(scenario, r["seed"], duration, data_dir)}
            for r in mine if not r["success"]
        ]
        result[scenario] = {"name": mine[0]["name"], "runs": len(mine), "successes": ok,
                            "success_rate": ok / len(mine), "ci95": [low, high],
                            "metrics": stats, "failing": failing}
    return result


def reproduce(scenario: str, seed: int, duration: float | None, data_dir: Path | None) -> str:
    parts = ["python -m robocog run", scenario, f"--seed {seed}"]
    if duration is not None:
        parts.append(f"--duration {duration:g}")
    if data_dir is not None:
        parts.append(f"--data-dir {data_dir}")
    return " ".join(parts)


def format_table(summary: Mapping[str, Any]) -> str:
    lines: list[str] = []
    for scenario, block in summary.items():
        low, high = block["ci95"]
        lines.append(
            f"{block['name']} ({scenario}): {block['successes']}/{block['runs']} succeeded, "
            f"{100 * block['success_rate']:.1f} % (95 % CI {100 * low:.1f}-{100 * high:.1f} %)"
        )
        if block["metrics"]:
            lines.append(f"  {'':24s} {'mean':>10s} {'p95':>10s} {'max':>10s} {'n':>5s}")
            for metric, s in block["metrics"].items():
                lines.append(f"  {metric:24s} {s['mean']:10.4g} {s['p95']:10.4g} "
                             f"{s['max']:10.4g} {s['n']:5d}")
        if block["failing"]:
            lines.append("  failing seeds:")
            for fail in block["failing"]:
                lines.append(f"    seed {fail['seed']}: {fail['reason']}")
                lines.append(f"      {fail['command']}")
        lines.append("")
    return "\n".join(lines)


# --- execution -----------------------------------------------------------------------------


@dataclass
class Job:
    scenario: str
    seed: int


class Progress:
    """A progress bar on stderr (one line per run when stderr is not a terminal, or JSON)."""

    def __init__(self, total: int, *, json_events: bool, quiet: bool):
        self.total, self.done, self.failed = total, 0, 0
        self.json_events, self.quiet = json_events, quiet
        self.tty = sys.stderr.isatty() and not json_events
        self.started = time.perf_counter()

    def update(self, row: Mapping[str, Any]) -> None:
        self.done += 1
        self.failed += not row["success"]
        if self.quiet:
            return
        elapsed = time.perf_counter() - self.started
        if self.json_events:
            from robocog.stdio import json_line

            print(json_line("sweep_progress", done=self.done, total=self.total,
                            failed=self.failed, elapsed_s=round(elapsed, 2),
                            scenario=row["name"], seed=row["seed"], success=row["success"]),
                  file=sys.stderr, flush=True)
            return
        width = 30
        filled = round(width * self.done / self.total)
        line = (f"sweep [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total}  "
                f"failed {self.failed}  {elapsed:6.1f} s  (last: {row['name']} seed {row['seed']}"
                f" {'ok' if row['success'] else 'FAILED'})")
        sys.stderr.write(("\r" + line) if self.tty else (line + "\n"))
        sys.stderr.flush()

    def finish(self) -> None:
        if self.tty and self.done and not self.quiet:
            sys.stderr.write("\n")
            sys.stderr.flush()


def stored_files(data_dir: Path) -> dict[str, bytes]:
    """The roadmaps and arm grids in ``data_dir``, read once (each run gets a copy)."""
    files: dict[str, bytes] = {}
    if data_dir.is_dir():
        for pattern in STORED_PATTERNS:
            for path in sorted(data_dir.glob(pattern)):
                files[path.name] = path.read_bytes()
    return files


def run_local(jobs: Iterable[Job], workers: int, stored: Mapping[str, bytes],
              duration: float | None, out: str | None,
              on_done: Callable[[dict[str, Any]], None]) -> list[dict[str, Any]]:
    """A process pool whose workers each serve one run (``max_tasks_per_child=1``)."""
    import multiprocessing

    rows: list[dict[str, Any]] = []
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                             max_tasks_per_child=1) as pool:
        pending = {pool.submit(run_one, j.scenario, j.seed, stored, duration, out)
                   for j in jobs}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                row = future.result()
                rows.append(row)
                on_done(row)
    return rows


def run_ray(jobs: Iterable[Job], address: str, stored: Mapping[str, bytes],
            duration: float | None, out: str | None,
            on_done: Callable[[dict[str, Any]], None]) -> list[dict[str, Any]]:
    """Ray tasks, one worker process per run (``max_calls=1``); results come back as rows.

    With ``--out`` the reports and logs are written by the workers, so on a multi-machine
    cluster ``--out`` must be a shared folder; sweep.json and sweep.csv are the driver's.
    """
    try:
        import ray
    except ImportError:
        raise SweepError("--ray needs Ray: pip install 'robocog[cluster]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address or None, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR",
                 runtime_env={"env_vars": {"PYTHONPATH": os.environ.get("PYTHONPATH", "")}})
    try:
        remote = ray.remote(num_cpus=1, max_calls=1)(run_one)
        stored_ref = ray.put(dict(stored))
        refs = [remote.remote(j.scenario, j.seed, stored_ref, duration, out) for j in jobs]
        rows: list[dict[str, Any]] = []
        while refs:
            ready, refs = ray.wait(refs, num_returns=1)
            row = ray.get(ready[0])
            rows.append(row)
            on_done(row)
        return rows
    finally:
        if started_here:
            ray.shutdown()


def sweep_command(args: argparse.Namespace) -> int:
    from robocog.navigation.roadmap_store import default_data_dir
    from robocog.scenario import load_scenario

    scenarios = [str(path.resolve()) for path in args.scenarios]
    for path in args.scenarios:
        load_scenario(path)  # a bad file stops the sweep before anything runs (exit 2)
    out = args.out
    if out is not None:
        if (out / "sweep.json").exists():
            print(f"robocog: {out}: already holds a sweep.json; pick another --out",
                  file=sys.stderr)
            return EXIT_BAD_INPUT
        (out / "runs").mkdir(parents=True, exist_ok=True)
    stored = stored_files(args.data_dir or default_data_dir())
    jobs = [Job(s, seed) for s in scenarios for seed in args.seeds]
    workers = args.workers or os.cpu_count() or 1
    progress = Progress(len(jobs), json_events=args.log_json, quiet=args.quiet)
    started = time.perf_counter()
    out_text = None if out is None else str(out.resolve())
    try:
        if args.ray is not None:
            rows = run_ray(jobs, args.ray, stored, args.duration, out_text, progress.update)
        else:
            rows = run_local(jobs, workers, stored, args.duration, out_text, progress.update)
    except SweepError as exc:
        print(f"robocog: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        progress.finish()
    wall = time.perf_counter() - started
    rows.sort(key=lambda r: (scenarios.index(r["scenario"]), r["seed"]))
    summary = aggregate(rows, duration=args.duration, data_dir=args.data_dir)
    backend = "ray" if args.ray is not None else f"local pool of {workers}"
    print(format_table(summary), end="")
    print(f"{len(rows)} runs in {wall:.1f} s wall ({backend})")
    if out is not None:
        write_outputs(out, summary, rows, wall=wall, backend=backend, seeds=args.seeds)
        print(f"results: {out / 'sweep.json'}, {out / 'sweep.csv'}")
    return EXIT_OK if all(r["success"] for r in rows) else EXIT_FAILED


def write_outputs(out: Path, summary: Mapping[str, Any], rows: Sequence[Mapping[str, Any]], *,
                  wall: float, backend: str, seeds: Sequence[int]) -> None:
    from robocog.report import write_json_atomic

    write_json_atomic(out / "sweep.json", {"wall_time_s": round(wall, 3), "backend": backend,
                                           "seeds": list(seeds), "scenarios": summary,
                                           "runs": list(rows)})
    columns = ["name", "scenario", "seed", "success", "reason"]
    columns += sorted({k for r in rows for k in r} - set(columns))
    with open(out / "sweep.csv", "w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k, "") for k in columns})
