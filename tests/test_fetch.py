"""Fetching (issue #10): the approach pose, the grasp check, a dropped cup, one bring trial."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest

from robocog.arm.fetch import (
    REACH_X,
    REACH_Y,
    Table,
    approach_pose,
    check_grasp,
    finger_gap,
    grasp_poses,
    holding,
    in_reach,
    to_base,
    tuck_pose,
)

ROOT = Path(__file__).resolve().parent.parent
COUNTER = Table(center=(7.5, 0.35), size=(3.0, 0.6), yaw=0.0, height=0.85)


def _free_north_of_the_counter(xy: np.ndarray) -> bool:
    """The counter stands against a wall at y = 0: only its north side is free."""
    return bool(xy[1] > 0.65 + 0.35 and 0.3 < xy[0] < 9.7)


@pytest.mark.parametrize("cup", [(7.5, 0.53), (6.2, 0.45), (8.6, 0.60), (7.0, 0.58)])
def test_the_approach_pose_puts_the_cup_in_the_grasp_band_from_free_floor(cup) -> None:
    covered = []
    choice = approach_pose(COUNTER, cup, 0.42, _free_north_of_the_counter,
                           arm_covered=lambda p: covered.append(p) or True, start_xy=(2.0, 2.0))
    assert choice is not None
    _x, y, yaw = choice.pose
    assert _free_north_of_the_counter(choice.pose[:2])
    assert abs(math.remainder(yaw + math.pi / 2, 2 * math.pi)) < 1e-9  # facing the counter
    local = to_base(choice.pose, cup)
    assert in_reach(local) and np.allclose(local, choice.object_base)
    assert REACH_X[0] <= local[0] <= REACH_X[1] and REACH_Y[0] <= local[1] <= REACH_Y[1]
    assert y - 0.65 >= 0.42 - 1e-9  # never closer to the edge than the standoff
    # the grid was asked about the grasp and the pre-grasp above it
    assert any(abs(p[2] - 0.90) < 1e-9 for p in covered) and any(p[2] > 0.95 for p in covered)


def test_no_approach_pose_when_the_cup_is_too_deep_or_the_arm_grid_has_no_cell() -> None:
    # 0.5 m from the only free edge: beyond the forward grasp's reach
    assert approach_pose(COUNTER, (7.5, 0.15), 0.42, _free_north_of_the_counter) is None
    assert approach_pose(COUNTER, (7.5, 0.53), 0.42, _free_north_of_the_counter,
                         arm_covered=lambda p: False) is None


def test_a_square_table_is_approached_from_its_nearest_free_side() -> None:
    table = Table(center=(2.0, 2.0), size=(0.8, 0.8), yaw=0.3, height=0.75)
    choice = approach_pose(table, (2.0, 2.0) + 0.3 * np.array([math.cos(0.3), math.sin(0.3)]),
                           0.4, lambda xy: True, start_xy=(4.0, 2.5))
    assert choice is not None
    assert in_reach(choice.object_base)
    assert abs(math.remainder(choice.pose[2] - (0.3 + math.pi), 2 * math.pi)) < 1e-6


def test_grasp_poses_straddle_the_cup_from_above_with_the_hand_back_up() -> None:
    poses = grasp_poses((0.55, -0.24), 0.895)
    for pose in poses.values():
        assert np.allclose(pose[:3, 0], [0, 0, 1]) and np.allclose(pose[:3, 2], [1, 0, 0])
    assert poses["pregrasp"][2, 3] > poses["lift"][2, 3] > poses["grasp"][2, 3]
    assert np.allclose(poses["pregrasp"][:2, 3], poses["grasp"][:2, 3])
    assert poses["grasp"][0, 3] < 0.55  # short of the axis: the palm clears the cup
    assert np.allclose(tuck_pose()[:3, 0], [0, 0, 1])  # carried upright


def test_the_grasp_check_uses_the_fingers_and_what_the_camera_sees() -> None:
    radius = 0.035
    assert check_grasp(0.07, radius, 0.01, 0.06).ok
    assert "nothing held" in check_grasp(0.0, radius, 0.01, 0.06).reason
    assert "not on the object" in check_grasp(0.1, radius, 0.01, 0.06).reason
    assert "not seen" in check_grasp(0.07, radius, None, None).reason
    assert "from the hand" in check_grasp(0.07, radius, 0.08, 0.06).reason
    assert "off the table" in check_grasp(0.07, radius, 0.01, 0.005).reason
    assert finger_gap(0.035, 0.034) == pytest.approx(0.069)


def test_a_dropped_cup_is_noticed_from_the_finger_encoders_in_the_simulator() -> None:
    """Fingers closed on a cup stop on it; when the cup is gone they close to nothing."""
    from robocog.arm.kinematics import ARM_JOINTS, ArmKinematics
    from robocog.geometry import invert_transform
    from robocog.scenario import parse_scenario
    from robocog.urdf import parse_urdf
    from sim.world import SimWorld

    scene = {
        "name": "drop",
        "map": {"segments": [[-3, -3, 3, -3], [3, -3, 3, 3], [3, 3, -3, 3], [-3, 3, -3, -3]],
                "tables": [{"name": "t", "center": [1.5, -1.5], "size": [0.6, 0.6],
                            "height": 0.7}]},
        "world": {"objects": [{"name": "cup", "on": "t", "position": [1.5, -1.5]}]},
        "robot": {"start": [0.0, 0.0, 0.0]},
        "tasks": [{"kind": "idle", "duration_s": 1}],
    }
    urdf = ROOT / "scenarios" / "robots" / "ursus.urdf"
    kin = ArmKinematics(urdf)
    model = parse_urdf(urdf)
    pinch_T_grasp = invert_transform(
        invert_transform(model.link_pose("grasp_frame")) @ model.link_pose("pinch_frame"))
    target = grasp_poses((0.55, -0.24), 1.0)["grasp"] @ pinch_T_grasp
    solution = kin.ik(target, random_restarts=15, collision_free=True, rng=np.random.default_rng(0))
    assert solution.success
    fingers = ("finger_left_joint", "finger_right_joint")
    with SimWorld(parse_scenario(scene), ROOT / "scenarios" / "x.toml",
                  rng=np.random.default_rng(0)) as world:
        world.set_joint_targets({**dict(zip(ARM_JOINTS, solution.q.tolist())),
                                 **dict.fromkeys(fingers, 0.05)})
        world.step(480)
        pinch = world.true_link_pose("pinch_frame")
        body = world._objects["cup"]  # world set-up: stand the cup between the open fingers
        import pybullet as pb

        world.set_joint_targets(dict.fromkeys(fingers, 0.0))
        for _ in range(120):  # held there, as a person hands it over, while the fingers close
            pb.resetBasePositionAndOrientation(body, pinch[:3, 3].tolist(), [0, 0, 0, 1],
                                               physicsClientId=world._client)
            pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=world._client)
            world.step(1)
        world.step(120)
        gap = finger_gap(*(world.joint_states()[f][0] for f in fingers))
        assert holding(gap, 0.035) and gap == pytest.approx(0.07, abs=0.004)
        world.step(240)  # it is held by friction: it has not fallen
        assert abs(world.true_object_pose("cup")[2, 3] - pinch[2, 3]) < 0.01
        world.place_object("cup", (1.5, -1.5))  # it slips away (a drop)
        world.step(240)
        gap = finger_gap(*(world.joint_states()[f][0] for f in fingers))
        assert not holding(gap, 0.035) and gap < 0.01


def test_one_bring_trial_fetches_the_cup_and_places_it_upright(tmp_path: Path) -> None:
    """The single-trial run of the suite: scenarios/bring_small.toml (one room, level-3 arm
    with backlash), ``--trials 1``; judged by the evaluator on the truth."""
    from robocog.app import RunOptions, run_scenario

    output = asyncio.run(run_scenario(ROOT / "scenarios" / "bring_small.toml",
                                      RunOptions(data_dir=tmp_path, trials=1)))
    report = output.report
    bring = report["bring"]
    assert bring["trials"] == 1, bring
    (trial,) = bring["per_trial"]
    assert trial["success"], trial
    assert report["success"], report["reason"]
    assert report["collisions"] == 0 and trial["base_collisions"] == 0
    assert trial["place_error_m"] < 0.05 and trial["tilt_rad"] < 0.2 and not trial["dropped"]
    assert set(trial["phases"]) == {"approach_s", "search_s", "grasp_s", "carry_s", "place_s"}
    assert trial["grasp_attempts"] >= 1 and trial["servo_iterations"] >= 1
    # honesty: only the evaluator side read the truth
    assert output.blackboard.readers_of("truth/") <= {"evaluator", "arm_recorder", "bring_recorder"}
    assert "task" not in output.blackboard.readers_of("truth/")


def test_polite_people_keep_clear_of_an_arm_held_out() -> None:
    """A person waits for the robot's horizontal extent (its arm held out), not only its base."""
    from robocog.arm.kinematics import ARM_JOINTS
    from robocog.scenario import parse_scenario
    from sim.world import SimWorld

    scene = {
        "name": "reach_out",
        "map": {"segments": [[-3, -3, 3, -3], [3, -3, 3, 3], [3, 3, -3, 3], [-3, 3, -3, -3]]},
        "world": {"people": [{"path": [[0.3, -2.5], [0.3, 2.5]], "speed": 0.8}]},
        "robot": {"start": [0.0, 0.0, 0.0]},
        "tasks": [{"kind": "idle", "duration_s": 1}],
    }
    with SimWorld(parse_scenario(scene), ROOT / "scenarios" / "x.toml",
                  rng=np.random.default_rng(0)) as world:
        world.step(48)
        assert world._robot_extent == pytest.approx(0.3)  # the arm hangs inside the footprint
        world.set_joint_targets(dict(zip(ARM_JOINTS, [0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0])))
        world.step(480)
        assert world._robot_extent > 0.5  # held straight out in front
        world.step(240 * 8)
        gap = np.linalg.norm(world.people_positions()[0] - world.true_pose()[:2])
        assert gap >= world._robot_extent + 0.25  # it waited clear of the arm


def _stub_runner(grasp_reasons: list[str]):
    """A bring runner on the bundled BringMe scenario whose robot parts are stubs: each
    grasp fails with the next of ``grasp_reasons`` ("" succeeds). The calls, in order."""
    from types import SimpleNamespace

    from actors.bring import BringRunner, _Trial
    from robocog.scenario import load_scenario

    scenario = load_scenario(ROOT / "scenarios" / "bringme.toml")
    knowledge = scenario.knowledge()
    runner = BringRunner(knowledge.tasks[0], knowledge, ROOT / "scenarios" / "robots" / "ursus.urdf")
    runner._ctx = SimpleNamespace(now=0.0, log=SimpleNamespace(info=lambda *a, **k: None),
                                  bb=SimpleNamespace(set=lambda *a, **k: None))
    calls: list[str] = []

    def job(name, value=None):
        def run(*args, **kwargs):
            calls.append(name if name != "search" else f"search:{args[1]}")
            yield
            return value
        return run

    reasons = iter(grasp_reasons)

    def grasp(trial, estimate):
        calls.append("grasp")
        yield
        trial.reason = next(reasons)
        trial.look_again = trial.reason.startswith("pre-grasp") or "descent: blocked" in trial.reason
        return trial.reason == ""

    runner._approach = job("approach", "learned")
    runner._search = job("search", object())
    runner._grasp = grasp
    runner._carry = job("carry", True)
    runner._place = job("place", True)
    runner._goto = job("goto", True)
    runner._home = job("home", {})
    runner._belief = lambda: np.zeros(3)
    runner._backed_off = lambda pose: pose
    return runner, _Trial(0, 0.0), calls


def _drive(generator):
    while True:
        try:
            next(generator)
        except StopIteration as stop:
            return stop.value


def test_a_pre_grasp_out_of_reach_re_places_the_base_once_and_goes_on() -> None:
    runner, trial, calls = _stub_runner(["pre-grasp: no collision-free IK", ""])
    assert _drive(runner._fetch(trial)) is True
    assert calls == ["approach", "search:learned", "grasp", "goto", "home", "search:viewing",
                     "grasp", "carry", "place"]
    # twice out of reach: the trial gives up; a missed grasp (retried inside the grasp) too
    runner, trial, calls = _stub_runner(["pre-grasp: no IK", "pre-grasp: no IK"])
    assert _drive(runner._fetch(trial)) is False and calls.count("grasp") == 2
    runner, trial, calls = _stub_runner(["grasp 3: the fingers closed on nothing"])
    assert _drive(runner._fetch(trial)) is False and calls.count("grasp") == 1
    # fingers down on the rim: a fresh look from backed off, as for a pre-grasp out of reach
    runner, trial, calls = _stub_runner(["grasp 1: descent: blocked: arm_joint_3 held", ""])
    assert _drive(runner._fetch(trial)) is True and calls.count("search:viewing") == 1


def test_a_descent_held_by_the_rim_rises_without_closing_and_asks_for_a_fresh_look() -> None:
    """The arm reports the descent blocked (a finger on the cup's rim): the fingers are not
    closed there, the hand goes back up, and the grasp ends asking for a look from backed off."""
    from actors.arm import BLOCKED
    from robocog.perception.objects import ObjectEstimate

    runner, trial, _ = _stub_runner([])
    del runner._grasp  # the real one
    calls: list[str] = []
    answers = iter([{"success": True, "iterations": 2},  # the pre-grasp
                    {"success": False, "iterations": 2,
                     "reason": f"{BLOCKED}: arm_joint_3 held 0.19 rad short"}])

    def arm(pose, *args, **kwargs):
        calls.append(f"arm:{'servo' if kwargs.get('servo') else 'move'}:{pose[2, 3]:.3f}")
        yield
        return next(answers, {"success": True})

    def gripper(opening_m, wait_s):
        calls.append("close" if opening_m <= 0.0 else "open")
        yield

    def step(name):
        def run(*args, **kwargs):
            calls.append(name)
            yield
        return run

    def tuck(**kwargs):
        calls.append("tuck")
        assert kwargs.get("table") is runner.source  # the motion keeps clear of the counter
        yield

    runner._arm, runner._gripper, runner._tuck = arm, gripper, tuck
    runner._close_and_check = step("close_and_check")
    runner._gap = lambda: 0.07  # open
    estimate = ObjectEstimate(np.array([0.5, -0.25, 0.95]), 0.9, 300, 0.002, 0.1, 0.0, 0.9,
                              np.array([0.0, 0.0, 1.0]))
    assert _drive(runner._grasp(trial, estimate)) is False
    assert "close" not in calls and "close_and_check" not in calls
    # pre-grasp (servoed), descent (servoed, blocked), back up to the pre-grasp height, tuck
    assert [c.split(":")[1] for c in calls if c.startswith("arm")] == ["servo", "servo", "move"]
    assert calls[-2].startswith("arm:move") and calls[-2].split(":")[2] == calls[1].split(":")[2]
    assert calls[-1] == "tuck"
    assert trial.look_again and "descent: blocked" in trial.reason


def _stub_place(verdicts: list[str]):
    """A bring runner whose arm, fingers and base are stubs and whose look after letting go
    gives the next of ``verdicts``. The calls, in order."""
    runner, trial, _ = _stub_runner([])
    del runner._place  # the real one
    calls: list[str] = []
    looks = iter(verdicts)

    def step(name, value=None):
        def run(*args, **kwargs):
            calls.append(name)
            yield
            return value
        return run

    def gripper(opening_m, wait_s):
        calls.append("close" if opening_m <= 0.0 else "open")
        yield

    def placed(place):
        calls.append("look")
        yield
        return next(looks)

    runner._arm = step("arm", {"success": True, "iterations": 1})
    runner._gripper = gripper
    runner._goto = step("goto", True)
    runner._stow = step("stow", {"success": True})
    runner._placed = placed
    runner._off_centre = lambda: 0.0
    runner._in_hand = np.zeros(2)
    return runner, trial, calls


def test_a_cup_that_rises_with_the_fingers_is_put_down_and_let_go_again() -> None:
    from actors.bring import FALLEN, IN_HAND, NOT_SEEN, STANDING

    # seen standing at once: above, down, open, up, look, back away, stow
    runner, trial, calls = _stub_place([STANDING])
    assert _drive(runner._place(trial)) is True
    assert calls == ["arm", "arm", "open", "arm", "look", "goto", "open", "stow"]
    # risen with the fingers: down again, close on it, let go, up, look again
    runner, trial, calls = _stub_place([IN_HAND, STANDING])
    assert _drive(runner._place(trial)) is True
    assert calls[:9] == ["arm", "arm", "open", "arm", "look", "arm", "close", "open", "arm"]
    assert calls.count("look") == 2 and calls[-1] == "stow"
    # still in the hand after the last attempt: the trial has failed, and says why
    runner, trial, calls = _stub_place([IN_HAND, IN_HAND])
    assert _drive(runner._place(trial)) is False
    assert trial.reason == "after the place: still in the hand" and "stow" not in calls
    # hidden by the raised hand: looked at again once backed away
    runner, trial, calls = _stub_place([NOT_SEEN, STANDING])
    assert _drive(runner._place(trial)) is True and calls.index("goto") < calls.index("look", 5)
    runner, trial, calls = _stub_place([FALLEN])
    assert _drive(runner._place(trial)) is False and trial.reason == "after the place: lying on the table"


def test_the_look_after_letting_go_tells_standing_risen_and_lying_apart() -> None:
    from actors.bring import FALLEN, IN_HAND, NOT_SEEN, STANDING
    from robocog.perception.objects import ObjectEstimate

    runner, _, _ = _stub_runner([])
    height = runner.model.height

    def seen_with_top(top):
        def detect(*args, **kwargs):
            yield
            if top is None:
                return None
            return ObjectEstimate(position=np.zeros(3), confidence=0.5, points=100,
                                  residual_m=0.001, height_m=top, bottom_m=0.0, plane_z=0.75,
                                  plane_normal=np.array([0.0, 0.0, 1.0]))
        return detect

    for top, verdict in ((height + 0.003, STANDING), (height + 0.1, IN_HAND),
                         (2.0 * runner.model.radius, FALLEN), (None, NOT_SEEN)):
        runner._detect = seen_with_top(top)
        assert _drive(runner._placed(np.array([0.6, -0.2]))) == verdict
