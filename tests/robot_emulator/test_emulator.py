"""The pybullet Baxter emulator: agreement with the forward model, contacts, determinism."""

from __future__ import annotations

import time

import numpy as np
import pytest

from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.trajectory import JointTrajectory, throw_trajectory
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import sample_valid_policies
from robot_emulator.world import BaxterEmulator, EmulatorConfig

# A forward throw that touches nothing but the floor (found by `gpn-hil throw-demo`, seed 0).
CLEAN_THROW = np.array(
    [
        -0.8307,
        0.2342,
        1.4325,
        1.6777,
        -2.5109,
        0.0580,
        -1.3085,
        -1.3147,
        -0.8945,
        0.4049,
        -0.5529,
        2.8412,
        1.7084,
        -2.1456,
        1.7834,
    ]
)


def _throw(emulator: BaxterEmulator, policy: np.ndarray):
    return emulator.execute(*throw_trajectory(policy, emulator.model))


def test_clean_throw_lands_where_the_forward_model_says(
    emulator: BaxterEmulator, forward: ForwardModel
) -> None:
    result = _throw(emulator, CLEAN_THROW)
    predicted = forward.predict(CLEAN_THROW)
    assert result.landed_on == "floor"
    assert [c.kind for c in result.contacts] == ["ball-floor"]
    assert np.linalg.norm(result.landing_point - predicted.landing[0]) < 0.02
    np.testing.assert_allclose(result.release_velocity, predicted.release_velocity[0], atol=0.02)
    assert abs(result.release_time - CLEAN_THROW[14]) <= 0.5e-3 + 1e-9
    # The ball trajectory runs from the hand to the floor.
    assert np.linalg.norm(result.ball_positions[0] - predicted.release_position[0]) < 0.01
    assert result.ball_positions[-1][2] < 0.05
    assert result.arm_positions.shape == (len(result.arm_times), 7)


def test_arm_tracks_the_commanded_trajectory(emulator: BaxterEmulator, model: BaxterModel) -> None:
    trajectory, release = throw_trajectory(CLEAN_THROW, model)
    result = emulator.execute(trajectory, release)
    commanded = np.column_stack(
        [
            np.interp(result.arm_times, trajectory.times, trajectory.positions[:, j])
            for j in range(7)
        ]
    )
    assert np.abs(result.arm_positions - commanded).max() < 0.01


@pytest.mark.slow
def test_same_input_same_result(model: BaxterModel) -> None:
    config = EmulatorConfig(release_jitter_s=0.004, seed=7)
    runs = []
    for _ in range(2):
        with BaxterEmulator(config, model) as emulator:
            runs.append([_throw(emulator, CLEAN_THROW) for _ in range(2)])
    (a1, a2), (b1, b2) = runs
    for first, second in ((a1, b1), (a2, b2)):
        assert np.array_equal(first.ball_positions, second.ball_positions)
        assert np.array_equal(first.arm_positions, second.arm_positions)
        assert first.release_time == second.release_time
    # jitter draws differ between consecutive throws of one emulator
    assert a1.release_time != a2.release_time or not np.array_equal(
        a1.landing_point, a2.landing_point
    )


def test_repeated_throws_do_not_depend_on_the_previous_one(emulator: BaxterEmulator) -> None:
    first = _throw(emulator, CLEAN_THROW)
    other = sample_valid_policies(1, emulator.model, np.random.default_rng(9))[0]
    _throw(emulator, other)
    again = _throw(emulator, CLEAN_THROW)
    assert np.array_equal(first.ball_positions, again.ball_positions)


def test_ball_hits_an_obstacle_in_its_path(model: BaxterModel, forward: ForwardModel) -> None:
    prediction = forward.predict(CLEAN_THROW)
    waypoints = forward.ball_waypoints(prediction, 11)[0]
    wall = BoxObstacle("wall", tuple(waypoints[7] - [0, 0, 0.1]), (0.05, 0.05, 0.25))
    with BaxterEmulator(model=model, obstacles=[wall]) as emulator:
        result = _throw(emulator, CLEAN_THROW)
    assert result.landed_on == "obstacle/wall"
    assert result.ball_hit_obstacle
    hit = next(c for c in result.contacts if c.kind == "ball-obstacle")
    assert {hit.first, hit.second} == {"ball", "obstacle/wall"}
    assert np.linalg.norm(result.landing_point - prediction.landing[0]) > 0.05


def test_robot_touching_an_obstacle_is_reported_with_the_link(model: BaxterModel) -> None:
    trajectory, release = throw_trajectory(CLEAN_THROW, model)
    from gpn_hil.robot.kinematics import ArmKinematics

    # Put a box where the forearm passes half-way through the wind-up.
    frames = ArmKinematics(model).forward(trajectory.positions[len(trajectory.times) // 3][None])
    elbow = frames["joint_origins"][0, 4]  # w0 origin: on the forearm
    box = BoxObstacle("post", tuple(elbow), (0.04, 0.04, 0.04))
    with BaxterEmulator(model=model, obstacles=[box]) as emulator:
        result = emulator.execute(trajectory, release)
    hits = [c for c in result.contacts if c.kind == "robot-obstacle"]
    assert hits and result.robot_hit_obstacle
    assert all(
        c.first.startswith("robot/right_") or c.second.startswith("robot/right_") for c in hits
    )


@pytest.mark.slow
def test_self_contacts_name_real_link_pairs(emulator: BaxterEmulator, model: BaxterModel) -> None:
    policies = sample_valid_policies(10, model, np.random.default_rng(11))
    contacts = [c for p in policies for c in _throw(emulator, p).contacts if c.kind == "robot-self"]
    assert contacts, "random wind-ups of the right arm should sometimes hit the body"
    for contact in contacts:
        assert contact.first.startswith("robot/") and contact.second.startswith("robot/")
        pair = (contact.first.removeprefix("robot/"), contact.second.removeprefix("robot/"))
        assert pair not in emulator.allowed_self_contacts
        assert pair[::-1] not in emulator.allowed_self_contacts


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("names", "must be the right arm"),
        ("release", "release_time"),
        ("start", "away from the start pose"),
    ],
)
def test_bad_trajectories_are_refused_and_change_nothing(
    emulator: BaxterEmulator, model: BaxterModel, change: str, message: str
) -> None:
    before = _throw(emulator, CLEAN_THROW)
    trajectory, release = throw_trajectory(CLEAN_THROW, model)
    if change == "names":
        trajectory = JointTrajectory(
            trajectory.times,
            trajectory.positions,
            trajectory.velocities,
            trajectory.accelerations,
            tuple(reversed(trajectory.joint_names)),
        )
    elif change == "release":
        release = trajectory.duration + 1.0
    else:
        shifted = trajectory.positions + 0.2
        trajectory = JointTrajectory(
            trajectory.times,
            shifted,
            trajectory.velocities,
            trajectory.accelerations,
            trajectory.joint_names,
        )
    with pytest.raises(ValueError, match=message):
        emulator.execute(trajectory, release)
    after = _throw(emulator, CLEAN_THROW)
    assert np.array_equal(before.ball_positions, after.ball_positions)


def test_nan_trajectory_cannot_be_built(model: BaxterModel) -> None:
    trajectory, _ = throw_trajectory(CLEAN_THROW, model)
    positions = trajectory.positions.copy()
    positions[10, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        JointTrajectory(
            trajectory.times,
            positions,
            trajectory.velocities,
            trajectory.accelerations,
            trajectory.joint_names,
        )


def test_control_rate_must_divide_physics_rate() -> None:
    with pytest.raises(ValueError, match="divisor"):
        EmulatorConfig(physics_hz=1000, control_hz=300)


def test_slower_control_rate_still_throws(model: BaxterModel, forward: ForwardModel) -> None:
    with BaxterEmulator(EmulatorConfig(control_hz=100), model) as emulator:
        result = _throw(emulator, CLEAN_THROW)
    assert result.landed_on == "floor"
    assert np.linalg.norm(result.landing_point - forward.predict(CLEAN_THROW).landing[0]) < 0.1


def test_drag_in_both_models_agrees(model: BaxterModel) -> None:
    with BaxterEmulator(EmulatorConfig(drag=True), model) as emulator:
        result = _throw(emulator, CLEAN_THROW)
    with_drag = ForwardModel(model, drag=True).predict(CLEAN_THROW).landing[0]
    vacuum = ForwardModel(model).predict(CLEAN_THROW).landing[0]
    assert np.linalg.norm(result.landing_point - with_drag) < 0.02
    assert np.linalg.norm(with_drag - vacuum) > 1e-3


@pytest.mark.slow
def test_realtime_mode_paces_to_the_wall_clock(model: BaxterModel) -> None:
    with BaxterEmulator(EmulatorConfig(realtime=True), model) as emulator:
        start = time.perf_counter()
        result = _throw(emulator, CLEAN_THROW)
        elapsed = time.perf_counter() - start
    assert elapsed >= result.arm_times[-1] - 0.01
