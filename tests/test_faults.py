"""Injected faults: the schema refuses bad ones, the schedule and the runtime apply them, and
the bundled fault scenarios are survived (each run once, headless, at --speed max)."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest

from actors.runtime import Actor, ActorContext, Runtime, SimClock
from blackboard import Blackboard
from robocog.app import RunOptions, run_loaded, run_scenario
from robocog.scenario import ScenarioError, bundled_scenarios_dir, load_scenario, parse_scenario
from sim.faults import FaultSchedule

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = bundled_scenarios_dir()
BASE = {
    "name": "t",
    "duration_s": 30,
    "map": {"segments": [[0, 0, 6, 0], [6, 0, 6, 4], [6, 4, 0, 4], [0, 4, 0, 0]]},
    "robot": {"start": [1.0, 1.0, 0.0]},
    "tasks": [{"kind": "idle", "duration_s": 1.0}],
}


def _with_faults(*faults: dict) -> dict:
    return {**BASE, "faults": list(faults)}


# -- the schema -------------------------------------------------------------------------------


def test_every_fault_kind_of_the_issue_loads() -> None:
    scenario = parse_scenario(
        _with_faults(
            {"kind": "kidnap", "at_s": 4, "to": [4.0, 2.0, 1.57]},
            {"kind": "laser_dropout", "at_s": 5, "duration_s": 2.0},
            {"kind": "laser_freeze", "at_s": 6, "duration_s": 2.0},
            {"kind": "camera_blackout", "at_s": 7, "duration_s": 2.0},
            {"kind": "odometry_slip", "at_s": 8, "duration_s": 5.0, "scale": 1.5},
            {"kind": "actor_crash", "at_s": 9, "actor": "planner"},
        )
    )
    assert [fault.kind for fault in scenario.faults] == [
        "kidnap", "laser_dropout", "laser_freeze", "camera_blackout", "odometry_slip",
        "actor_crash",
    ]


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ({"kind": "kidnap", "at_s": 4, "to": [4.0, 2.0, 0.0], "speed": 1}, "faults[0].speed: unknown key"),
        ({"kind": "earthquake", "at_s": 4}, "faults[0].kind: unknown fault kind 'earthquake'"),
        ({"kind": "laser_dropout", "at_s": 4}, "faults[0].duration_s: required key is missing"),
        ({"kind": "kidnap", "at_s": 4, "to": [0.1, 2.0, 0.0]}, "faults[0].to (0.1, 2.0) is"),
        ({"kind": "laser_freeze", "at_s": 40, "duration_s": 1}, "faults[0].at_s 40 s is not before"),
        ({"kind": "odometry_slip", "at_s": 4, "duration_s": 1, "scale": 0}, "faults[0].scale"),
    ],
)
def test_a_bad_fault_is_refused_naming_its_key(fault: dict, message: str) -> None:
    with pytest.raises(ScenarioError) as error:
        parse_scenario(_with_faults(fault), "f.toml")
    assert message in str(error.value)


def test_a_crash_of_an_actor_the_run_does_not_have_exits_2_before_any_work(tmp_path: Path) -> None:
    text = (SCENARIOS / "faults_sensors.toml").read_text().replace(
        'actor = "planner"', 'actor = "plannr"'
    )
    scenario = tmp_path / "s.toml"
    scenario.write_text(text)
    report, trace = tmp_path / "r.json", tmp_path / "t.jsonl"
    done = subprocess.run(
        [sys.executable, "-m", "robocog", "run", str(scenario), "--quiet",
         "--report", str(report), "--trace", str(trace), "--data-dir", str(tmp_path / "d")],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False,
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert "faults[2].actor: no actor named 'plannr'" in lines[-1]
    assert "Traceback" not in done.stderr
    assert not report.exists() and not trace.exists()


# -- the schedule and the runtime -------------------------------------------------------------


def test_the_schedule_says_what_is_wrong_when() -> None:
    scenario = parse_scenario(
        _with_faults(
            {"kind": "kidnap", "at_s": 4, "to": [4.0, 2.0, 1.0]},
            {"kind": "laser_dropout", "at_s": 5, "duration_s": 1.0},
            {"kind": "laser_freeze", "at_s": 7, "duration_s": 1.0},
            {"kind": "odometry_slip", "at_s": 8, "duration_s": 2.0, "scale": 1.5},
        )
    )
    schedule = FaultSchedule(scenario.faults)
    assert schedule.kidnap_due(3.9, True) is None
    assert schedule.kidnap_due(4.05, False) is None  # waits for a laser instant
    assert schedule.kidnap_due(4.1, True).tolist() == [4.0, 2.0, 1.0]
    assert schedule.kidnap_due(4.2, True) is None  # once
    assert [schedule.laser_mode(t) for t in (4.9, 5.0, 5.99, 6.0, 7.5)] == [
        "ok", "dropout", "dropout", "ok", "freeze",
    ]
    assert [schedule.odometry_scale(t) for t in (7.9, 8.0, 10.0)] == [1.0, 1.5, 1.0]


class _Stepper(Actor):
    name, rate_hz = "stepper", 10.0

    def __init__(self) -> None:
        self.setups: list[float] = []
        self.steps: list[float] = []

    def setup(self, ctx: ActorContext) -> None:
        self.setups.append(ctx.now)

    def step(self, ctx: ActorContext) -> None:
        self.steps.append(ctx.now)


async def test_the_runtime_injects_a_crash_the_supervisor_restarts_from() -> None:
    bb = Blackboard()
    actor = _Stepper()
    runtime = Runtime(bb, [actor], SimClock(100.0), backoff_s=0.1)
    runtime.inject_crash("stepper", 0.5)
    with pytest.raises(KeyError):
        runtime.inject_crash("nobody", 0.5)
    events = bb.queue(["actor_failed", "actor_restarted"])
    result = await runtime.run(1.0)
    assert result.stats["stepper"]["restarts"] == 1
    assert "InjectedCrash" in result.stats["stepper"]["last_error"]
    assert 0.5 not in actor.steps and 0.4 in actor.steps  # the step at 0.5 s raised
    assert len(actor.setups) == 2 and actor.setups[1] == pytest.approx(0.6)
    assert [event.type for event in events.drain()] == ["actor_failed", "actor_restarted"]


# -- the bundled fault scenarios --------------------------------------------------------------


@pytest.fixture(scope="module")
def fault_reports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    data = tmp_path_factory.mktemp("data")
    reports = {}
    for name in ("faults_kidnap", "faults_sensors", "faults_wrong_room", "faults_camera"):
        output = asyncio.run(run_scenario(SCENARIOS / f"{name}.toml", RunOptions(data_dir=data)))
        reports[name] = output.report
    return reports


def test_every_bundled_fault_scenario_passes_and_is_never_confidently_wrong(
    fault_reports: dict[str, dict],
) -> None:
    for name, report in fault_reports.items():
        assert report["success"], (name, report["reason"])
        assert report["localization"]["confident_wrong_s"] == 0.0, name
        assert report["collisions"] == 0, name


def test_a_kidnapped_robot_is_lost_then_relocalized_and_reaches_every_goal(
    fault_reports: dict[str, dict],
) -> None:
    report = fault_reports["faults_kidnap"]
    (kidnap,) = report["faults"]
    assert kidnap["detected_s"] - kidnap["at_s"] <= 3.0
    assert kidnap["recovered_s"] - kidnap["at_s"] <= 20.0
    assert kidnap["moved_m"] < 0.5
    assert report["events"]["goal_reached"] == len(load_scenario(
        SCENARIOS / "faults_kidnap.toml").tasks[0].goals)


def test_sensor_faults_stop_the_base_in_time_and_a_crashed_planner_resumes_its_goal(
    fault_reports: dict[str, dict],
) -> None:
    faults = {fault["kind"]: fault for fault in fault_reports["faults_sensors"]["faults"]}
    for kind in ("laser_dropout", "laser_freeze"):
        assert faults[kind]["stop_delay_s"] <= 0.1
        assert faults[kind]["recovered_s"] >= faults[kind]["at_s"] + faults[kind]["duration_s"]
    assert faults["odometry_slip"]["max_error_m"] < 0.1
    assert faults["actor_crash"]["recovered_s"] is not None
    assert fault_reports["faults_sensors"]["actors"]["planner"]["restarts"] == 1


def test_a_belief_in_the_wrong_room_is_not_believed(fault_reports: dict[str, dict]) -> None:
    localization = fault_reports["faults_wrong_room"]["localization"]
    assert localization["first_fix_s"] <= 20.0
    assert localization["moved_before_fix_m"] < 0.5
    assert fault_reports["faults_wrong_room"]["localizer"]["global_fixes"] >= 1


def test_a_camera_blackout_during_a_reach_makes_the_arm_wait_and_retry(
    fault_reports: dict[str, dict],
) -> None:
    report = fault_reports["faults_camera"]
    (blackout,) = report["faults"]
    assert blackout["detected_s"] is not None  # the arm saw a black image ...
    assert blackout["recovered_s"] >= blackout["at_s"] + blackout["duration_s"]  # ... and waited
    assert report["events"]["arm_camera_blind"] == 1
    assert report["tasks"][0]["success"]


async def test_in_a_symmetric_room_the_localizer_stays_lost_rather_than_guess(tmp_path: Path) -> None:
    # A plain 6 x 4 m room seen from near its middle: every pose has a twin turned by pi.
    # Told nothing (initial_std covers the room), the localizer searches the whole map and
    # must stay unsure: never tracking, so never confidently wrong.
    scenario = parse_scenario(
        {
            **BASE,
            "duration_s": 12,
            "robot": {"start": [2.2, 1.6, 0.3], "belief": [3.0, 2.0, 0.0]},
            "localization": {"initial_std": [3.0, 2.0, 3.0]},
            "tasks": [{"kind": "idle", "duration_s": 10.0}],
        }
    )
    output = await run_loaded(scenario, SCENARIOS / "symmetric.toml", RunOptions(data_dir=tmp_path))
    report = output.report
    assert report["localization"]["confident_s"] == 0.0
    assert report["localization"]["confident_wrong_s"] == 0.0
    assert report["localizer"]["global_searches"] >= 5
    assert report["localizer"]["global_fixes"] == 0
