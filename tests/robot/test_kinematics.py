"""The numpy forward model against pybullet's own FK and link velocities."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from gpn_hil.robot.baxter import BaxterModel, resolved_urdf_path
from gpn_hil.robot.kinematics import ArmKinematics
from gpn_hil.throw.ballistics import ballistic_waypoints, flight_to_floor
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import sample_valid_policies


@pytest.fixture(scope="module")
def bullet(model: BaxterModel):
    client = pb.connect(pb.DIRECT)
    robot = pb.loadURDF(
        str(resolved_urdf_path()),
        basePosition=[0, 0, model.base_height],
        useFixedBase=True,
        physicsClientId=client,
    )
    count = pb.getNumJoints(robot, physicsClientId=client)
    infos = [pb.getJointInfo(robot, i, physicsClientId=client) for i in range(count)]
    joints = {info[1].decode(): i for i, info in enumerate(infos)}
    links = {info[12].decode(): i for i, info in enumerate(infos)}
    yield client, robot, joints, links
    pb.disconnect(client)


def test_fk_and_point_velocity_match_pybullet(model: BaxterModel, bullet, rng) -> None:
    client, robot, joints, links = bullet
    kinematics = ArmKinematics(model)
    n = 200
    q = rng.uniform(model.limits.lower, model.limits.upper, size=(n, 7))
    qd = rng.uniform(-1, 1, size=(n, 7)) * model.limits.velocity
    offset = np.array([0.01, -0.02, 0.03])
    frames = kinematics.forward(q)
    positions, velocities = kinematics.point_state(q, qd, offset)
    tool = links["right_gripper"]
    for i in range(n):
        for j, name in enumerate(model.joint_names):
            pb.resetJointState(robot, joints[name], q[i, j], qd[i, j], physicsClientId=client)
        state = pb.getLinkState(
            robot, tool, computeLinkVelocity=1, computeForwardKinematics=1, physicsClientId=client
        )
        rotation = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        np.testing.assert_allclose(frames["tool_position"][i], state[4], atol=1e-6)
        np.testing.assert_allclose(frames["tool_rotation"][i], rotation, atol=1e-6)
        # right_gripper's inertial frame is its link frame, so pybullet's link velocity is the
        # frame origin's; the offset point moves with v + ω × r.
        lever = rotation @ offset
        expected_v = np.array(state[6]) + np.cross(state[7], lever)
        np.testing.assert_allclose(positions[i], np.array(state[4]) + lever, atol=1e-6)
        np.testing.assert_allclose(velocities[i], expected_v, atol=1e-6)
        # and against pybullet's own Jacobian at the offset point
        all_q = [
            pb.getJointState(robot, k, physicsClientId=client)[0]
            for k in range(pb.getNumJoints(robot, physicsClientId=client))
            if pb.getJointInfo(robot, k, physicsClientId=client)[2] != pb.JOINT_FIXED
        ]
        zeros = [0.0] * len(all_q)
        linear, _ = pb.calculateJacobian(
            robot, tool, offset.tolist(), all_q, zeros, zeros, physicsClientId=client
        )
        movable = [
            k
            for k in range(pb.getNumJoints(robot, physicsClientId=client))
            if pb.getJointInfo(robot, k, physicsClientId=client)[2] != pb.JOINT_FIXED
        ]
        columns = [movable.index(joints[name]) for name in model.joint_names]
        jacobian = np.array(linear)[:, columns]
        np.testing.assert_allclose(velocities[i], jacobian @ qd[i], atol=1e-6)


def test_the_point_jacobian_is_the_derivative_of_the_point(model: BaxterModel, rng) -> None:
    kinematics = ArmKinematics(model)
    q = rng.uniform(model.limits.lower, model.limits.upper, size=(20, 7))
    offset = np.array([0.01, -0.02, 0.03])
    point, columns = kinematics.point_jacobian(q, offset)
    assert point.shape == (20, 3) and columns.shape == (20, 7, 3)
    step = 1e-6
    for joint in range(7):
        nudge = np.zeros(7)
        nudge[joint] = step
        ahead, _ = kinematics.point_jacobian(q + nudge, offset)
        behind, _ = kinematics.point_jacobian(q - nudge, offset)
        np.testing.assert_allclose((ahead - behind) / (2 * step), columns[:, joint], atol=1e-6)


def test_flight_closed_form_agrees_with_integration_and_lands_at_radius() -> None:
    rng = np.random.default_rng(0)
    p0 = rng.uniform([-0.5, -0.5, 0.8], [0.5, 0.5, 1.8], size=(50, 3))
    v0 = rng.uniform(-3, 3, size=(50, 3))
    landing, flight = flight_to_floor(p0, v0, ball_radius=0.033)
    waypoints = ballistic_waypoints(p0, v0, flight, 16)
    np.testing.assert_allclose(waypoints[:, -1, 2], 0.033, atol=1e-9)
    np.testing.assert_allclose(waypoints[:, -1, :2], landing, atol=1e-9)
    np.testing.assert_allclose(waypoints[:, 0], p0)
    # RK4 with a vanishing drag reproduces the closed form to well under a millimetre.
    landing_rk, flight_rk = flight_to_floor(p0, v0, 0.033, drag=1e-12)
    np.testing.assert_allclose(landing_rk, landing, atol=1e-4)
    np.testing.assert_allclose(flight_rk, flight, atol=1e-4)


def test_drag_shortens_throws(model: BaxterModel) -> None:
    policies = sample_valid_policies(500, model, np.random.default_rng(3))
    vacuum = ForwardModel(model).predict(policies)
    air = ForwardModel(model, drag=True).predict(policies)
    reach_vacuum = np.linalg.norm(vacuum.landing - vacuum.release_position[:, :2], axis=1)
    reach_air = np.linalg.norm(air.landing - air.release_position[:, :2], axis=1)
    assert (reach_air <= reach_vacuum + 1e-9).all()
    assert (reach_air < reach_vacuum).mean() > 0.9


def test_prediction_shapes(forward: ForwardModel, model: BaxterModel) -> None:
    policies = sample_valid_policies(7, model, np.random.default_rng(5))
    prediction = forward.predict(policies)
    assert prediction.release_position.shape == (7, 3)
    assert prediction.release_velocity.shape == (7, 3)
    assert prediction.landing.shape == (7, 2)
    assert prediction.flight_time.shape == (7,)
    assert (prediction.flight_time > 0).all()
    assert forward.ball_waypoints(prediction, 10).shape == (7, 10, 3)
