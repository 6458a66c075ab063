"""The cost of ``--record``: one scenario run without and with the Foxglove recorder.

    python benchmarks/bench_record.py [--scenario FILE] [--seconds SIM_SECONDS]

Prints wall time and CPU time of both runs (CPU time, of the whole process and all its
threads, is the steadier number on a shared machine), the recorder's own step times, the
file size and its rate per simulated 10 minutes, and the bytes per topic. Each run gets a
fresh temporary data directory, so both build the same roadmap and plan the same way.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mcap.reader import make_reader  # noqa: E402

from robocog.app import RunOptions, run_scenario  # noqa: E402
from robocog.scenario import bundled_scenarios_dir  # noqa: E402


def one_run(scenario: Path, seconds: float | None, record: Path | None) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="robocog-bench-") as data:
        wall, cpu = time.perf_counter(), time.process_time()
        options = RunOptions(data_dir=Path(data), duration_s=seconds, record=record)
        report = asyncio.run(run_scenario(scenario, options)).report
        return {
            "wall_s": time.perf_counter() - wall,
            "cpu_s": time.process_time() - cpu,
            "sim_s": report["sim_time_s"],
            "success": report["success"],
            "recorder_p50_ms": report["actors"].get("recorder", {}).get("step_ms_p50", 0.0),
            "recorder_p99_ms": report["actors"].get("recorder", {}).get("step_ms_p99", 0.0),
        }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=Path,
                        default=bundled_scenarios_dir() / "apartment_tour.toml")
    parser.add_argument("--seconds", type=float, default=None,
                        help="sim-time limit (default: the whole scenario)")
    args = parser.parse_args(argv)
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    plain = one_run(args.scenario, args.seconds, None)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "run.mcap"
        recorded = one_run(args.scenario, args.seconds, path)
        size = path.stat().st_size
        per_topic: dict[str, list[int]] = collections.defaultdict(lambda: [0, 0])
        with open(path, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages():
                per_topic[channel.topic][0] += 1
                per_topic[channel.topic][1] += len(message.data)
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    for name, row in (("plain", plain), ("recorded", recorded)):
        print(f"{name:9s} sim {row['sim_s']:7.1f} s  wall {row['wall_s']:7.1f} s  "
              f"cpu {row['cpu_s']:7.1f} s  success {row['success']}")
    print(f"overhead: wall {100 * (recorded['wall_s'] / plain['wall_s'] - 1):+.1f} %, "
          f"cpu {100 * (recorded['cpu_s'] / plain['cpu_s'] - 1):+.1f} %; recorder step p50 "
          f"{recorded['recorder_p50_ms']:.3f} ms, p99 {recorded['recorder_p99_ms']:.3f} ms")
    rate = size / recorded["sim_s"] * 600.0
    print(f"file {size / 1e6:.1f} MB for {recorded['sim_s']:.0f} s sim = "
          f"{rate / 1e6:.1f} MB per simulated 10 min (compressed, images included)")
    images = per_topic.get("/camera/image", [0, 0])[1]  # JPEG: zstd barely shrinks it
    print(f"without camera images: about {(size - images) / recorded['sim_s'] * 600.0 / 1e6:.1f}"
          f" MB per simulated 10 min (images: {images / 1e6:.1f} MB in this run)")
    for topic, (count, nbytes) in sorted(per_topic.items()):
        print(f"  {topic:22s} {count:7d} messages {nbytes / 1e6:8.2f} MB (before compression)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
