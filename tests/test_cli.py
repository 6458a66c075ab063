"""The CLI as a Unix tool: results on stdout, logs on stderr, JSON logs, exit codes, and
benchmarks that leave the user's data directory alone. Each test runs ``python -m robocog``
as a user would, in a child process with the repository on its path."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ROOT / "scenarios" / "smoke.toml"


def robocog(*args: str, cwd: Path, env: dict[str, str] | None = None,
            timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    environment = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run([sys.executable, "-m", "robocog", *args], cwd=cwd, env=environment,
                          capture_output=True, text=True, timeout=timeout)


def test_log_json_makes_every_stderr_line_json_and_the_verdict_goes_to_stdout(
        tmp_path: Path) -> None:
    # python -m robocog run scenarios/smoke.toml --log-json 2>err.jsonl >out.txt
    err, out = tmp_path / "err.jsonl", tmp_path / "out.txt"
    with open(err, "w") as stderr, open(out, "w") as stdout:
        status = subprocess.run(
            [sys.executable, "-m", "robocog", "run", str(SMOKE), "--log-json"], cwd=tmp_path,
            env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=stdout, stderr=stderr,
            timeout=300).returncode
    assert status == 0
    lines = err.read_text().splitlines()
    events = [json.loads(line) for line in lines]  # every line parses, or this raises
    assert all(isinstance(e, dict) and "event" in e for e in events)
    names = [e["event"] for e in events]
    assert "run_started" in names and "run_finished" in names and "progress" in names
    assert any("pybullet build time" in e.get("text", "") for e in events)  # the C banner
    assert out.read_text().startswith("robocog: smoke succeeded: ")
    assert len(out.read_text().splitlines()) == 1


def test_quiet_silences_the_banner_and_a_failed_run_exits_1_with_its_verdict(
        tmp_path: Path) -> None:
    result = robocog("run", str(SMOKE), "--quiet", "--duration", "2", cwd=tmp_path)
    assert result.returncode == 1
    assert "pybullet build time" not in result.stderr + result.stdout
    assert result.stdout.startswith("robocog: smoke FAILED: ")
    assert "t=" not in result.stderr  # no progress line either


def test_gui_without_a_display_is_a_usage_error_in_one_line(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT)
    result = subprocess.run([sys.executable, "-m", "robocog", "run", str(SMOKE), "--gui"],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1
    assert "--gui needs a display" in result.stderr


def test_a_bad_scenario_and_bad_usage_exit_2(tmp_path: Path) -> None:
    missing = robocog("run", str(tmp_path / "nope.toml"), "--log-json", cwd=tmp_path)
    assert missing.returncode == 2
    (line,) = missing.stderr.splitlines()
    assert "nope.toml" in json.loads(line)["message"]
    usage = robocog("run", "--log-json", cwd=tmp_path)
    assert usage.returncode == 2
    assert all(json.loads(line) for line in usage.stderr.splitlines())


def test_bench_localization_leaves_the_data_directory_untouched(tmp_path: Path) -> None:
    home = tmp_path / "xdg"
    data = home / "robocog"
    data.mkdir(parents=True)
    (data / "keep.txt").write_text("mine")
    before = sorted(p.name for p in data.iterdir())
    result = robocog("bench", "localization", "--seconds", "4", cwd=tmp_path,
                     env={"XDG_DATA_HOME": str(home)}, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "CGR with" in result.stdout
    assert sorted(p.name for p in data.iterdir()) == before
    assert (data / "keep.txt").read_text() == "mine"
    # told otherwise, it learns there: the check above can see a roadmap appear
    result = robocog("bench", "localization", "--seconds", "4", "--data-dir", str(data),
                     cwd=tmp_path, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert any(p.name.startswith("roadmap-") for p in data.iterdir())
