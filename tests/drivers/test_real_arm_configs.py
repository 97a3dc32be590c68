"""The real-arm backends' parts that need no process (issue #9): the ROS 1 and ROS 2 wire
formats, config refusals, the joint-state watch, the robot-description limit check and the
shipped configs. The backends against their emulated robots are test_real_arm_drivers.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpn_hil.drivers import joint_feed
from gpn_hil.drivers.baxter import BaxterConfig
from gpn_hil.drivers.configs import ConfigError, config_from_dict, load_config
from gpn_hil.drivers.description import limit_disagreements
from gpn_hil.drivers.joint_feed import JointFeed
from gpn_hil.drivers.ros2_control import Ros2ControlConfig
from gpn_hil.interface import ros1
from gpn_hil.interface.messages import MessageError
from gpn_hil.robot.baxter import source_urdf_path
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

# -- the wire formats -----------------------------------------------------------------------------


def test_ros1_messages_match_the_robot_packages():
    # The md5 sums ROS 1 (and zenoh-bridge-ros1) check: those of baxter_common and common_msgs.
    assert ros1.md5sum(ros1.JOINT_COMMAND) == "19bfec8434dd568ab3c633d187c36f2e"
    assert ros1.md5sum(ros1.END_EFFECTOR_COMMAND) == "c003234e90416f2ca02ac7837c42cbb7"
    assert ros1.md5sum(ros1.JOINT_STATE) == "3066dcd76a6cfaef579bd0f34173e9fd"
    key = ros1.ros1_key("/robot/limb/right/joint_command", ros1.JOINT_COMMAND)
    datatype, md5, topic = key.split("/", 2)
    assert bytes.fromhex(datatype).decode() == "baxter_core_msgs/JointCommand"
    assert md5 == "19bfec8434dd568ab3c633d187c36f2e"
    assert topic == "robot/limb/right/joint_command"
    command = ros1.message_type(ros1.JOINT_COMMAND)(
        mode=ros1.POSITION_MODE, command=np.arange(7.0), names=list(RIGHT_ARM_JOINTS)
    )
    payload = ros1.encode(command)
    # ROS 1 layout: int32 mode, then uint32 length + 7 float64, then the names.
    assert payload[:4] == (1).to_bytes(4, "little") and payload[4:8] == (7).to_bytes(4, "little")
    back = ros1.decode(payload, ros1.JOINT_COMMAND)
    assert back.mode == 1 and back.command.tolist() == list(range(7))
    assert list(back.names) == list(RIGHT_ARM_JOINTS)
    with pytest.raises(MessageError):
        ros1.decode(payload[:10], ros1.JOINT_COMMAND)


def test_ros2_keys_follow_the_bridge():
    config = Ros2ControlConfig(namespace="/lab1")
    assert config.key("/joint_states") == "lab1/joint_states"
    assert Ros2ControlConfig().key("/joint_trajectory_controller/joint_trajectory") == (
        "joint_trajectory_controller/joint_trajectory"
    )


# -- configs --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"rate_hz": 50}, "rate_hz must be within 100–800 Hz"),
        ({"mode": "TORQUE"}, "mode must be one of"),
        ({"limb": "left"}, "limb must be 'right'"),
        ({"rate": 100}, "unknown setting(s) ['rate']"),
        ({"position_speed_ratio": 0.0}, "position_speed_ratio must be in (0, 1], got 0.0"),
        ({"position_speed_ratio": 1.5}, "position_speed_ratio must be in (0, 1], got 1.5"),
    ],
)
def test_bad_baxter_configs_are_refused(data, message):
    with pytest.raises(ConfigError) as error:
        config_from_dict(BaxterConfig, data, "baxter.json")
    assert message in str(error.value) and "baxter.json" in str(error.value)


def test_bad_ros2_config_is_refused():
    with pytest.raises(ConfigError, match="joint_names needs 7 distinct names"):
        config_from_dict(Ros2ControlConfig, {"joint_names": ["a"] * 7})
    with pytest.raises(ConfigError, match="upper needs 7 finite numbers"):
        config_from_dict(Ros2ControlConfig, {"upper": [1.0] * 6})


def test_shipped_driver_configs_load():
    deploy = Path(__file__).resolve().parents[2] / "deploy"
    assert load_config(BaxterConfig, deploy / "baxter.json") == BaxterConfig()
    ros2 = load_config(Ros2ControlConfig, deploy / "ros2_control.json")
    assert ros2.joint_names == RIGHT_ARM_JOINTS and ros2.description_topic == "/robot_description"


# -- the joint-state watch and the description check ----------------------------------------------


class _Clock:
    """Stands in for the `time` module of `gpn_hil.drivers.joint_feed`: time moves only when
    the test says, so "silent for longer than the timeout" is a step, not a race."""

    def __init__(self) -> None:
        self.now = 1000.0

    def monotonic(self) -> float:
        return self.now

    def time(self) -> float:  # the wall clock, against which the stamps are judged
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def test_joint_feed_faults_and_recovers(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(joint_feed, "time", clock)
    arm = tuple(RIGHT_ARM_JOINTS)
    feed = JointFeed(arm, timeout_s=0.1, expected=(*arm, "head_pan"), max_future_s=0.5)
    assert feed.fault() == "no joint states from the robot yet"
    feed.update(clock.now, [*arm, "head_pan"], np.arange(8.0), np.zeros(8))
    assert feed.fault() is None
    assert feed.latest()[1].tolist() == list(range(7))
    clock.sleep(0.01)
    feed.update(clock.now, list(arm), [0.0] * 6 + [np.nan], [])
    assert "NaN" in feed.fault()
    assert feed.latest()[1].tolist() == list(range(7))  # the last good state is kept
    clock.sleep(0.01)
    feed.update(clock.now, [*arm[:6], "right_w9"], np.zeros(7), [])
    assert "missing ['right_w2']" in feed.fault() and "unknown ['right_w9']" in feed.fault()
    # Stamps: as old as the silence allowed, ahead of this clock, before the last good one.
    last_good = feed.latest()[0]
    for stamp, reason in (
        (lambda: clock.now - 0.11, "stale: stamped 0.11 s ago"),
        (lambda: clock.now + 0.6, "future-stamped: 0.60 s ahead"),
        (lambda: last_good - 0.01, "went back in time: stamped 0.010 s before the last good"),
    ):
        clock.sleep(0.01)
        feed.update(stamp(), list(arm), np.full(7, 2.0), np.zeros(7))
        fault = feed.fault()
        assert fault is not None and reason in fault, fault
        assert feed.latest()[1].tolist() == list(range(7))
    clock.sleep(0.01)
    feed.update(clock.now - 0.05, list(arm), np.ones(7), np.zeros(7))  # late, not stale
    assert feed.fault() is None
    clock.sleep(0.09)
    assert feed.fault() is None  # not yet silent for the timeout
    clock.sleep(0.06)
    assert "stopped" in feed.fault()


def test_description_limits_are_compared(model):
    urdf = source_urdf_path().read_text()
    limits = model.limits
    assert (
        limit_disagreements(urdf, RIGHT_ARM_JOINTS, limits.lower, limits.upper, limits.velocity)
        == []
    )
    wider = limits.upper.copy()
    wider[1] += 0.2
    problems = limit_disagreements(urdf, RIGHT_ARM_JOINTS, limits.lower, wider, limits.velocity)
    assert len(problems) == 1 and problems[0].startswith(
        "right_s1: upper limit 1.0470 on the robot"
    )
    missing = limit_disagreements(
        urdf, ("nope", *RIGHT_ARM_JOINTS[1:]), limits.lower, limits.upper, limits.velocity
    )
    assert missing == ["nope: not a limited joint in the robot description"]
