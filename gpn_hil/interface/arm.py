"""The arm side of the contract: the `ArmDriver` every backend implements, the safety checks
that every backend shares, and the conversions to and from the wire.

A backend (the pybullet emulator, a Baxter behind zenoh-bridge-ros1, a ros2_control arm) only
implements `ArmDriver`; `gpn_hil.drivers.server.DriverServer` serves it on zenoh, with the
same validation, watchdog and e-stop whichever backend it is, and `ArmClient` is all the planner
knows of it.

Safety checks on a throw command, in order, each with its own reason:

- joint names: exactly the driver's joints (any order; reordered), ≥ 2 points;
- every point has 7 positions and 7 velocities, all finite;
- time_from_start starts at 0 and strictly increases;
- positions inside the joint limits, |velocity| inside the velocity limits (exact URDF values);
- release time inside the trajectory;
- the first point within `max_start_jump` rad of the arm's present position;
- the command is not stale: stamped at most `max_age_s` ago (clocks of planner and driver hosts
  must agree to well under that; NTP does).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from gpn_hil.interface.messages import header, message_type, seconds
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.baxter import BaxterModel, JointLimits
from gpn_hil.robot.config import RIGHT_ARM_JOINTS


class DriverState(StrEnum):
    """What a driver reports on robot/status: idle (ready for a throw), executing, fault (the
    robot is unreachable or reports nonsense; nothing is sent), estop (engaged)."""

    IDLE = "idle"
    EXECUTING = "executing"
    FAULT = "fault"
    ESTOP = "estop"


class ExecutionOutcome(StrEnum):
    """How an execution ended: completed, stopped (watchdog, e-stop, fault) or collision."""

    COMPLETED = "completed"
    STOPPED = "stopped"
    COLLISION = "collision"


# monitor(t, q, qd) -> keep going? Called by a backend at its control rate during a throw.
Monitor = Callable[[float, np.ndarray, np.ndarray], bool]


class CommandRejectedError(ValueError):
    """A throw command that fails a safety check; the message is the reason reported."""


@dataclass(frozen=True)
class SafetySettings:
    """Limits every driver enforces before anything moves, and while it moves.

    Attributes:
        max_start_jump: rad, how far the first point may be from the present position.
        max_age_s: a command stamped longer ago than this is stale.
        watchdog_s: mid-throw, the planner's heartbeat may be silent this long before the arm
            holds its position.
    """

    max_start_jump: float = 0.05
    max_age_s: float = 1.0
    watchdog_s: float = 0.25


@dataclass(frozen=True)
class ExecutionReport:
    """How a throw ended on the arm.

    Attributes:
        outcome: how it ended.
        reason: what stopped it or what it hit ('' if it completed cleanly).
        release_time: s after the start the gripper opened, or None if it never did.
    """

    outcome: str
    reason: str = ""
    release_time: float | None = None


class ArmDriver(ABC):
    """A robot arm that executes throws (lerobot's Robot, for throwing).

    Implementations: `robot_emulator.driver.EmulatorDriver` (pybullet), and real-arm backends.
    Every method may be called from the serving thread; `stop` also from another thread while
    `execute` runs, and must make `execute` return promptly with the arm holding position.
    """

    backend: str = "abstract"

    def __init__(self, model: BaxterModel) -> None:
        self.model = model
        self.joint_names: tuple[str, ...] = RIGHT_ARM_JOINTS
        # What commands are checked against; a backend may narrow them from its config.
        self.limits: JointLimits = model.limits

    @abstractmethod
    def connect(self) -> None:
        """Open the connection to the arm; raises ConnectionError with the reason."""

    @abstractmethod
    def joint_state(self) -> tuple[float, np.ndarray, np.ndarray]:
        """The latest (time s, positions (7,), velocities (7,)) of the arm."""

    @abstractmethod
    def execute(
        self, throw_id: int, trajectory: JointTrajectory, release_time: float, monitor: Monitor
    ) -> ExecutionReport:
        """Run a validated throw to its end, calling `monitor` at the control rate; when the
        monitor returns False, hold position and return."""

    @abstractmethod
    def stop(self) -> None:
        """Stop at once and hold position (e-stop)."""

    def home(self, monitor: Monitor) -> ExecutionReport:
        """Drive to the start pose, asking `monitor` at the control rate; a backend whose arm
        is always back at the start pose after a throw (the emulator) has nothing to do."""
        return ExecutionReport(ExecutionOutcome.COMPLETED)

    def set_obstacles(self, boxes: tuple) -> bool:
        """Place obstacles in the arm's world; False if the backend has no world to place
        them in (a real arm: the obstacles are physical)."""
        return False

    def fault(self) -> str | None:
        """Why the arm cannot move now (a backend-level fault), or None."""
        return None

    @abstractmethod
    def close(self) -> None:
        """Release the connection."""


def validate_throw(
    msg,
    limits: JointLimits,
    present: np.ndarray,
    settings: SafetySettings,
    now: float | None = None,
) -> tuple[JointTrajectory, float]:
    """A ThrowCommand's trajectory (canonical joint order) and release time, once it passes
    every safety check (module docstring).

    Args:
        msg: gpn_hil_msgs/msg/ThrowCommand.
        limits: the driver's joint limits (`ArmDriver.limits`).
        present: (7,) the arm's present joint positions, rad.
        settings: `SafetySettings`.
        now: the driver's clock (time.time()) for the staleness check.

    Raises:
        CommandRejectedError: naming the check that failed and the offending values.
    """
    now = time.time() if now is None else now
    age = now - seconds(msg.header.stamp)
    if age > settings.max_age_s:
        raise CommandRejectedError(
            f"stale command: sent {age:.2f} s ago (max {settings.max_age_s} s)"
        )
    names = list(msg.trajectory.joint_names)
    if sorted(names) != sorted(RIGHT_ARM_JOINTS) or len(names) != 7:
        raise CommandRejectedError(
            f"joint names {names} are not the right arm's {RIGHT_ARM_JOINTS}"
        )
    order = [names.index(n) for n in RIGHT_ARM_JOINTS]
    points = msg.trajectory.points
    if len(points) < 2:
        raise CommandRejectedError(f"a trajectory needs at least 2 points, got {len(points)}")
    for i, point in enumerate(points):
        if len(point.positions) != 7 or len(point.velocities) != 7:
            raise CommandRejectedError(
                f"point {i} has {len(point.positions)} positions and {len(point.velocities)} "
                "velocities; 7 each are needed"
            )
    positions = np.array([p.positions for p in points], float)[:, order]
    velocities = np.array([p.velocities for p in points], float)[:, order]
    times = np.array([seconds(p.time_from_start) for p in points])
    if not (np.isfinite(positions).all() and np.isfinite(velocities).all()):
        bad = int(
            np.flatnonzero(~np.isfinite(positions).all(1) | ~np.isfinite(velocities).all(1))[0]
        )
        raise CommandRejectedError(f"point {bad} contains NaN or infinite values")
    if abs(times[0]) > 1e-9 or (np.diff(times) <= 0).any():
        raise CommandRejectedError("time_from_start must start at 0 and strictly increase")
    for name, values, low, high in (
        ("position", positions, limits.lower, limits.upper),
        ("velocity", velocities, -limits.velocity, limits.velocity),
    ):
        outside = (values < low - 1e-9) | (values > high + 1e-9)
        if outside.any():
            k, j = (int(v[0]) for v in np.nonzero(outside))
            raise CommandRejectedError(
                f"point {k} ({times[k]:.3f} s): {RIGHT_ARM_JOINTS[j]} {name} {values[k, j]:.4f} "
                f"is outside [{low[j]:.4f}, {high[j]:.4f}]"
            )
    release = float(msg.release_time)
    if not (math.isfinite(release) and 0.0 <= release <= times[-1]):
        raise CommandRejectedError(
            f"release time {release} is outside the trajectory [0, {times[-1]:.3f}] s"
        )
    jump = np.abs(positions[0] - np.asarray(present, float))
    if jump.max() > settings.max_start_jump:
        j = int(np.argmax(jump))
        raise CommandRejectedError(
            f"the first point is {jump[j]:.4f} rad from {RIGHT_ARM_JOINTS[j]}'s present position "
            f"(max {settings.max_start_jump} rad)"
        )
    trajectory = JointTrajectory(
        times, positions, velocities, np.zeros_like(positions), RIGHT_ARM_JOINTS
    )
    return trajectory, release


def joint_trajectory_msg(
    stamp: float, joint_names, times, positions, velocities, frame_id: str = "base"
):
    """trajectory_msgs/msg/JointTrajectory of (K,) times and (K, 7) positions and velocities,
    stamped `stamp` s (0: start now, as ROS 2 controllers read it)."""
    point, duration = (
        message_type("trajectory_msgs/msg/JointTrajectoryPoint"),
        message_type("builtin_interfaces/msg/Duration"),
    )
    points = []
    for t, q, qd in zip(times, positions, velocities, strict=True):
        whole = math.floor(t)
        points.append(
            point(
                positions=np.array(q, np.float64),  # copies: a message owns its arrays
                velocities=np.array(qd, np.float64),
                accelerations=np.zeros(0),
                effort=np.zeros(0),
                time_from_start=duration(
                    sec=int(whole), nanosec=min(round((t - whole) * 1e9), 999_999_999)
                ),
            )
        )
    return message_type("trajectory_msgs/msg/JointTrajectory")(
        header=header(stamp, frame_id), joint_names=list(joint_names), points=points
    )


def throw_command(
    throw_id: int, trajectory: JointTrajectory, release_time: float, sent: float | None = None
):
    """gpn_hil_msgs/msg/ThrowCommand for a trajectory (stamped now unless `sent` is given)."""
    stamp = time.time() if sent is None else sent
    return message_type("gpn_hil_msgs/msg/ThrowCommand")(
        header=header(stamp, "base"),
        throw_id=throw_id,
        trajectory=joint_trajectory_msg(
            stamp,
            trajectory.joint_names,
            trajectory.times,
            trajectory.positions,
            trajectory.velocities,
        ),
        release_time=float(release_time),
    )


def joint_state_msg(stamp: float, names: tuple[str, ...], q: np.ndarray, qd: np.ndarray):
    """sensor_msgs/msg/JointState."""
    return message_type("sensor_msgs/msg/JointState")(
        header=header(stamp, "base"),
        name=list(names),
        position=np.array(q, np.float64),  # copies: a message owns its arrays
        velocity=np.array(qd, np.float64),
        effort=np.zeros(0),
    )
