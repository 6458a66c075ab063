"""Command line: ``python -m robocog run SCENARIO [options]``, ``sweep``, ``bench``, ``armgrid``.

It behaves like a Unix tool: results (the verdict line, the page/token line, the sweep's
table) go to stdout, logs and progress to stderr; ``--log-json`` makes every stderr line a
JSON object (pybullet's native output included, see ``robocog/stdio.py``). Exit status: 0
success, 1 the run (or a run of the sweep) failed, 2 bad input or usage (a bad scenario file
names the file and the key in one line; ``--gui`` without a display).
SIGINT / SIGTERM stop a run cleanly (roadmap and arm grid saved, the report written with
``success = false, reason = "interrupted"``) and exit with 130 / 143.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from pathlib import Path
from typing import NoReturn

import structlog

from robocog.preflight import (
    BadInput,
    check_asset,
    check_data_dir,
    check_output_file,
    non_negative_int,
    positive_finite,
)
from robocog.scenario import ScenarioError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class Interrupted(BaseException):
    """SIGINT / SIGTERM outside the run loop (the run itself stops cleanly on its own)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _interrupt(signum: int, _frame: object) -> None:
    raise Interrupted(signum)


def _write_interrupted_report(args: argparse.Namespace, signum: int) -> None:
    """A signal before the run began (or after it ended): the report still says so."""
    if args.report is None or (args.report.exists() and _report_is_from_now(args)):
        return
    from robocog.report import REPORT_VERSION, write_json_atomic

    try:
        write_json_atomic(
            args.report,
            {"report_version": REPORT_VERSION, "scenario": str(args.scenario), "success": False,
             "reason": "interrupted", "signal": signum, "sim_time_s": 0.0},
        )
    except OSError:
        pass


def _report_is_from_now(args: argparse.Namespace) -> bool:
    return args.report.stat().st_mtime >= args.started_wall




def _speed(text: str) -> float | None:
    if text == "max":
        return None
    if text == "realtime":
        return 1.0
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 'max', 'realtime' or a positive factor, got {text!r}"
        ) from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"speed factor must be positive and finite, got {text!r}")
    return value


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, e.g. 127.0.0.1:8080, got {text!r}")
    return host.strip("[]"), int(port)


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is one line (``robocog: error: ...``), or one JSON
    line under ``--log-json``; exit 2 either way."""

    json_errors = False

    def error(self, message: str) -> NoReturn:
        if self.json_errors:
            from robocog.stdio import json_line

            print(json_line("usage_error", "error", message=message, usage=self.format_usage()),
                  file=sys.stderr)
            raise SystemExit(EXIT_BAD_INPUT)
        print(f"robocog: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="robocog", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = commands.add_parser("run", help="run a scenario headless in pybullet")
    run.add_argument("scenario", type=Path, help="scenario TOML file")
    run.add_argument("--speed", type=_speed, default=None, metavar="max|realtime|FACTOR",
                     help="sim time per wall time (default: max)")
    run.add_argument("--seed", type=non_negative_int, default=None,
                     help="override the scenario's seed")
    run.add_argument("--report", type=Path, default=None, metavar="FILE",
                     help="write the JSON report here")
    run.add_argument("--trace", type=Path, default=None, metavar="FILE",
                     help="write one JSON line per evaluator tick here")
    run.add_argument("--duration", type=positive_finite, default=None, metavar="SECONDS",
                     help="override the scenario's sim-time limit")
    run.add_argument("--gui", action="store_true", help="open the pybullet GUI")
    run.add_argument("--http", type=_host_port, default=None, metavar="HOST:PORT",
                     help="serve the status/control endpoint and the live page here")
    run.add_argument("--token", default=None,
                     help="bearer token for control requests (default: $ROBOCOG_TOKEN, "
                          "else generated and printed)")
    run.add_argument("--quiet", action="store_true", help="no progress line, warnings only")
    run.add_argument("--log-json", action="store_true", help="structured logs as JSON lines")
    run.add_argument("--data-dir", type=Path, default=None, metavar="DIR",
                     help="where the base roadmap (one file per map) and the arm grid are kept "
                          "(default: $XDG_DATA_HOME/robocog or ~/.local/share/robocog)")
    run.add_argument("--trials", type=_positive_int, default=None, metavar="N",
                     help="arm_experiment: N trials per level instead of the scenario's")
    run.add_argument("--record", type=Path, default=None, metavar="FILE.mcap",
                     help="record the run for Foxglove (MCAP, stamped with sim time)")
    run.add_argument("--foxglove", type=_host_port, default=None, metavar="HOST:PORT",
                     help="serve the same channels live over the Foxglove WebSocket protocol")
    run.add_argument("--foxglove-public", action="store_true",
                     help="allow a non-loopback --foxglove address (that protocol has no token)")

    from robocog.sweep import add_sweep_parser

    add_sweep_parser(commands, _positive_int)

    bench = commands.add_parser("bench", help="print benchmark numbers")
    bench.add_argument("what",
                       choices=["runtime", "transform", "planning", "localization", "http",
                                "http-attacks", "soak", "scale"],
                       help="which benchmark")
    bench.add_argument("--scenario", type=Path, default=None)
    bench.add_argument("--seconds", type=positive_finite, default=None,
                       help="sim (runtime) or wall (realtime check) seconds to run")
    bench.add_argument("--data-dir", type=Path, default=None, metavar="DIR",
                       help="use (and change) the roadmaps here; default: a temporary folder, "
                            "so a benchmark changes nothing of yours")
    bench.add_argument("--hours", type=float, default=2.0,
                       help="soak: simulated hours of touring (default 2)")
    bench.add_argument("--tracemalloc", action="store_true",
                       help="soak: print the allocation sites that grew most per row (slow)")

    maps = commands.add_parser("map", help="ROS map_server maps")
    maps.add_argument("action", choices=["import"], help="summarise a map, write a scenario")
    maps.add_argument("file", type=Path, help="the map's YAML file")
    maps.add_argument("--out", type=Path, default=None, metavar="FILE.toml",
                      help="write a runnable scenario skeleton here (never overwritten)")
    maps.add_argument("--line-tolerance", type=float, default=None, metavar="METRES",
                      help="line extraction tolerance (default 0.03 m)")

    armgrid = commands.add_parser("armgrid", help="the arm's free-space grid G_A")
    armgrid.add_argument("action", choices=["build"], help="build the grid and save it")
    armgrid.add_argument("--data-dir", type=Path, default=None, metavar="DIR",
                         help="where to keep it (default: $XDG_DATA_HOME/robocog or "
                              "~/.local/share/robocog)")
    armgrid.add_argument("--resolution", type=float, default=None, metavar="METRES",
                         help="cell size (default: the scenario's, else 0.05)")
    armgrid.add_argument("--scenario", type=Path, default=None,
                         help="take the robot and the [arm.grid] box from this scenario")
    return parser


def _positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return int(text)


class _StderrLogger:
    """Writes each rendered event to whatever ``sys.stderr`` is at that moment.

    structlog's PrintLogger keeps the stream it was made with; under test runners that swap
    and close stderr, that stream goes stale.
    """

    def __init__(self, *args: object) -> None:
        pass

    def msg(self, message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    log = debug = info = warn = warning = error = err = critical = exception = fatal = msg


def configure_logging(*, json_logs: bool, quiet: bool) -> None:
    level = logging.WARNING if quiet else logging.INFO
    renderer = (
        structlog.processors.JSONRenderer()
        if json_logs
        else structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty())
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.dict_tracebacks if json_logs else structlog.dev.set_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(level),
        logger_factory=_StderrLogger,
        cache_logger_on_first_use=False,
    )


def _preflight(args: argparse.Namespace) -> None:
    """Everything that can be judged before the run: the scenario, its URDF, every output."""
    from robocog.navigation.roadmap_store import default_data_dir
    from robocog.scenario import load_scenario, resolve_asset

    scenario = load_scenario(args.scenario)
    check_asset(resolve_asset(args.scenario, scenario.robot.urdf), "robot.urdf", args.scenario)
    check_output_file(args.report, "--report")
    check_output_file(args.trace, "--trace")
    check_data_dir(args.data_dir or default_data_dir())


def _no_display() -> bool:
    """True where a GUI window cannot open (Linux/BSD without X11 or Wayland)."""
    if sys.platform == "darwin" or sys.platform.startswith("win"):
        return False
    return not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _run(args: argparse.Namespace) -> int:
    from robocog.app import ProgressLine, RunOptions, run_scenario

    _preflight(args)

    from web.port import check_token

    try:
        given = args.token if args.token is not None else os.environ.get("ROBOCOG_TOKEN")
        token = check_token(given)
    except ValueError as exc:
        print(f"robocog: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.gui and _no_display():
        print("robocog: --gui needs a display (DISPLAY is not set); run without --gui",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    progress = None if args.quiet else ProgressLine(json_events=args.log_json)
    options = RunOptions(
        speed=args.speed,
        seed=args.seed,
        report_path=args.report,
        trace_path=args.trace,
        gui=args.gui,
        duration_s=args.duration,
        progress=progress,
        http=args.http,
        token=token,
        data_dir=args.data_dir,
        trials=args.trials,
        record=args.record,
        foxglove=args.foxglove,
        foxglove_public=args.foxglove_public,
    )
    try:
        output = asyncio.run(run_scenario(args.scenario, options))
    finally:
        if progress is not None:
            progress.finish()
    report = output.report
    verdict = "succeeded" if report["success"] else "FAILED"
    print(
        f"robocog: {report['scenario']} {verdict}: {report['reason']} "
        f"(sim {report['sim_time_s']:.1f} s, wall {report['wall_time_s']:.1f} s, "
        f"distance {report['distance_m']:.2f} m, collisions {report['collisions']})",
        file=sys.stdout,
        flush=True,
    )
    if output.signal is not None:
        return 128 + output.signal  # 130 for SIGINT, 143 for SIGTERM
    return EXIT_OK if report["success"] else EXIT_FAILED


def _armgrid(args: argparse.Namespace) -> int:
    from robocog.arm.grid_store import build_command, grid_config
    from robocog.navigation.roadmap_store import default_data_dir
    from robocog.scenario import ArmGridSpec, bundled_scenarios_dir, load_scenario, resolve_asset

    spec, urdf = ArmGridSpec(), bundled_scenarios_dir() / "robots" / "ursus.urdf"
    if args.scenario is not None:
        scenario = load_scenario(args.scenario)
        spec, urdf = scenario.arm.grid, resolve_asset(args.scenario, scenario.robot.urdf)
    if args.resolution is not None:
        try:
            spec = ArmGridSpec.model_validate({**spec.model_dump(), "resolution": args.resolution})
        except ValueError:
            print(f"robocog: --resolution must be 0.01..0.5 m, got {args.resolution:g}",
                  file=sys.stderr)
            return EXIT_BAD_INPUT
    check_asset(urdf, "robot.urdf", args.scenario or urdf)
    check_data_dir(args.data_dir or default_data_dir())
    build_command(urdf, grid_config(spec), args.data_dir or default_data_dir(), sys.stderr)
    return EXIT_OK


def _map(args: argparse.Namespace) -> int:
    from robocog.map_import import import_map
    from robocog.mapping.ros_map import RosMapError

    tolerance = args.line_tolerance
    if tolerance is not None and not 0.005 <= tolerance <= 0.5:
        print(f"robocog: --line-tolerance must be 0.005..0.5 m, got {tolerance:g}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        import_map(args.file, args.out, tolerance, sys.stdout)
    except (RosMapError, FileExistsError) as exc:
        print(f"robocog: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_OK


def _bench(args: argparse.Namespace) -> int:
    from robocog import bench

    return bench.main(args)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    _Parser.json_errors = "--log-json" in argv
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # argparse printed usage and its error
        return int(exc.code or 0) if exc.code in (0, None) else EXIT_BAD_INPUT
    json_logs, quiet = getattr(args, "log_json", False), getattr(args, "quiet", False)
    configure_logging(json_logs=json_logs, quiet=quiet)
    if not (json_logs or quiet):
        return _dispatch(args)
    from robocog.stdio import NativeOutput

    with NativeOutput("json" if json_logs else "quiet"):
        return _dispatch(args)


def _fail(message: str, json_logs: bool) -> None:
    """The one-line error: plain, or as a JSON log line under --log-json."""
    if json_logs:
        from robocog.stdio import json_line

        print(json_line("error", "error", message=message), file=sys.stderr)
    else:
        print(f"robocog: {message}", file=sys.stderr)


def _dispatch(args: argparse.Namespace) -> int:
    json_logs = getattr(args, "log_json", False)
    try:
        if args.command == "run":
            import signal
            import time

            args.started_wall = time.time()
            for signum in (signal.SIGINT, signal.SIGTERM):  # the run loop installs its own
                signal.signal(signum, _interrupt)
            try:
                return _run(args)
            except (Interrupted, KeyboardInterrupt) as exc:
                signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
                _write_interrupted_report(args, int(signum))
                print("robocog: interrupted", file=sys.stderr)
                return 128 + int(signum)
        if args.command == "sweep":
            from robocog.sweep import sweep_command

            return sweep_command(args)
        if args.command == "armgrid":
            return _armgrid(args)
        if args.command == "map":
            return _map(args)
        return _bench(args)
    except (ScenarioError, BadInput) as exc:
        _fail(str(exc), json_logs)
        return EXIT_BAD_INPUT
    except Exception as exc:
        from robocog.recording import RecordingError
        from web.server import ServeError

        if isinstance(exc, (ServeError, RecordingError)):
            _fail(str(exc), json_logs)
            return EXIT_BAD_INPUT
        if json_logs:
            structlog.get_logger("robocog").exception("internal_error", error=repr(exc))
            return EXIT_FAILED
        raise


if __name__ == "__main__":
    sys.exit(main())
