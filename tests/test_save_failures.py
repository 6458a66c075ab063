"""A roadmap that cannot be saved is a failed run, unless the scenario says learning is
optional: the report says so and the CLI exits 1 with one line naming the file and the error.

The failing disk is simulated by making the store's save raise the OS error a read-only
folder gives (the suite runs as root, for whom permissions do not fail): the first save,
of the freshly built roadmap, works; the saves of what the run learned do not.
"""

from __future__ import annotations

import asyncio
import errno
from pathlib import Path
from typing import Any

import pytest

from robocog.__main__ import main
from robocog.app import RunOptions, run_loaded
from robocog.navigation.roadmap_store import RoadmapStore
from robocog.scenario import bundled_scenarios_dir, load_scenario

ISLAND = bundled_scenarios_dir() / "prm_island.toml"


@pytest.fixture
def read_only_after_build(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    original = RoadmapStore.save
    calls = [0]

    def save(self: RoadmapStore, graph: Any) -> None:
        calls[0] += 1
        if calls[0] > 1:
            raise OSError(errno.EROFS, "Read-only file system", str(self.path) + ".tmp")
        original(self, graph)

    monkeypatch.setattr(RoadmapStore, "save", save)
    return calls


def test_an_unsaved_roadmap_fails_the_run_and_the_cli_says_which_file(
    read_only_after_build: list[int], tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    report = tmp_path / "report.json"
    status = main(["run", str(ISLAND), "--quiet", "--data-dir", str(tmp_path),
                   "--report", str(report)])
    out = capfd.readouterr().out  # the verdict line is the CLI's result: stdout
    assert read_only_after_build[0] > 1
    assert status == 1
    (line,) = [line for line in out.splitlines() if line.startswith("robocog:")]
    assert "could not save the roadmap" in line and str(tmp_path) in line
    assert "Read-only file system (EROFS)" in line
    import json

    written = json.loads(report.read_text())
    assert written["success"] is False
    assert written["save_failures"][0]["what"] == "roadmap"
    assert {"name": "learning_saved", "value": 1, "max": 0, "ok": False} in written["checks"]


def test_an_unsaved_roadmap_is_reported_but_passes_when_learning_is_optional(
    read_only_after_build: list[int], tmp_path: Path
) -> None:
    scenario = load_scenario(ISLAND)
    scenario = scenario.model_copy(
        update={"planner": scenario.planner.model_copy(update={"learning_optional": True})}
    )
    output = asyncio.run(run_loaded(scenario, ISLAND, RunOptions(data_dir=tmp_path)))
    assert output.report["success"], output.report["reason"]
    (failure,) = output.report["save_failures"]
    assert failure["optional"] and "EROFS" in failure["error"]
