"""The arm and head actors and the simulated arm: camera accuracy, injected errors, the grid
node, the events contract, the grid command, and whole reaches in a tiny world."""

from __future__ import annotations

import asyncio
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from robocog.app import RunOptions, run_loaded
from actors.arm import JointTrajectory, freespace_attributes
from actors.arm_tasks import arm_actors
from actors.head import HeadActor, look_at_angles
from sim.world import SimWorld, camera_intrinsics
from blackboard import Blackboard
from robocog.__main__ import main
from robocog.arm.experiment import grasp_T_hand_tag, hand_tag_size
from robocog.arm.grid import ArmGridConfig, build_grid
from robocog.arm.grid_store import ArmGridStore, grid_config
from robocog.geometry import invert_transform, make_transform, rpy_to_matrix
from robocog.arm.kinematics import ARM_JOINTS, ArmKinematics, pose_error
from robocog.scenario import ArmGridSpec, bundled_scenarios_dir, parse_scenario
from robocog.perception.tag_depth import refine_with_depth
from robocog.perception.tags import HAND_TAG_ID, detect_tags
from robocog.urdf import parse_urdf

URDF = bundled_scenarios_dir() / "robots" / "ursus.urdf"
SCENARIO_PATH = bundled_scenarios_dir() / "arm_test.toml"  # not a file: assets resolve beside it
ROOM = [[0.0, 0.0, 5.0, 0.0], [5.0, 0.0, 5.0, 4.0], [5.0, 4.0, 0.0, 4.0], [0.0, 4.0, 0.0, 0.0]]
ORIENTATION = (0.0, -1.2208, -2.6416)  # the experiment's: palm down, turned in, tilted up
ELBOW_OUT = np.array([0.3, 0.7, -0.5, 1.3, 0.5, -0.4, 0.2])  # the branch the grid's reaches use
SMALL_GRID = {"lower": [0.50, -0.28, 0.84], "upper": [0.60, -0.14, 0.96]}


def scenario(arm: dict[str, Any] | None = None, tasks: list[dict[str, Any]] | None = None) -> Any:
    return parse_scenario(
        {
            "name": "arm_test",
            "seed": 11,
            "duration_s": 120.0,
            "map": {"segments": ROOM},
            "robot": {"start": [2.0, 2.0, 0.0], "laser": {"rate_hz": 2.0}},
            "arm": {"grid": SMALL_GRID, "servo": {"tol_m": 0.004, "tol_rad": 0.08}, **(arm or {})},
            "tasks": tasks or [{"kind": "drive", "commands": [{"duration_s": 0.5}]}],
        },
        "arm_test",
    )


def reach_task(*targets: tuple[float, float, float], **options: Any) -> dict[str, Any]:
    roll, pitch, yaw = ORIENTATION
    return {
        "kind": "reach",
        "targets": [{"x": x, "y": y, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw}
                    for x, y, z in targets],
        **options,
    }


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics(URDF)


def arm_at(world: SimWorld, kin: ArmKinematics, target: np.ndarray) -> None:
    """Put the arm on ``target`` (nominal IK) and the head looking at it; let it settle."""
    solution = kin.ik(target, q_init=ELBOW_OUT, random_restarts=10, collision_free=True)
    assert solution.success
    pan, tilt = look_at_angles(parse_urdf(URDF), target[:3, 3])
    world.set_joint_targets(
        {**dict(zip(ARM_JOINTS, solution.q, strict=True)), "head_pan_joint": pan,
         "head_tilt_joint": tilt}
    )
    world.step(480)


# ---- the head --------------------------------------------------------------------------


def test_look_at_puts_the_point_on_the_optical_axis():
    model = parse_urdf(URDF)
    for point in ([0.55, -0.2, 0.9], [0.4, 0.3, 0.7], [1.5, -0.5, 1.4]):
        pan, tilt = look_at_angles(model, point)
        camera = model.link_pose("camera_optical_frame", {"head_pan_joint": pan,
                                                          "head_tilt_joint": tilt})
        seen = (invert_transform(camera) @ np.append(point, 1.0))[:3]
        assert np.hypot(seen[0], seen[1]) / seen[2] < 1e-4


def test_the_head_actor_commands_the_look_at_point_of_the_arm_state():
    bb = Blackboard()
    arm = bb.client("arm", writes=["arm/*"])
    head = HeadActor(URDF)
    ctx = SimpleNamespace(bb=bb.client("head", writes=head.writes))
    head.step(ctx)
    assert not bb.has("cmd/joints/head")  # nothing to look at yet
    arm.set("arm/state", {"look_at": [0.55, -0.2, 0.9]})
    head.step(ctx)
    command = bb.get("cmd/joints/head")
    assert command["head_pan_joint"] < -0.2 and command["head_tilt_joint"] > 0.4
    assert bb.get("head/status")["look_at"] == [0.55, -0.2, 0.9]


# ---- the camera --------------------------------------------------------------------------


def test_the_hand_tag_is_measured_within_2_mm_and_20_mrad_at_60_cm(kin):
    target = make_transform(rpy_to_matrix(*ORIENTATION), np.array([0.56, -0.21, 0.89]))
    with SimWorld(scenario(), SCENARIO_PATH, rng=np.random.default_rng(0)) as world:
        arm_at(world, kin, target)
        rgb, depth = world.render_camera(640, 480, 60.0)
        K = camera_intrinsics(640, 480, 60.0)
        camera_T_tag = invert_transform(world.true_link_pose("camera_optical_frame")) @ (
            world.true_hand_tag_pose()
        )
        # the tag size comes from the URDF, not from the simulator
        detections = detect_tags(rgb, K, None, {HAND_TAG_ID: hand_tag_size(URDF)})
    assert np.linalg.norm(camera_T_tag[:3, 3]) == pytest.approx(0.6, abs=0.05)
    assert [d.id for d in detections] == [HAND_TAG_ID]
    pnp = detections[0].camera_T_tag
    refined = refine_with_depth(detections[0].corners, depth, K, pnp)
    assert refined is not None
    for pose in (pnp, refined):
        position, rotation = pose_error(pose, camera_T_tag)
        assert position < 0.002 and rotation < 0.02
    assert pose_error(refined, camera_T_tag)[0] <= pose_error(pnp, camera_T_tag)[0] + 2e-4


# ---- the simulated arm -------------------------------------------------------------------


def test_the_perturbed_simulated_arm_is_the_kinematics_perturbed_arm(kin):
    q = np.array([0.2, 0.8, -0.3, 1.2, 0.5, -0.4, 0.1])
    hands = {}
    for level in (0, 4):
        with SimWorld(scenario({"level": level}), SCENARIO_PATH, rng=np.random.default_rng(0)) as world:
            world.set_joint_targets(dict(zip(ARM_JOINTS, q, strict=True)))
            world.step(480)
            reading = np.array([world.joint_states()[name][0] for name in ARM_JOINTS])
            calibration = world.arm_calibration
            hands[level] = invert_transform(world.true_base_transform()) @ world.true_hand_pose()
        np.testing.assert_allclose(reading, q, atol=1e-4)  # the encoders say it is at q
        expected = kin.perturbed_fk(reading, calibration.offsets, calibration.displacements)
        assert pose_error(hands[level], expected)[0] < 1e-4
    assert pose_error(hands[0], kin.fk(q))[0] < 1e-4  # level 0 is the model
    assert pose_error(hands[4], hands[0])[0] > 0.02  # level 4 really is not


def test_a_new_level_reloads_the_arm_where_it_stands(kin):
    with SimWorld(scenario(), SCENARIO_PATH, rng=np.random.default_rng(0)) as world:
        q = np.array([0.1, 0.6, 0.0, 1.0, 0.0, 0.3, 0.0])
        world.set_joint_targets(dict(zip(ARM_JOINTS, q, strict=True)))
        world.step(240)
        base = world.true_base_transform()
        world.set_arm_calibration(6)
        world.step(120)
        reading = np.array([world.joint_states()[name][0] for name in ARM_JOINTS])
        calibration = world.arm_calibration
        hand = invert_transform(world.true_base_transform()) @ world.true_hand_pose()
        np.testing.assert_allclose(world.true_base_transform(), base, atol=1e-5)
    assert calibration.level == 6
    np.testing.assert_allclose(reading, q, atol=1e-4)
    expected = kin.perturbed_fk(reading, calibration.offsets, calibration.displacements)
    assert pose_error(hand, expected)[0] < 1e-4


def test_backlash_leaves_the_link_half_the_band_behind_on_each_reversal():
    band = 0.01
    with SimWorld(scenario({"backlash_rad": band}), SCENARIO_PATH,
                  rng=np.random.default_rng(0)) as world:
        lags = []
        for angle in (0.5, 0.8, 0.6):
            world.set_joint_targets({"arm_joint_2": angle})
            world.step(240)
            reading = world.joint_states()["arm_joint_2"][0]
            lags.append(world.true_joint_positions()["arm_joint_2"] - reading)
            assert reading == pytest.approx(angle, abs=1e-4)  # the encoder reads the command
    np.testing.assert_allclose(lags, [-band / 2, -band / 2, band / 2], atol=1e-4)


def test_the_target_markers_are_visual_only():
    with SimWorld(scenario(), SCENARIO_PATH, rng=np.random.default_rng(0)) as world:
        hand = world.true_hand_pose()
        world.show_target_markers({584: hand, 585: hand})  # right through the hand
        world.step(60)
        assert world.collision_count == 0
        rgb, _ = world.render_camera(320, 240, 60.0)
        world.show_target_markers(None)
    assert rgb.shape == (240, 320, 3)


# ---- pieces of the arm actor ---------------------------------------------------------------


def test_a_trajectory_moves_the_fastest_joint_at_the_speed_asked():
    path = np.array([[0.0] * 7, [0.5, 0.1] + [0.0] * 5, [0.5, 1.1] + [0.0] * 5])
    trajectory = JointTrajectory.through(path, speed=1.0)
    assert trajectory.duration_s == pytest.approx(1.5)
    np.testing.assert_allclose(trajectory.at(0.25)[:2], [0.25, 0.05])
    np.testing.assert_allclose(trajectory.at(1.0)[:2], [0.5, 0.6])
    np.testing.assert_allclose(trajectory.at(9.0), path[-1])


def test_the_freespace_node_holds_cell_centres_and_cell_edges(kin, tmp_path):
    grid = build_grid(kin, ArmGridConfig(lower=(0.5, -0.25, 0.85), upper=(0.6, -0.15, 0.95)))
    attributes = freespace_attributes(grid, tmp_path / "g.npz")
    nodes, edges = attributes["nodes"], attributes["edges"]
    assert nodes.shape == (len(grid.covered_cells), 3) and edges.shape[1] == 2
    assert len(edges) > 0 and edges.min() >= 0 and edges.max() < len(nodes)
    lengths = np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1)
    assert lengths.max() <= np.sqrt(3) * 0.05 + 1e-9  # neighbouring cells only
    assert attributes["coverage"] == pytest.approx(grid.coverage, abs=1e-4)


# ---- whole runs ------------------------------------------------------------------------------


def run(spec: Any, tmp_path: Path, **options: Any) -> Any:
    return asyncio.run(
        run_loaded(spec, SCENARIO_PATH, RunOptions(data_dir=tmp_path / "data", **options))
    )


def test_a_miscalibrated_arm_reaches_two_targets_within_5_mm(tmp_path):
    spec = scenario({"level": 3}, [reach_task((0.55, -0.20, 0.90), (0.53, -0.23, 0.92))])
    output = run(spec, tmp_path)
    report = output.report
    assert report["success"], report["reason"]
    reaches = report["arm"]["reaches"]
    assert len(reaches) == 2 and all(r["servo_success"] for r in reaches)
    for reach in reaches:
        assert reach["true_m"] < 0.005 and reach["true_rad"] < 0.1
        assert reach["open_true_m"] > 0.02  # level 3 is far off open loop
    bb = output.blackboard
    assert bb.readers_of("truth/") <= {"evaluator", "arm_recorder"}
    assert "arm" not in bb.readers_of("truth/")
    node = bb.node("freespace_arm")
    assert node.type == "FreeSpace" and node.parent == "base_link"
    assert np.asarray(node.attributes["nodes"]).shape[1] == 3


def test_a_bad_arm_target_is_answered_not_crashed_on(tmp_path):
    answers: list[Any] = []

    class Poster:
        name, rate_hz, priority, writes, reads = "poster", 2.0, 40, (), ("arm/state",)
        posted = False

        def setup(self, ctx: Any) -> None:
            ctx.bb.subscribe("arm_result", answers.append)

        def step(self, ctx: Any) -> None:
            if not self.posted and (ctx.bb.get("arm/state", None) or {}).get("ready"):
                ctx.bb.post("arm_target", {"x": "far", "y": 0.0, "z": 1.0})
                ctx.bb.post("arm_target", {"x": 0.5, "y": 0.0, "z": 1.0, "frame": "world"})
                ctx.bb.post("arm_target", {"x": 0.55, "y": -0.2, "z": 1.0, "direct": True,
                                           "seed_q": [0.1, 0.2]})
                ctx.bb.post("arm_home", {})
                self.posted = True

        def teardown(self, ctx: Any) -> None:
            return None

    spec = scenario({"enabled": True}, [{"kind": "drive", "commands": [{"duration_s": 3.0}]}])
    output = run(spec, tmp_path, extra_actors=[Poster()])
    assert output.report["success"]
    assert [a.data["success"] for a in answers] == [False, False, False, True]
    assert answers[3].data["reason"] == "at home"
    assert "bad arm_target" in answers[0].data["reason"]
    assert "frame" in answers[1].data["reason"]
    assert "seed_q must be 7" in answers[2].data["reason"]
    assert output.report["actors"]["arm"]["restarts"] == 0


def test_a_corrupt_grid_file_stops_the_run_and_is_left_as_it_was(kin, tmp_path):
    spec = scenario({}, [reach_task((0.55, -0.20, 0.90))])
    store = ArmGridStore(kin, grid_config(ArmGridSpec(**SMALL_GRID)), tmp_path / "data")
    store.path.parent.mkdir(parents=True)
    store.path.write_bytes(b"not a grid")
    output = run(spec, tmp_path)
    assert not output.report["success"]
    assert "refusing the stored arm grid" in output.report["reason"]
    assert str(store.path) in output.report["reason"]
    assert store.path.read_bytes() == b"not a grid"


def test_a_run_that_only_serves_the_web_page_loads_but_does_not_build_a_grid(tmp_path):
    served = arm_actors(scenario().knowledge(), URDF, tmp_path, serve=True)
    assert served.arm is not None and not served.arm.build_missing
    with_task = arm_actors(scenario({}, [reach_task((0.55, -0.2, 0.9))]).knowledge(), URDF, tmp_path)
    assert with_task.arm is not None and with_task.arm.build_missing
    assert arm_actors(scenario().knowledge(), URDF, tmp_path).arm is None  # nothing asks for the arm


def test_the_armgrid_command_builds_and_saves_the_grid(tmp_path, capsys):
    assert main(["armgrid", "build", "--data-dir", str(tmp_path), "--resolution", "0.2"]) == 0
    err = capsys.readouterr().err
    assert "coverage" in err and "100.0 %" in err and "saved" in err
    files = list(tmp_path.glob("armgrid-*.npz"))
    assert len(files) == 1
    assert main(["armgrid", "build", "--data-dir", str(tmp_path), "--resolution", "9"]) == 2


def test_the_hand_tag_offset_is_read_from_the_urdf_not_the_simulator():
    grasp_T_tag = grasp_T_hand_tag(URDF)
    with SimWorld(scenario(), SCENARIO_PATH, rng=np.random.default_rng(0)) as world:
        expected = invert_transform(world.true_hand_pose()) @ world.true_hand_tag_pose()
        assert world.hand_tag_size == pytest.approx(hand_tag_size(URDF))
    np.testing.assert_allclose(grasp_T_tag, expected, atol=1e-6)


def test_a_repeated_reach_keeps_to_its_learned_branch_only_when_it_is_near(kin):
    # the place taught a grid cell a configuration on another IK branch (4 rad away); the
    # next pre-grasp in that cell swung the arm there and swept the fingers across the counter
    from types import SimpleNamespace

    from actors.arm import ArmActor
    from robocog.arm.fetch import tuck_pose

    actor = ArmActor.__new__(ArmActor)
    actor.kin = kin
    actor.grid = SimpleNamespace(nearest_cell=lambda point: 0)
    actor.store = SimpleNamespace(config=SimpleNamespace(check_step_rad=0.1))
    actor._obstacles = []
    target = tuck_pose()
    here = kin.ik(target, random_restarts=4, rng=np.random.default_rng(0), collision_free=True)
    assert here.success
    others = [kin.ik(target, random_restarts=4, rng=np.random.default_rng(seed),
                     collision_free=True) for seed in range(1, 12)]
    far = next(o for o in others if o.success and np.abs(o.q - here.q).max() > 1.0)
    configs = np.vstack([kin.home, here.q])
    actor._learned_q = {0: far.q}
    kept, final = actor._repeat_branch(target, target, configs, here)
    assert np.allclose(final.q, here.q) and np.allclose(kept, configs)
    actor._learned_q = {0: here.q + 0.01}  # learned on this branch: its configuration is taken
    kept, final = actor._repeat_branch(target, target, configs, here)
    assert final.success and np.abs(final.q - here.q).max() < 0.1


def test_a_grasps_servo_step_stays_on_the_branch_the_arm_stands_on(kin):
    # BringMe with glides, trial 6: the servo's seed lay on another IK branch, the step swung
    # a joint 3.7 rad, and on the way the fingers dipped 20 cm onto the counter (below the
    # table the check lowers for a grasp's last centimetres); the step is solved again from
    # where the arm stands
    from types import SimpleNamespace

    from actors.arm import BRANCH_SWITCH_MAX_RAD, ArmActor
    from robocog.arm.fetch import tuck_pose

    target = tuck_pose()
    here = kin.ik(target, random_restarts=4, rng=np.random.default_rng(0), collision_free=True)
    others = [kin.ik(target, random_restarts=4, rng=np.random.default_rng(seed),
                     collision_free=True) for seed in range(1, 12)]
    far = next(o for o in others if o.success and np.abs(o.q - here.q).max() > 1.0)
    sent: list[np.ndarray] = []
    actor = ArmActor.__new__(ArmActor)
    actor.kin = kin
    actor.store = SimpleNamespace(config=SimpleNamespace(check_step_rad=0.1))
    actor._obstacles = []
    actor.counters = {"ik_misses": 0}
    actor._start_motion = lambda ctx, reach, configs, *a: sent.append(configs[-1])
    actor._finish = lambda ctx, ok, reason: sent.append(reason)
    reach = SimpleNamespace(ik_q=far.q, goal_q=here.q, servo=None, direct=True, k=None)
    actor._servo_motion(None, reach, here.q, target)
    assert len(sent) == 1 and not isinstance(sent[0], str)
    assert np.abs(sent[0] - here.q).max() <= BRANCH_SWITCH_MAX_RAD


def test_a_servoed_reach_can_end_its_open_loop_move_above_the_target(kin):
    # BringMe, draw 5: the pre-grasp's open-loop move, 5-7 cm off at level 3, put the open
    # fingers on the cup's top (86 N, the arm held short) and tipped it before the servo had
    # measured anything; with approach_up_m the move ends that far above, the servo comes down
    from types import SimpleNamespace

    from actors.arm import ArmActor
    from robocog.arm.fetch import tuck_pose

    actor = ArmActor.__new__(ArmActor)
    actor.kin = kin
    actor.spec = SimpleNamespace(learn=False, servo=SimpleNamespace(timeout_s=30.0))
    actor.grid = SimpleNamespace(correction_for=lambda target: None)
    actor.counters = {"reaches": 0, "ik_misses": 0}
    actor.plan_ms = []
    actor._last_correction = None
    aimed: list[np.ndarray] = []
    actor._joint_reading = lambda ctx: kin.home
    actor._direct = lambda q, k, **options: aimed.append(k.copy())  # no path: the reach ends
    actor._finish = lambda ctx, ok, reason: None
    target = tuck_pose()
    ctx = SimpleNamespace(now=0.0)
    for data, rise in (
        ({"direct": True, "approach_up_m": 0.06}, 0.06),
        ({"direct": True, "approach_up_m": 0.06, "servo": False}, 0.0),  # nothing to come down
        ({"direct": True, "approach_up_m": 0.06, "measure": False}, 0.0),
        ({"direct": True}, 0.0),
    ):
        actor._start_reach(ctx, SimpleNamespace(data=data, id="e"), target)
        np.testing.assert_allclose(aimed[-1][2, 3] - target[2, 3], rise, atol=1e-12)
        np.testing.assert_allclose(aimed[-1][:3, :3], target[:3, :3])
        np.testing.assert_allclose(aimed[-1][:2, 3], target[:2, 3])
