"""The arm side of the contract: the `ArmDriver` every backend implements, the safety checks
that every backend shares, and the conversions to and from the wire.

A backend (the pybullet emulator, a Baxter behind zenoh-bridge-ros1, a ros2_control arm) only
implements `ArmDriver`; `gpn_hil.drivers.server.DriverServer` serves it on zenoh, with the
same validation, watchdog and e-stop whichever backend it is, and `ArmClient` is all the planner
knows of it.

Safety checks on a throw command, in order, each with its own reason:

- the command is not stale: stamped at most `max_age_s` ago and at most
  `messages.MAX_FUTURE_S` ahead (clocks of planner and driver hosts must agree to well under
  that; NTP does);
- joint names: exactly the driver's joints (any order; reordered), ≥ 2 points;
- every point has 7 positions and 7 velocities, all finite;
- time_from_start starts at 0 and strictly increases;
- the command lasts at most `SafetySettings.max_duration_s` (30 s; a throw lasts 1–3 s);
- consecutive points at least `MIN_SEGMENT_S` (0.1 ms) apart;
- positions inside the joint limits, |velocity| inside the velocity limits (exact URDF values);
- the motion between consecutive points inside the limits (`check_motion`): the implied
  velocity |Δq|/Δt and acceleration |Δv|/Δt of each segment, the implied jerk between
  consecutive segments, stated velocities consistent with the positions, and the
  acceleration the positions themselves imply, from the first point's velocity to the last's;
- consecutive points at most `MAX_SEGMENT_S` (20 ms) apart: the driver follows straight lines
  between samples, whose corners only stay small when the samples are close (the planner
  sends 5 ms);
- the command starts and ends at rest (|velocity| ≤ `REST_SPEED` at the first and last point):
  the arm is at rest before a throw and must be after it;
- release time inside the trajectory;
- the first point within `max_start_jump` rad of the arm's present position.

Each refusal says which check failed and, for a joint, which joint, point or segment (indices
and times) and by how much (value against limit).

The motion checks exist because a driver interpolates linearly between samples
(`JointTrajectory.interpolate`): a command whose every sample is inside the limits can still
jump 1 rad in 10 ms, which the arm follows at 100 rad/s (issue #17). They are mean-value bounds
that hold exactly for any trajectory that really respects the limits (|q̇| ≤ v_max, |q̈| ≤ a_max,
|q⃛| ≤ j_max), whatever its sampling, so a genuine ruckig throw is never refused. For a segment
of Δt = t_{k+1} − t_k, Δq = q_{k+1} − q_k, Δv = v_{k+1} − v_k of one joint:

- velocity: |Δq| / Δt ≤ v_max (Δq/Δt is the mean velocity over the segment);
- acceleration: |Δv| / Δt ≤ a_max (the mean acceleration ā_k = Δv/Δt);
- jerk: |ā_{k+1} − ā_k| ≤ j_max · (Δt_k + Δt_{k+1}) / 2 (two means of an acceleration whose
  slope is within ±j_max over adjacent intervals; equality for a constant jerk), reported as the
  implied jerk 2 |ā_{k+1} − ā_k| / (Δt_k + Δt_{k+1});
- acceleration of the positions themselves: consecutive mean velocities Δq_k/Δt_k differ by
  ≤ a_max · (Δt_k + Δt_{k+1}) / 2, and the first and last by ≤ a_max · Δt / 2 from the stated
  velocity at rest (so a command cannot start by jumping to speed, whatever velocities it
  states: the linear interpolation a driver follows has exactly these velocity steps);
- consistency: |Δq − (v_k + v_{k+1})/2 · Δt| ≤ a_max · Δt² / 4 (the trapezoid rule's error for a
  velocity whose slope is within ±a_max; equality for a velocity rising at a_max and falling
  back), which stated velocities that are not the motion's own break.

Each bound is allowed `MOTION_TOLERANCE` (1 %) relative, plus what the encoding and ruckig's
precision can move it by: time_from_start travels in whole nanoseconds (each Δt off by up to
`TIME_ROUNDING_S`, 1 ns), and a sampled state may differ from the motion's by ruckig's precision
(`POSITION_SLACK`, `VELOCITY_SLACK`: 1e-8 rad and rad/s; the release sample is the policy's state
exactly, which ruckig reaches within that). Measured on 3,000 of the shipped repertoire's throws
and 1,355 random valid policies, retimed and sampled as the planner daemon sends them (5 ms) and
at 1 ms, after a CDR round trip: velocity, acceleration and jerk reach their limits (ruckig rides
them) and exceed them by at most 3e-6 relative (the nanosecond rounding over a short segment
before the release); the consistency error reaches 49 % of its bound, on a 0.1 ms segment before
the release (ruckig's 1e-8 rad there). Against the bounds with the tolerance and slack, the
largest ratio is 0.990 (velocity, acceleration, jerk) and 0.23 (consistency). 1 % is far above
what a genuine throw needs and far below anything that matters to the arm. The slack terms are
what make segments shorter than `MIN_SEGMENT_S` unjudgeable (over 1 ns they read as rad/s),
hence that minimum.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from gpn_hil.interface.messages import (
    MessageError,
    decode,
    header,
    message_type,
    seconds,
    stamp_problem,
)
from gpn_hil.motion.trajectory import MIN_SEGMENT_S, JointTrajectory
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
        max_duration_s: s, the longest command accepted (its last time_from_start). A throw,
            approach and follow-through, lasts 0.9–2.8 s (the shipped repertoire); 30 s leaves
            room for slow, careful motions and refuses nonsense (a command lasting 2³¹ s).
    """

    max_start_jump: float = 0.05
    max_age_s: float = 1.0
    watchdog_s: float = 0.25
    max_duration_s: float = 30.0


MAX_SEGMENT_S = 0.02
"""s, the longest time between consecutive points of a command (the planner sends 5 ms)."""
REST_SPEED = 1e-3
"""rad/s, the largest |velocity| at a command's first and last point (ruckig plans from and to
rest exactly)."""


MOTION_TOLERANCE = 0.01
"""Relative tolerance on each motion bound (`check_motion`): 1 %."""
TIME_ROUNDING_S = 1e-9
"""s, how far a Δt may be from the sender's: time_from_start is whole nanoseconds, each point
rounded by up to 0.5 ns."""
POSITION_SLACK = 1e-8
"""rad, how far a sample's position may be from the motion's: ruckig's position precision."""
VELOCITY_SLACK = 1e-8
"""rad/s, how far a sample's velocity may be from the motion's: ruckig's velocity precision."""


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

    def check(self, trajectory: JointTrajectory, release_time: float) -> None:
        """Refuse, before anything moves, a validated command this backend cannot run (raise
        `CommandRejectedError` with the reason); every shared check has passed already. A
        backend that runs whatever passed them has nothing to add."""
        return None

    @abstractmethod
    def close(self) -> None:
        """Release the connection."""


# How `validate_throw` words the refusal of a trajectory that does not start where the arm is
# (the arm stopped away from the start pose): a client that sees it may home the arm and resend.
_AWAY_FROM_ARM = "'s present position"


def starts_away_from_the_arm(reason: str) -> bool:
    """Whether a driver's refusal `reason` is `validate_throw`'s for a trajectory whose first
    point is farther than `SafetySettings.max_start_jump` from the arm's present position."""
    return "the first point is" in reason and _AWAY_FROM_ARM in reason


# How the driver server words a home on robot/status, so that a client that asked for one
# (`ArmCommands.home`) can tell a refused or failed home at once instead of waiting it out: the
# reason while the arm drives home, the start of a refused home's reason, and the start of the
# reason once the move has ended ("home: completed", "home: stopped <why>").
HOMING_REASON = "driving to the start pose"
HOME_REFUSED = "home refused"
HOME_ENDED = "home: "


def home_ended_reason(report: ExecutionReport) -> str:
    """The idle driver's reason once a home move has ended as `report` says."""
    return f"{HOME_ENDED}{report.outcome} {report.reason}".strip()


@dataclass
class HomeProgress:
    """What the driver's statuses have said about one home command, read from every status as
    it arrives (`follow`), so that none is missed between two polls: how a client that asked
    for a home (`gpn_hil.hil.arm_commands.ArmCommands.home`, the conformance suite's
    `check_home`) reads the wording above.

    Statuses are ordered by their stamps (the driver's clock): its 10 Hz status thread may send
    one built before the home began after one built once it had, and one built after the move
    ended may arrive before the one saying it began. The driver's statuses do not say whose
    home it runs, so another client's home that runs meanwhile is followed as this one.

    Attributes:
        rejected_before: the driver's refusal count when the home was put.
        refusal: the driver's reason, if it refused the home.
        moving_since: stamp (s) of the first "driving to the start pose" status, or None.
        ended: "<state> (<reason>)" of the move's end stamped from then on ("" before).
    """

    rejected_before: int
    refusal: str = ""
    moving_since: float | None = None
    ended: str = ""
    # The latest end-like status (stamp, text), kept for a "driving" one that arrives after it.
    _last_end: tuple[float, str] | None = field(default=None, init=False, repr=False)

    def follow(self, status) -> None:
        """Take in one gpn_hil_msgs/msg/DriverStatus."""
        stamp = seconds(status.header.stamp)
        if status.rejected > self.rejected_before and status.reason.startswith(HOME_REFUSED):
            self.refusal = self.refusal or status.reason
        elif status.state == DriverState.EXECUTING and status.reason == HOMING_REASON:
            if self.moving_since is None or stamp < self.moving_since:
                self.moving_since = stamp
        # The move's own end, or what stops it; not a refusal of some other message, which
        # changes the reason of an executing driver.
        elif (status.state == DriverState.IDLE and status.reason.startswith(HOME_ENDED)) or (
            status.state in (DriverState.ESTOP, DriverState.FAULT)
        ):
            self._last_end = (stamp, f"{status.state} ({status.reason})")
        end = self._last_end
        if (
            not self.ended
            and end is not None
            and self.moving_since is not None
            and end[0] >= self.moving_since
        ):
            self.ended = end[1]

    @property
    def ended_short(self) -> bool:
        """The driver ran the home to its end, idle, and it did not arrive (its backend said
        so): not a refusal, an e-stop or a fault."""
        return self.ended.startswith(f"{DriverState.IDLE} ({HOME_ENDED}") and not self.completed

    @property
    def completed(self) -> bool:
        """The driver said the move ended with the arm at the start pose ("home: completed")."""
        return self.ended.startswith(f"{DriverState.IDLE} ({HOME_ENDED}completed")

    def failure(self) -> str:
        """Why the home has not brought the arm back, as the driver said ("": nothing yet)."""
        if self.refusal:
            return self.refusal  # "home refused: the driver is ..."
        if self.ended and not self.completed:
            return f"the home move ended short: driver {self.ended}"
        return ""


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
    problem = stamp_problem(seconds(msg.header.stamp), now, settings.max_age_s)
    if problem is not None:
        raise CommandRejectedError(f"command {problem}")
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
    if times[-1] > settings.max_duration_s:
        raise CommandRejectedError(
            f"the trajectory lasts {times[-1]:.3f} s, longer than the maximum "
            f"{settings.max_duration_s} s"
        )
    # A segment sent MIN_SEGMENT_S long arrives up to 1 ns shorter (and a float's rounding).
    durations = np.diff(times)
    too_short = durations < MIN_SEGMENT_S - 2 * TIME_ROUNDING_S
    if too_short.any():
        k = int(np.argmax(too_short))
        raise CommandRejectedError(
            f"{_segment(times, k)} lasts {durations[k] * 1e3:.6f} ms, shorter than the minimum "
            f"{MIN_SEGMENT_S * 1e3} ms between points"
        )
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
    check_motion(times, positions, velocities, limits)
    too_long = durations > MAX_SEGMENT_S + 2 * TIME_ROUNDING_S
    if too_long.any():
        k = int(np.argmax(too_long))
        raise CommandRejectedError(
            f"{_segment(times, k)} lasts {durations[k] * 1e3:.3f} ms, longer than the maximum "
            f"{MAX_SEGMENT_S * 1e3:g} ms between points"
        )
    for which, k in (("first", 0), ("last", -1)):
        moving = np.abs(velocities[k]) > REST_SPEED
        if moving.any():
            j = int(np.argmax(np.abs(velocities[k])))
            raise CommandRejectedError(
                f"the {which} point is not at rest: {RIGHT_ARM_JOINTS[j]} velocity "
                f"{velocities[k, j]:+.4f} rad/s (max |{REST_SPEED:g}| rad/s)"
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
            f"the first point is {jump[j]:.4f} rad from {RIGHT_ARM_JOINTS[j]}{_AWAY_FROM_ARM} "
            f"(max {settings.max_start_jump} rad)"
        )
    trajectory = JointTrajectory(
        times, positions, velocities, np.zeros_like(positions), RIGHT_ARM_JOINTS
    )
    return trajectory, release


def _segment(times: np.ndarray, k: int) -> str:
    return f"segment {k}–{k + 1} (t = {times[k]:.4f}–{times[k + 1]:.4f} s)"


def _first_excess(ratio: np.ndarray) -> tuple[int, int] | None:
    """(segment, joint) of the earliest row of (S, 7) `ratio` with a value over 1, and the joint
    most over in it; None if none is."""
    over = ratio > 1.0
    if not over.any():
        return None
    k = int(np.argmax(over.any(axis=1)))
    return k, int(np.argmax(np.where(over[k], ratio[k], -np.inf)))


def check_motion(
    times: np.ndarray, positions: np.ndarray, velocities: np.ndarray, limits: JointLimits
) -> None:
    """Refuse motion between consecutive samples beyond the limits (module docstring).

    Args:
        times: (K,) s, strictly increasing, as received (whole nanoseconds), K ≥ 2.
        positions, velocities: (K, 7), rad and rad/s, in the order of `RIGHT_ARM_JOINTS`.
        limits: velocity, acceleration and jerk limits.

    Raises:
        CommandRejectedError: naming the joint, the segment (point indices, times) and the
            implied value against its limit, for the first segment that exceeds one.
    """
    names = RIGHT_ARM_JOINTS
    eps, loose = TIME_ROUNDING_S, 1.0 + MOTION_TOLERANCE
    dt = np.diff(times)[:, None]  # (S, 1)
    dq, dv = np.diff(positions, axis=0), np.diff(velocities, axis=0)  # (S, 7)
    v_max, a_max, j_max = limits.velocity, limits.acceleration, limits.jerk

    # Velocity: |Δq| ≤ v_max·Δt, the received Δt short of the sent one by up to eps.
    ratio = np.abs(dq) / (loose * v_max * (dt + eps) + 2 * POSITION_SLACK)
    if (hit := _first_excess(ratio)) is not None:
        k, j = hit
        raise CommandRejectedError(
            f"{_segment(times, k)}: {names[j]} moves {dq[k, j]:+.4f} rad in "
            f"{dt[k, 0] * 1e3:.3f} ms, an implied velocity of {abs(dq[k, j]) / dt[k, 0]:.4f} "
            f"rad/s over its limit {v_max[j]:.4f} rad/s"
        )

    # Acceleration: |Δv| ≤ a_max·Δt.
    ratio = np.abs(dv) / (loose * a_max * (dt + eps) + 2 * VELOCITY_SLACK)
    if (hit := _first_excess(ratio)) is not None:
        k, j = hit
        raise CommandRejectedError(
            f"{_segment(times, k)}: {names[j]}'s velocity changes by {dv[k, j]:+.4f} rad/s in "
            f"{dt[k, 0] * 1e3:.3f} ms, an implied acceleration of "
            f"{abs(dv[k, j]) / dt[k, 0]:.4f} rad/s² over its limit {a_max[j]:.4f} rad/s²"
        )

    # Jerk: consecutive mean accelerations ā_k = Δv_k/Δt_k differ by ≤ j_max·(Δt_k + Δt_{k+1})/2.
    # Each ā_k may be off the sent motion's by 2·VELOCITY_SLACK/Δt_k (the velocities) plus
    # (|Δv_k| + 2·VELOCITY_SLACK)·eps/(Δt_k·(Δt_k − eps)) (the time rounding).
    if len(dt) >= 2:
        mean_acc = dv / dt
        off = (2 * VELOCITY_SLACK + (np.abs(dv) + 2 * VELOCITY_SLACK) * eps / (dt - eps)) / dt
        span = (dt[:-1] + dt[1:]) / 2  # (S − 1, 1)
        change = np.abs(np.diff(mean_acc, axis=0))
        ratio = change / (loose * j_max * (span + eps) + off[:-1] + off[1:])
        if (hit := _first_excess(ratio)) is not None:
            k, j = hit
            raise CommandRejectedError(
                f"segments {k}–{k + 1}–{k + 2} (t = {times[k]:.4f}–{times[k + 1]:.4f}–"
                f"{times[k + 2]:.4f} s): {names[j]}'s mean acceleration goes from "
                f"{mean_acc[k, j]:.4f} to {mean_acc[k + 1, j]:.4f} rad/s², an implied jerk of "
                f"{change[k, j] / span[k, 0]:.2f} rad/s³ over its limit {j_max[j]:.2f} rad/s³"
            )

    # Consistency: |Δq − (v_k + v_{k+1})/2·Δt| ≤ a_max·Δt²/4, the trapezoid rule's error bound;
    # the stated velocities may be off by VELOCITY_SLACK, the positions by POSITION_SLACK.
    implied = (velocities[:-1] + velocities[1:]) / 2 * dt
    mismatch = np.abs(dq - implied)
    allowed = (
        loose * a_max * (dt + eps) ** 2 / 4
        + (np.abs(implied) / dt + VELOCITY_SLACK) * eps
        + 2 * POSITION_SLACK
        + VELOCITY_SLACK * dt
    )
    if (hit := _first_excess(mismatch / allowed)) is not None:
        k, j = hit
        raise CommandRejectedError(
            f"{_segment(times, k)}: {names[j]}'s stated velocities {velocities[k, j]:.4f} and "
            f"{velocities[k + 1, j]:.4f} rad/s do not match its motion: it moves "
            f"{dq[k, j]:+.4g} rad where they imply {implied[k, j]:+.4g} rad, "
            f"{mismatch[k, j]:.4g} rad apart, more than the {a_max[j] * dt[k, 0] ** 2 / 4:.4g} "
            f"rad its acceleration limit {a_max[j]:.4f} rad/s² allows"
        )

    # Acceleration of the positions: the mean velocities w_k = Δq_k/Δt_k, with the stated
    # velocities at the first and last point before and after them, differ by ≤ a_max times
    # the time between their midpoints. Each w_k may be off by 2·POSITION_SLACK/Δt_k plus
    # |Δq_k|·eps/(Δt_k·(Δt_k − eps)) (the time rounding).
    mean_velocity = np.vstack([velocities[:1], dq / dt, velocities[-1:]])  # (S + 2, 7)
    off = np.vstack(
        [
            np.full((1, 7), VELOCITY_SLACK),
            (2 * POSITION_SLACK + np.abs(dq) * eps / (dt - eps)) / dt,
            np.full((1, 7), VELOCITY_SLACK),
        ]
    )
    halves = np.vstack([dt[:1] / 2, (dt[:-1] + dt[1:]) / 2, dt[-1:] / 2])  # (S + 1, 1)
    change = np.abs(np.diff(mean_velocity, axis=0))
    ratio = change / (loose * a_max * (halves + eps) + off[:-1] + off[1:])
    if (hit := _first_excess(ratio)) is not None:
        k, j = hit
        where = (
            f"at the start (t = 0, to {times[1]:.4f} s)"
            if k == 0
            else f"at the end (t = {times[-2]:.4f} s to {times[-1]:.4f} s)"
            if k == len(dt)
            else f"at point {k} (t = {times[k]:.4f} s)"
        )
        raise CommandRejectedError(
            f"{where}: {names[j]}'s velocity steps from {mean_velocity[k, j]:+.4f} to "
            f"{mean_velocity[k + 1, j]:+.4f} rad/s as its positions go, an implied acceleration "
            f"of {change[k, j] / halves[k, 0]:.4f} rad/s² over its limit {a_max[j]:.4f} rad/s²"
        )


def joint_trajectory_msg(
    stamp: float, joint_names, times, positions, velocities, frame_id: str = "base"
):
    """trajectory_msgs/msg/JointTrajectory of (K,) times and (K, 7) positions and velocities,
    stamped `stamp` s (0: start now, as ROS 2 controllers read it)."""
    point, duration = (
        message_type("trajectory_msgs/msg/JointTrajectoryPoint"),
        message_type("builtin_interfaces/msg/Duration"),
    )
    # One C-ordered copy each, whose rows the points take (the serialiser needs contiguous
    # rows): the message owns its arrays, and a copy per point made building it cost more
    # than encoding it (docs/stack.md, "Building the command").
    positions = np.array(positions, np.float64, order="C")
    velocities = np.array(velocities, np.float64, order="C")
    times = np.asarray(times, np.float64)
    whole = np.floor(times)
    nanoseconds = np.minimum(np.round((times - whole) * 1e9), 999_999_999).astype(np.int64)
    empty = np.zeros(0)
    points = [
        point(
            positions=q,
            velocities=qd,
            accelerations=empty,
            effort=empty,
            time_from_start=duration(sec=int(sec), nanosec=int(nanosec)),
        )
        for q, qd, sec, nanosec in zip(
            positions, velocities, whole.tolist(), nanoseconds.tolist(), strict=True
        )
    ]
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


def right_arm_positions(payload: bytes) -> np.ndarray | None:
    """The right arm's joint positions (7,) rad, in `RIGHT_ARM_JOINTS` order, from a
    robot/joint_states payload; None if it does not decode, lacks one of the 7 joints, or holds
    a position that is not finite."""
    try:
        state = decode(payload, "sensor_msgs/msg/JointState")
        names = list(state.name)
        positions = np.asarray(state.position, float)[[names.index(j) for j in RIGHT_ARM_JOINTS]]
    except (MessageError, ValueError, IndexError):
        return None
    return positions if np.all(np.isfinite(positions)) else None


def joint_state_msg(stamp: float, names: tuple[str, ...], q: np.ndarray, qd: np.ndarray):
    """sensor_msgs/msg/JointState."""
    return message_type("sensor_msgs/msg/JointState")(
        header=header(stamp, "base"),
        name=list(names),
        position=np.array(q, np.float64),  # copies: a message owns its arrays
        velocity=np.array(qd, np.float64),
        effort=np.zeros(0),
    )
