"""python-fcl checking of whole throws, against the emulator's contact report."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial import ConvexHull

from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import (
    BoxObstacle,
    OcclusionSettings,
    random_occlusion_map,
    robot_keep_out,
)
from gpn_hil.motion.retiming import RetimingRefusedError, ThrowRetimer, executable
from gpn_hil.robot.baxter import BaxterModel, read_collada_vertices, robot_data_share_dir
from gpn_hil.robot.geometry import HULL_MARGIN
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import sample_valid_policies
from robot_emulator.world import BaxterEmulator
from tests.robot_emulator.test_emulator import CLEAN_THROW


@pytest.fixture(scope="module")
def retimer(model: BaxterModel) -> ThrowRetimer:
    return ThrowRetimer(model)


@pytest.fixture(scope="module")
def checker(model: BaxterModel) -> CollisionChecker:
    return CollisionChecker(model)


def _emulator_collided(result, release_time: float) -> bool:
    landing = [c for c in result.contacts if c.kind == "ball-floor" and c.time >= release_time]
    return len(result.contacts) > len(landing)


def test_clean_throw_is_collision_free(retimer, checker, emulator) -> None:
    plan = retimer.retime(CLEAN_THROW)
    report = checker.check(plan)
    assert report.collision_free and report.first is None
    result = emulator.execute(plan.trajectory, plan.release_time)
    assert not _emulator_collided(result, plan.release_time)
    assert abs(report.landing_time - result.landing_time) < 0.01


@pytest.mark.slow
def test_agrees_with_the_emulator_on_random_plans(model, retimer, checker, emulator) -> None:
    policies = sample_valid_policies(60, model, np.random.default_rng(4))
    verdicts = []
    for policy in policies:
        try:
            plan = retimer.retime(policy)
        except RetimingRefusedError:
            continue
        result = emulator.execute(plan.trajectory, plan.release_time)
        verdicts.append(
            checker.check(plan).collision_free != _emulator_collided(result, plan.release_time)
        )
        if len(verdicts) == 40:
            break
    assert len(verdicts) == 40
    assert sum(1 for v in verdicts if v) > 0 and np.mean(verdicts) >= 0.95


def test_ball_flight_into_a_wall(model, retimer) -> None:
    plan = retimer.retime(CLEAN_THROW)
    forward = ForwardModel(model)
    prediction = forward.predict(CLEAN_THROW)
    waypoint = forward.ball_waypoints(prediction, 11)[0, 7]
    wall = BoxObstacle("wall", tuple(waypoint - [0, 0, 0.1]), (0.05, 0.05, 0.25), yaw=0.3)
    report = CollisionChecker(model, [wall]).check(plan)
    assert report.first.kind == "ball-obstacle"
    assert {report.first.first, report.first.second} == {"ball", "obstacle/wall"}
    assert report.first.time > plan.release_time
    with BaxterEmulator(model=model, obstacles=[wall]) as emulator:
        result = emulator.execute(plan.trajectory, plan.release_time)
    hit = next(c for c in result.contacts if c.kind == "ball-obstacle")
    assert abs(hit.time - report.first.time) < 0.03


def test_arm_into_a_box_names_the_link_and_time(model, retimer) -> None:
    plan = retimer.retime(CLEAN_THROW)
    kinematics = CollisionChecker(model).geometry.kinematics
    k = plan.release_index // 2
    frames = kinematics.joint_frames(plan.trajectory.positions[k][None])
    wrist = kinematics.link_pose("right_lower_forearm", frames)[0][:3, 3]
    box = BoxObstacle("post", tuple(wrist), (0.03, 0.03, 0.03))
    report = CollisionChecker(model, [box]).check(plan)
    assert report.first.kind == "robot-obstacle"
    assert report.first.first.startswith("robot/right_") and report.first.second == "obstacle/post"
    assert report.first.time <= plan.trajectory.times[k] + 1e-9


def test_all_events_are_reported_in_time_order(model, retimer, checker) -> None:
    policies = sample_valid_policies(40, model, np.random.default_rng(8))
    found = None
    for policy in policies:
        try:
            report = checker.check(retimer.retime(policy), stop_at_first=False)
        except RetimingRefusedError:
            continue
        if len(report.events) >= 2:
            found = report
            break
    assert found is not None
    times = [e.time for e in found.events]
    assert times == sorted(times)
    for event in found.events:
        if event.kind == "robot-self":
            a, b = event.first.removeprefix("robot/"), event.second.removeprefix("robot/")
            assert not checker.geometry.is_allowed(a, b)


def test_shared_allowed_pairs_cover_links_touching_at_start(model) -> None:
    geometry = CollisionChecker(model).geometry
    # The s0 and e0 link cylinders nearly touch at the start pose (1.7 mm): allowed by default.
    assert geometry.is_allowed("right_upper_shoulder", "right_upper_elbow")
    # Links three joints apart on the arm are checked.
    assert not geometry.is_allowed("right_upper_elbow_visual", "right_upper_forearm")
    assert "right_gripper" in geometry.gripper_links


def test_batch_check_equals_single_checks(model, retimer) -> None:
    keep_out = tuple(tuple(v) for v in robot_keep_out(model))
    obstacles = random_occlusion_map(
        OcclusionSettings(rate=0.06, keep_out=keep_out), np.random.default_rng(2)
    ).obstacles
    checker = CollisionChecker(model, obstacles)
    plans = executable(
        retimer.retime_many(sample_valid_policies(40, model, np.random.default_rng(13)))
    )
    for stop in (True, False):
        assert checker.check_many(plans, stop) == [checker.check(p, stop) for p in plans]
    # a (trajectory, release_time) pair is checked like the retimed throw it was sampled from
    plan = plans[0]
    assert checker.check((plan.trajectory, plan.release_time)).collision_free == (
        checker.check(plan).collision_free
    )


def test_link_poses_match_pybullet(model, emulator) -> None:
    kinematics = CollisionChecker(model).geometry.kinematics
    client, robot = emulator.physics_client, emulator.robot
    infos = [
        pb.getJointInfo(robot, i, physicsClientId=client)
        for i in range(pb.getNumJoints(robot, physicsClientId=client))
    ]
    links = {info[12].decode(): i for i, info in enumerate(infos)}
    joints = {info[1].decode(): i for i, info in enumerate(infos)}
    arm = [joints[name] for name in model.joint_names]
    q = np.random.default_rng(3).uniform(model.limits.lower, model.limits.upper, size=(5, 7))
    frames = kinematics.joint_frames(q)
    try:
        for n in range(len(q)):
            for joint, angle in zip(arm, q[n], strict=True):
                pb.resetJointState(robot, joint, angle, physicsClientId=client)
            for link, index in links.items():
                state = pb.getLinkState(
                    robot, index, computeForwardKinematics=1, physicsClientId=client
                )
                pose = kinematics.link_pose(link, frames)
                pose = pose if pose.ndim == 2 else pose[n]
                np.testing.assert_allclose(pose[:3, 3], state[4], atol=1e-6)
    finally:  # the shared emulator restores its snapshot per throw, but leave it tidy
        for joint, angle in zip(arm, model.start_pose, strict=True):
            pb.resetJointState(robot, joint, angle, physicsClientId=client)


@pytest.mark.parametrize(
    ("link", "mesh"),
    [("torso", "torso/base_link_collision.DAE"), ("pedestal", "base/pedestal_link_collision.DAE")],
)
def test_padded_hulls_contain_the_mesh(model, link: str, mesh: str) -> None:
    shape = next(s for s in CollisionChecker(model).geometry.shapes if s.link == link)
    hull = ConvexHull(shape.vertices)
    points = read_collada_vertices(
        robot_data_share_dir() / "robots/baxter_description/meshes" / mesh
    )
    # every mesh vertex lies at least HULL_MARGIN inside every face of the padded hull
    slack = points @ hull.equations[:, :3].T + hull.equations[:, 3]
    assert slack.max() <= -HULL_MARGIN + 1e-9
