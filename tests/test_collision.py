"""python-fcl checking of whole throws, against the emulator's contact report."""

from __future__ import annotations

import numpy as np
import pytest

from gpn_hil.baxter import BaxterModel
from gpn_hil.collision import CollisionChecker
from gpn_hil.forward_model import ForwardModel
from gpn_hil.obstacles import BoxObstacle
from gpn_hil.policy import sample_valid_policies
from gpn_hil.retiming import RetimingRefusedError, ThrowRetimer
from robot_emulator.world import BaxterEmulator
from tests.test_emulator import CLEAN_THROW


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
