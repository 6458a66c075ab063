"""Processes that die cleanly and files that survive: SIGKILL mid-save, SIGTERM / SIGINT mid-run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from actors.planner import planning_collision
from robocog.atomic import remove_stale_temps
from robocog.navigation.freespace import build_prm, load_graph, save_graph
from robocog.scenario import bundled_scenarios_dir, load_scenario

ROOT = Path(__file__).resolve().parent.parent
KIDNAP = bundled_scenarios_dir() / "faults_kidnap.toml"


def test_a_roadmap_save_killed_at_random_moments_always_leaves_a_file_that_loads(
    tmp_path: Path,
) -> None:
    collision = planning_collision(load_scenario(KIDNAP).knowledge())
    small = build_prm(collision, 200, np.random.default_rng(1))
    large = build_prm(collision, 1200, np.random.default_rng(2))
    path = tmp_path / "roadmap.graphml"
    save_graph(small, path, collision.map_key)
    rng = np.random.default_rng(0)
    sizes = set()
    for _ in range(20):
        pid = os.fork()
        if pid == 0:  # the writer: save the two roadmaps in turn until killed
            try:
                while True:
                    save_graph(large, path, collision.map_key)
                    save_graph(small, path, collision.map_key)
            finally:
                os._exit(0)
        time.sleep(float(rng.uniform(0.01, 0.4)))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        graph = load_graph(path, collision.map_key)  # raises if the file does not load
        sizes.add(graph.number_of_nodes())
    assert sizes <= {small.number_of_nodes(), large.number_of_nodes()}
    # The next start removes what killed writers left behind (their process is gone) and
    # leaves a live writer's temporary file alone; the roadmap still loads.
    (tmp_path / f".roadmap.graphml.{pid}.abc123.tmp").write_text("half a roadmap")
    live = tmp_path / f".roadmap.graphml.{os.getpid()}.def456.tmp"
    live.write_text("being written")
    remove_stale_temps(path)
    assert list(tmp_path.glob(".roadmap.graphml.*.tmp")) == [live]
    assert load_graph(path, collision.map_key).number_of_nodes() in sizes


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_during_a_run_writes_the_report_and_keeps_the_roadmap(
    tmp_path: Path, signum: int, code: int
) -> None:
    data, report = tmp_path / "data", tmp_path / "r.json"
    process = subprocess.Popen(
        [sys.executable, "-m", "robocog", "run", str(KIDNAP), "--speed", "realtime", "--quiet",
         "--report", str(report), "--data-dir", str(data)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + 90.0
        while not list(data.glob("roadmap-*.graphml")) and time.monotonic() < deadline:
            assert process.poll() is None, process.communicate()[1][-2000:]
            time.sleep(0.2)
        time.sleep(2.0)  # the robot is on its way
        process.send_signal(signum)
        sent = time.monotonic()
        _, stderr = process.communicate(timeout=30)
        stopped_s = time.monotonic() - sent
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == code, stderr[-2000:]
    assert "Traceback" not in stderr
    assert stopped_s < 10.0  # 2 s asked; slack for the shared test machine's load
    written = json.loads(report.read_text())
    assert written["success"] is False and written["reason"] == "interrupted"
    (roadmap,) = data.glob("roadmap-*.graphml")
    collision = planning_collision(load_scenario(KIDNAP).knowledge())
    assert load_graph(roadmap, collision.map_key).number_of_nodes() > 0
    assert list(data.glob(".*.tmp")) == []


def test_a_signal_as_the_run_starts_still_exits_143_with_an_interrupted_report(
    tmp_path: Path,
) -> None:
    report = tmp_path / "r.json"
    process = subprocess.Popen(
        [sys.executable, "-m", "robocog", "run", str(KIDNAP), "--speed", "realtime",
         "--report", str(report), "--data-dir", str(tmp_path / "data")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert process.stderr is not None
        for line in process.stderr:  # signal the moment the run is assembled
            if "run_started" in line:
                break
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 143, stderr[-2000:]
    assert "Traceback" not in stderr
    written = json.loads(report.read_text())
    assert written["success"] is False and written["reason"] == "interrupted"
