from __future__ import annotations

from importlib import metadata

import numpy as np
import pybullet as pb
import pytest

from gpn_hil.robot import baxter
from gpn_hil.robot.baxter import BaxterModel, MissingRobotDescriptionError, resolved_urdf_path


def test_limits_come_from_the_urdf(model: BaxterModel) -> None:
    assert model.joint_names == (
        "right_s0",
        "right_s1",
        "right_e0",
        "right_e1",
        "right_w0",
        "right_w1",
        "right_w2",
    )
    np.testing.assert_allclose(
        model.limits.lower, [-1.70168, -2.147, -3.05418, -0.05, -3.059, -1.5708, -3.059], atol=1e-4
    )
    np.testing.assert_allclose(
        model.limits.upper, [1.70168, 1.047, 3.05418, 2.618, 3.059, 2.094, 3.059], atol=1e-4
    )
    np.testing.assert_allclose(model.limits.velocity, [1.5] * 4 + [4.0] * 3)
    assert (model.limits.acceleration > 0).all() and (model.limits.jerk > 0).all()


def test_urdf_is_read_from_the_installed_package_not_the_repo(model: BaxterModel) -> None:
    assert "example-robot-data" in str(model.urdf_path)
    text = resolved_urdf_path().read_text()
    assert "package://" not in text
    assert "example-robot-data/robots/baxter_description/meshes" in text


def test_pedestal_stands_on_the_floor(model: BaxterModel) -> None:
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(
            str(resolved_urdf_path()),
            basePosition=[0, 0, model.base_height],
            useFixedBase=True,
            physicsClientId=client,
        )
        names = [
            pb.getJointInfo(robot, i, physicsClientId=client)[12].decode()
            for i in range(pb.getNumJoints(robot, physicsClientId=client))
        ]
        low, high = pb.getAABB(robot, names.index("pedestal"), physicsClientId=client)
    finally:
        pb.disconnect(client)
    # pybullet pads convex hulls with a collision margin of a few millimetres.
    assert abs(low[2]) < 5e-3
    assert 0.8 < model.base_height < 1.0
    assert abs(0.5 * (low[0] + high[0])) < 0.1 and abs(0.5 * (low[1] + high[1])) < 0.1


def test_start_pose_is_inside_limits(model: BaxterModel) -> None:
    assert (
        (model.start_pose >= model.limits.lower) & (model.start_pose <= model.limits.upper)
    ).all()


def test_missing_package_names_it(monkeypatch: pytest.MonkeyPatch) -> None:
    def not_installed(name: str):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(baxter.metadata, "distribution", not_installed)
    with pytest.raises(MissingRobotDescriptionError, match="pip install example-robot-data"):
        baxter.robot_data_share_dir()


def test_frozen_joint_keeps_its_pose(model: BaxterModel) -> None:
    # Freezing left_e1 at 1.0 rad must place its child link exactly where the moving joint does.
    clients = [pb.connect(pb.DIRECT) for _ in range(2)]
    try:
        free = pb.loadURDF(str(resolved_urdf_path()), useFixedBase=True, physicsClientId=clients[0])
        frozen = pb.loadURDF(
            str(resolved_urdf_path((("left_e1", 1.0), ("left_w1", -0.7)))),
            useFixedBase=True,
            physicsClientId=clients[1],
        )
        index = {
            pb.getJointInfo(free, i, physicsClientId=clients[0])[1].decode(): i
            for i in range(pb.getNumJoints(free, physicsClientId=clients[0]))
        }
        pb.resetJointState(free, index["left_e1"], 1.0, physicsClientId=clients[0])
        pb.resetJointState(free, index["left_w1"], -0.7, physicsClientId=clients[0])
        link = index["left_endpoint"]
        a = pb.getLinkState(free, link, computeForwardKinematics=1, physicsClientId=clients[0])
        b = pb.getLinkState(frozen, link, computeForwardKinematics=1, physicsClientId=clients[1])
        np.testing.assert_allclose(a[4], b[4], atol=1e-6)
        rotation_a = np.array(pb.getMatrixFromQuaternion(a[5])).reshape(3, 3)
        rotation_b = np.array(pb.getMatrixFromQuaternion(b[5])).reshape(3, 3)
        np.testing.assert_allclose(rotation_a, rotation_b, atol=1e-6)
    finally:
        for client in clients:
            pb.disconnect(client)


def test_bad_start_pose_is_refused() -> None:
    from gpn_hil.robot.config import BaxterConfig

    with pytest.raises(ValueError, match="right_s0"):
        BaxterModel(BaxterConfig(start_pose=(3.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)))
