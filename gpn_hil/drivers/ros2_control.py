"""Any ROS 2 arm under ros2_control (through zenoh-bridge-ros2dds) as an `ArmDriver` backend.

A throw goes to the arm's joint_trajectory_controller as one `trajectory_msgs/JointTrajectory`
on its command topic (`/<controller>/joint_trajectory`), stamped `start_delay_s` in the future:
the controller starts it at that stamp, so the driver knows when t = 0 falls and opens the
gripper at the release instant itself, by a `std_msgs/Float64MultiArray` on a
forward_command_controller's topic (`gripper_topic`, `gripper_open` values). To stop, it sends
a one-point trajectory that holds the measured position (`hold_s` to get there), which every
joint_trajectory_controller version obeys; an empty trajectory does not stop every command
interface (ros2_controllers#683). It reads `/joint_states`.

Joint names and limits come from the config: the planner's 7 joints (Baxter's order) map onto
`joint_names`, and commands are checked against `lower`/`upper`/`velocity`. At connect the
driver reads the robot's URDF from `/robot_description` (robot_state_publisher publishes it
transient-local, which the bridge answers as a zenoh query) and refuses to start if its limits
differ from the config. Messages are ROS 2 CDR (rosbags) on the keys zenoh-bridge-ros2dds gives
the topics: the topic without its leading '/', under the bridge's `namespace` if it has one.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from gpn_hil.drivers.configs import ConfigError
from gpn_hil.drivers.joint_feed import JointFeed
from gpn_hil.drivers.ros_arm import RosArmDriver
from gpn_hil.interface import messages
from gpn_hil.interface.arm import joint_trajectory_msg
from gpn_hil.interface.messages import MessageError
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Ros2ControlConfig:
    """How the ros2_control backend talks to the arm.

    Attributes:
        joint_names: the robot's names of the planner's 7 joints, in Baxter's order
            (s0 s1 e0 e1 w0 w1 w2).
        lower, upper, velocity: the robot's limits for those joints, rad and rad/s (None: the
            Baxter URDF's).
        controller: the joint_trajectory_controller's name.
        joint_states_topic: where the joint_state_broadcaster publishes.
        gripper_topic: a forward_command_controller's commands topic (Float64MultiArray).
        gripper_open, gripper_closed: the values sent there.
        description_topic: the robot's URDF (None: do not check the limits against it).
        namespace: zenoh-bridge-ros2dds's namespace ('' when it has none).
        start_delay_s: how far in the future a trajectory's stamp is set.
        hold_s: time_from_start of the hold point when stopping.
        loop_hz: how often the driver checks the monitor and the joint states.
        point_period_s: spacing of the trajectory points sent, s.
        state_timeout_s: joint states silent this long, or stamped this long ago, are a fault
            (`JointFeed`).
        startup_timeout_s: how long connecting waits for joint states and the description.
        return_speed: share of the limits used to drive home after a throw.
        expected_joints: every name /joint_states may carry (None: any, as long as the arm's
            are there).
    """

    joint_names: tuple[str, ...] = RIGHT_ARM_JOINTS
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    velocity: tuple[float, ...] | None = None
    controller: str = "joint_trajectory_controller"
    joint_states_topic: str = "/joint_states"
    gripper_topic: str = "/gripper_controller/commands"
    gripper_open: tuple[float, ...] = (1.0,)
    gripper_closed: tuple[float, ...] = (0.0,)
    description_topic: str | None = "/robot_description"
    namespace: str = ""
    start_delay_s: float = 0.05
    hold_s: float = 0.1
    loop_hz: float = 100.0
    point_period_s: float = 0.01
    state_timeout_s: float = 0.1
    startup_timeout_s: float = 3.0
    return_speed: float = 0.5
    expected_joints: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        problems = []
        if len(self.joint_names) != 7 or len(set(self.joint_names)) != 7:
            problems.append(f"joint_names needs 7 distinct names, got {list(self.joint_names)}")
        for name in ("lower", "upper", "velocity"):
            values = getattr(self, name)
            if values is not None and (
                len(values) != 7 or not all(math.isfinite(v) for v in values)
            ):
                problems.append(f"{name} needs 7 finite numbers, got {values}")
        for name in (
            "start_delay_s",
            "hold_s",
            "loop_hz",
            "point_period_s",
            "state_timeout_s",
            "startup_timeout_s",
        ):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.return_speed <= 1:
            problems.append(f"return_speed must be in (0, 1], got {self.return_speed}")
        if problems:
            raise ConfigError("; ".join(problems))

    def key(self, topic: str) -> str:
        """The zenoh key zenoh-bridge-ros2dds gives a ROS 2 topic."""
        return "/".join(p for p in (self.namespace.strip("/"), topic.strip("/")) if p)


class Ros2ControlDriver(RosArmDriver):
    """A ros2_control arm through zenoh-bridge-ros2dds (module docstring).

    Args:
        model: the Baxter model (start pose, the planner's joints).
        session: an open zenoh session reaching the bridge.
        config: `Ros2ControlConfig`.
    """

    backend = "ros2_control"

    def __init__(
        self, model: BaxterModel, session, config: Ros2ControlConfig | None = None
    ) -> None:
        self.config = config or Ros2ControlConfig()
        c = self.config
        super().__init__(
            model,
            session,
            JointFeed(c.joint_names, c.state_timeout_s, expected=c.expected_joints),
            c.loop_hz,
            c.return_speed,
            c.startup_timeout_s,
        )
        self.limits = dataclasses.replace(
            model.limits,
            **{
                name: np.array(getattr(c, name), float)
                for name in ("lower", "upper", "velocity")
                if getattr(c, name) is not None
            },
        )
        self.keys = {
            "command": c.key(f"{c.controller}/joint_trajectory"),
            "states": c.key(c.joint_states_topic),
            "gripper": c.key(c.gripper_topic),
        }
        if c.description_topic:
            self.keys["description"] = c.key(c.description_topic)

    def _declare(self) -> None:
        # Commands to the robot are never dropped when the link is busy (zenoh's default drops
        # on a full queue): a lost gripper command left the ball in the hand under load.
        self._command = self.session.declare_publisher(
            self.keys["command"], congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._gripper_out = self.session.declare_publisher(
            self.keys["gripper"], congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._declared += [
            self._command,
            self._gripper_out,
            self.session.declare_subscriber(self.keys["states"], self._on_states),
        ]

    def _on_states(self, sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), "sensor_msgs/msg/JointState")
        except MessageError as exc:
            self.bad_messages += 1
            logger.warning("bad joint states from the robot: %s", exc)
            return
        self.feed.update(messages.seconds(msg.header.stamp), msg.name, msg.position, msg.velocity)

    def _description(self) -> str | None:
        if "description" not in self.keys:
            return None
        deadline = time.monotonic() + self.config.startup_timeout_s
        while time.monotonic() < deadline:
            for reply in self.session.get(self.keys["description"], timeout=1.0):
                if reply.ok is None:
                    continue
                try:
                    return messages.decode(reply.ok.payload.to_bytes(), "std_msgs/msg/String").data
                except MessageError as exc:
                    raise ConnectionError(f"ros2_control: bad robot description: {exc}") from exc
            time.sleep(0.1)
        raise ConnectionError(
            f"ros2_control: no robot description on {self.keys['description']} within "
            f"{self.config.startup_timeout_s} s (set description_topic to null to skip the check)"
        )

    def _begin(self, trajectory: JointTrajectory) -> float:
        period = self.config.point_period_s
        times = np.append(
            np.arange(0.0, trajectory.duration - period / 2, period), trajectory.duration
        )
        q, qd = trajectory.interpolate(times)[:2]
        start = time.time() + self.config.start_delay_s
        msg = joint_trajectory_msg(start, self.config.joint_names, times, q, qd, frame_id="")
        self._command.put(messages.encode(msg))
        return start

    def _tick(self, trajectory: JointTrajectory, t: float, q: np.ndarray) -> None:
        """The controller runs the trajectory itself."""

    def _hold(self, q: np.ndarray) -> None:
        msg = joint_trajectory_msg(
            0.0, self.config.joint_names, [self.config.hold_s], [q], [np.zeros(7)], frame_id=""
        )
        self._command.put(messages.encode(msg))

    def _gripper(self, open_: bool) -> None:
        values = self.config.gripper_open if open_ else self.config.gripper_closed
        msg = messages.message_type("std_msgs/msg/Float64MultiArray")(
            layout=messages.message_type("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0),
            data=np.array(values, np.float64),
        )
        self._gripper_out.put(messages.encode(msg))
