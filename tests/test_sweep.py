"""``python -m robocog sweep``: seeds in parallel processes (a local pool, or Ray tasks), the
per-scenario table with a Wilson interval, failing seeds with their commands, the files."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from robocog.sweep import aggregate, parse_seeds, summarize, wilson

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "smoke.toml"


def sweep(*args: str, cwd: Path, env: dict[str, str] | None = None
          ) -> subprocess.CompletedProcess[str]:
    environment = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run([sys.executable, "-m", "robocog", "sweep", *args], cwd=cwd,
                          env=environment, capture_output=True, text=True, timeout=900)


def test_seeds_parse_as_ranges_lists_and_single_seeds() -> None:
    assert parse_seeds("0:20") == list(range(20))
    assert parse_seeds("7") == [7]
    assert parse_seeds("1,4,9") == [1, 4, 9]


def test_the_wilson_interval_matches_its_textbook_values() -> None:
    low, high = wilson(20, 20)
    assert low == pytest.approx(0.8389, abs=1e-4) and high == 1.0
    low, high = wilson(0, 20)
    assert low == 0.0 and high == pytest.approx(0.1611, abs=1e-4)
    low, high = wilson(10, 20)
    assert (low, high) == pytest.approx((0.2993, 0.7007), abs=1e-4)


def test_a_report_is_summarized_into_the_key_numbers() -> None:
    report = {
        "success": False, "reason": "task 1 failed", "sim_time_s": 50.0, "wall_time_s": 9.0,
        "distance_m": 12.0, "collisions": 1,
        "localization": {"mean_m": 0.01, "max_m": 0.05},
        "tasks": [{"kind": "tour", "success": True, "started_s": 10.0, "ended_s": 40.0,
                   "details": {"goals_reached": 3}},
                  {"kind": "bring_me", "success": False, "started_s": 40.0, "ended_s": 50.0}],
        "arm": {"levels": {"1": {"success_rate": 1.0}, "2": {"success_rate": 0.9}}},
    }
    row = summarize(report)
    assert row["time_per_goal_s"] == 10.0
    assert row["bringme_success"] == 0.0
    assert row["arm_success_L1"] == 1.0 and row["arm_success_L2"] == 0.9
    assert row["localization_max_m"] == 0.05 and row["collisions"] == 1
    rows = [{**row, "scenario": "s.toml", "name": "s", "seed": 3},
            {**row, "success": True, "scenario": "s.toml", "name": "s", "seed": 1}]
    block = aggregate(rows, duration=20.0)["s.toml"]
    assert block["successes"] == 1 and block["runs"] == 2
    assert block["failing"] == [{"seed": 3, "reason": "task 1 failed",
                                 "command": "python -m robocog run s.toml --seed 3 --duration 20"}]
    assert block["metrics"]["collisions"]["max"] == 1.0


def test_a_local_sweep_runs_each_seed_in_its_own_process_and_writes_its_files(
        tmp_path: Path) -> None:
    home = tmp_path / "xdg"
    result = sweep(str(SMOKE), "--seeds", "0:2", "--workers", "2", "--out", str(tmp_path / "o"),
                   cwd=tmp_path, env={"XDG_DATA_HOME": str(home)})
    assert result.returncode == 0, result.stderr[-3000:]
    assert "smoke (" in result.stdout and "2/2 succeeded" in result.stdout
    assert "95 % CI" in result.stdout and "localization_max_m" in result.stdout
    assert "sweep [" in result.stderr  # the progress bar is on stderr
    data = json.loads((tmp_path / "o" / "sweep.json").read_text())
    runs = data["runs"]
    assert [r["seed"] for r in runs] == [0, 1]
    assert len({r["pid"] for r in runs}) == 2  # one process per run
    with open(tmp_path / "o" / "sweep.csv") as stream:
        assert [row["seed"] for row in csv.DictReader(stream)] == ["0", "1"]
    assert (tmp_path / "o" / "runs" / "smoke-seed1.json").exists()
    assert not home.exists() or not any(home.rglob("*"))  # the data directory is not touched
    again = sweep(str(SMOKE), "--seeds", "0:1", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert again.returncode == 2 and "already holds a sweep.json" in again.stderr


@pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                    reason="ray is not installed (pip install -e '.[cluster]')")
def test_a_ray_sweep_on_a_local_instance_reports_failing_seeds_with_their_command(
        tmp_path: Path) -> None:
    result = sweep(str(SMOKE), "--seeds", "0:2", "--ray", "--duration", "2", cwd=tmp_path,
                   env={"RAY_ADDRESS": ""})
    assert result.returncode == 1, result.stderr[-3000:]
    assert "0/2 succeeded" in result.stdout
    assert "ray" in result.stdout.splitlines()[-1]
    for seed in (0, 1):
        assert f"python -m robocog run {SMOKE} --seed {seed} --duration 2" in result.stdout
