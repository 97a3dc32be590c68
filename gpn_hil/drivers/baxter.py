"""Baxter (ROS 1, through zenoh-bridge-ros1) as an `ArmDriver` backend.

While a throw runs, the driver streams `baxter_core_msgs/JointCommand` for the limb at `rate_hz`
(100–800 Hz) in the configured mode: POSITION and RAW_POSITION send the trajectory's positions,
VELOCITY its velocities plus `velocity_gain` × the position error, within the joints' velocity
limits. At connect it sets the limb's command timeout
(`/robot/limb/<limb>/joint_command_timeout`, std_msgs/Float64): when commands stop for that
long, Baxter holds its position on its own. It also sets the limb's position speed ratio
(`/robot/limb/<limb>/set_speed_ratio`, std_msgs/Float64, `position_speed_ratio`), at connect and
again before every motion: Baxter moves in POSITION mode at no more than that share of each
joint's maximum speed, 0.3 until told otherwise (baxter_interface's
`Limb.set_joint_position_speed`), so a throw streamed in POSITION mode would run at under a
third of its speed. The planner's trajectories are already inside the joints' limits. At the
release instant it opens the gripper with `baxter_core_msgs/EndEffectorCommand` (command "go",
position 100, as baxter_interface's Gripper.open does), and it reads `/robot/joint_states`.

Every message is ROS 1-serialised on the key zenoh-bridge-ros1 gives the topic
(`gpn_hil.interface.ros1`). The bring-up on a real robot is in docs/real_arms.md.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from gpn_hil.drivers.configs import ConfigError
from gpn_hil.drivers.joint_feed import JointFeed
from gpn_hil.drivers.ros_arm import RosArmDriver
from gpn_hil.interface import ros1
from gpn_hil.interface.messages import MessageError
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

logger = logging.getLogger(__name__)

# Every joint Baxter reports on /robot/joint_states (its URDF's movable joints).
BAXTER_JOINTS = (
    "head_nod",
    "head_pan",
    *(
        f"{side}_{joint}"
        for side in ("left", "right")
        for joint in ("e0", "e1", "s0", "s1", "w0", "w1", "w2")
    ),
    "torso_t0",
    "l_gripper_l_finger_joint",
    "l_gripper_r_finger_joint",
    "r_gripper_l_finger_joint",
    "r_gripper_r_finger_joint",
)


@dataclass(frozen=True)
class BaxterConfig:
    """How the Baxter backend talks to the robot.

    Attributes:
        limb: 'right' (the planner plans the right arm).
        mode: 'POSITION', 'VELOCITY' or 'RAW_POSITION' (JointCommand modes).
        rate_hz: JointCommand rate while a trajectory runs, 100–800 Hz.
        command_timeout_s: Baxter holds position when commands stop this long (its default 0.2).
        velocity_gain: 1/s, position-error feedback added in VELOCITY mode (the sum is
            clipped to the joints' velocity limits).
        gripper_id: the gripper's hardware id (EndEffectorState.id on
            /robot/end_effector/<limb>_gripper/state; 65538 for the electric gripper).
        state_timeout_s: joint states silent this long, or stamped this long ago, are a fault
            (Baxter sends 100 Hz; `JointFeed`).
        startup_timeout_s: how long connecting waits for the first joint states.
        return_speed: share of the limits used to drive home after a throw.
        position_speed_ratio: the share of each joint's maximum speed Baxter may use in
            POSITION mode (set at connect and before every motion; Baxter's own default 0.3
            would slow every throw).
    """

    limb: str = "right"
    mode: str = "POSITION"
    rate_hz: float = 100.0
    command_timeout_s: float = 0.2
    velocity_gain: float = 5.0
    gripper_id: int = 65538
    state_timeout_s: float = 0.1
    startup_timeout_s: float = 3.0
    return_speed: float = 0.5
    position_speed_ratio: float = 1.0

    def __post_init__(self) -> None:
        problems = []
        if self.limb != "right":
            problems.append(
                f"limb must be 'right' (the planner plans the right arm), got {self.limb!r}"
            )
        if self.mode not in ros1.MODES:
            problems.append(f"mode must be one of {sorted(ros1.MODES)}, got {self.mode!r}")
        if not 100 <= self.rate_hz <= 800:
            problems.append(f"rate_hz must be within 100–800 Hz, got {self.rate_hz}")
        for name in ("command_timeout_s", "state_timeout_s", "startup_timeout_s", "velocity_gain"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("return_speed", "position_speed_ratio"):
            if not 0 < getattr(self, name) <= 1:
                problems.append(f"{name} must be in (0, 1], got {getattr(self, name)}")
        if problems:
            raise ConfigError("; ".join(problems))


class BaxterDriver(RosArmDriver):
    """Baxter's right arm through zenoh-bridge-ros1 (module docstring).

    Args:
        model: the Baxter model.
        session: an open zenoh session reaching the bridge.
        config: `BaxterConfig`.
    """

    backend = "baxter"

    def __init__(self, model: BaxterModel, session, config: BaxterConfig | None = None) -> None:
        self.config = config or BaxterConfig()
        arm = tuple(f"{self.config.limb}_{name.split('_', 1)[1]}" for name in RIGHT_ARM_JOINTS)
        super().__init__(
            model,
            session,
            JointFeed(arm, self.config.state_timeout_s, expected=BAXTER_JOINTS),
            self.config.rate_hz,
            self.config.return_speed,
            self.config.startup_timeout_s,
        )
        self.keys = ros1.baxter_keys(self.config.limb)
        self._mode = ros1.MODES[self.config.mode]
        self._sequence = 0

    def _declare(self) -> None:
        # Commands to the robot are never dropped when the link is busy (zenoh's default drops
        # on a full queue): a lost gripper command left the ball in the hand under load.
        self._command = self.session.declare_publisher(
            self.keys["command"], congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._gripper_out = self.session.declare_publisher(
            self.keys["gripper"], congestion_control=zenoh.CongestionControl.BLOCK
        )
        timeout = self.session.declare_publisher(self.keys["timeout"])
        self._speed_ratio = self.session.declare_publisher(
            self.keys["speed_ratio"], congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._declared += [
            self._command,
            self._gripper_out,
            timeout,
            self._speed_ratio,
            self.session.declare_subscriber(self.keys["states"], self._on_states),
        ]
        timeout.put(_float64(self.config.command_timeout_s))
        self._put_speed_ratio()

    def _put_speed_ratio(self) -> None:
        """Set the limb's position speed ratio: at connect, and again before every motion, as
        the ratio persists on the robot until anyone sets another (a reset Baxter is at 0.3)."""
        self._speed_ratio.put(_float64(self.config.position_speed_ratio))

    def _on_states(self, sample) -> None:
        try:
            msg = ros1.decode(sample.payload.to_bytes(), ros1.JOINT_STATE)
        except MessageError as exc:
            self.bad_messages += 1
            logger.warning("bad joint states from the robot: %s", exc)
            return
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.feed.update(stamp, msg.name, msg.position, msg.velocity)

    def _send(self, mode: int, values: np.ndarray) -> None:
        msg = ros1.message_type(ros1.JOINT_COMMAND)(
            mode=mode,
            command=np.ascontiguousarray(values, np.float64),
            names=list(self.feed.arm_joints),
        )
        self._command.put(ros1.encode(msg))

    def _begin(self, trajectory: JointTrajectory) -> float:
        self._put_speed_ratio()
        return time.time()

    def _tick(self, trajectory: JointTrajectory, t: float, q: np.ndarray) -> None:
        q_ref, qd_ref = (x[0] for x in trajectory.interpolate(np.array([t]))[:2])
        if self._mode == ros1.VELOCITY_MODE:
            # Within the joints' velocity limits, however far behind the arm is: the feedback
            # on a lagging arm (a loaded host, stale joint states) asked for several times the
            # limits, and the arm it drove ended up to 3 rad off its start pose.
            top = self.limits.velocity
            command = qd_ref + self.config.velocity_gain * (q_ref - q)
            self._send(self._mode, np.clip(command, -top, top))
        else:
            self._send(self._mode, q_ref)

    def _hold(self, q: np.ndarray) -> None:
        self._send(ros1.POSITION_MODE, q)

    def _gripper(self, open_: bool) -> None:
        self._sequence += 1
        msg = ros1.message_type(ros1.END_EFFECTOR_COMMAND)(
            id=self.config.gripper_id,
            command="go",
            args=json.dumps({"position": 100.0 if open_ else 0.0}),
            sender="gpn-hil",
            sequence=self._sequence,
        )
        self._gripper_out.put(ros1.encode(msg))


def _float64(value: float) -> bytes:
    """`value` as a serialised std_msgs/Float64."""
    return ros1.encode(ros1.message_type(ros1.FLOAT64)(data=float(value)))
