"""The pybullet Baxter impersonating real robots on their own wire protocols.

So that the real-arm drivers (`gpn_hil.drivers`) are tested end to end — planner → driver →
"robot" → tracker → landing, over real zenoh — the emulator here speaks what the robot and its
bridge speak, and nothing of the gpn-hil contract:

- `EmulatedBaxter`, ROS 1 as zenoh-bridge-ros1 carries it (`gpn_hil.interface.ros1`): it
  subscribes to `/robot/limb/right/joint_command` (baxter_core_msgs/JointCommand),
  `.../joint_command_timeout` and `.../set_speed_ratio` (std_msgs/Float64) and
  `/robot/end_effector/right_gripper/command` (baxter_core_msgs/EndEffectorCommand), and
  publishes `/robot/joint_states` at 100 Hz with every joint Baxter reports. POSITION and
  RAW_POSITION commands become joint-motor targets moving on from each command at the velocity
  implied by the last two (a first-order hold; `--position-targets step` holds the target at
  the command instead, `POSITION_TARGETS`); both modes are modelled alike, but for the speed
  ratio;
  VELOCITY commands are integrated. `.../set_speed_ratio` (std_msgs/Float64, clipped to [0, 1]
  as Baxter clips it, 0.3 until set, as on Baxter) slows POSITION mode, not RAW_POSITION: below
  1 the target moves toward each command at no more than that share of the joint's maximum
  speed (at 1 the joints' own dynamics are the only bound). With no command for the command
  timeout (0.2 s unless set) the arm holds where it is, as Baxter does. A gripper "go" to
  position ≥ 50 (or "release") lets go of the ball.
- `EmulatedRos2ControlArm`, ROS 2 CDR as zenoh-bridge-ros2dds carries it: a
  joint_trajectory_controller on `/joint_trajectory_controller/joint_trajectory` (a trajectory
  replaces the current one, starts at its header stamp or at once when the stamp is 0, is
  interpolated between points, and its last point is held; one with other joints is rejected),
  a forward_command_controller for the gripper (`/gripper_controller/commands`, ≥ 0.5 opens),
  `/joint_states` at 100 Hz, and the URDF on `/robot_description`, answered to zenoh queries as
  the bridge answers for a transient-local topic.

Both step the physics at 1 kHz paced to the wall clock, and publish the ball's true position
for the tracker on emulator/ground_truth with throw id 0. Everything is stamped, and commands
are followed, on the emulator's own clock: the wall time at which the stepping started plus
simulated time, as the in-process emulator backend does. A busy host steps unevenly (stalls of
5-10 ms, then bursts of steps 0.2 ms apart); stamped with the wall time of each step, a ball
in free flight no longer fell at g in its stamps, and the tracker ended the flight in the air
("blocked at 1.4 m height"). A gripper command takes effect when this clock reaches the wall
time it arrived at, and the clock never jumps while the ball flies. Like a real robot and
mocap, they do not know the planner's throw ids (the tracker takes those from the driver's
status). Closing the gripper at rest after a throw puts a new ball in it (the operator hands it
one).

Faults for tests, on `emulator/faults` (JSON {"joint_states": ...}): "normal", "silent" (stop
publishing), "nan" (NaN positions), "renamed" (a wrong joint name), "stale" and "future" (states
stamped `FAULT_STAMP_OFFSET_S` behind or ahead of the robot's clock).

With a reality gap (`--reality-gap`, as the in-process emulator's) the impersonated robot
differs from the ideal emulator as a real one does, so the whole stack can be measured where
a replayed throw does not land where it was planned.

    python -m robot_emulator.wire_robots --robot baxter --listen tcp/127.0.0.1:7447
        [--reality-gap baxter]
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from gpn_hil.interface import messages, ros1
from gpn_hil.interface.arm import joint_state_msg
from gpn_hil.interface.bus import add_endpoint_arguments, open_session
from gpn_hil.interface.lifecycle import configure_logging, freeze_startup_heap, stop_on_signals
from gpn_hil.interface.messages import MessageError
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.baxter import BaxterModel, source_urdf_path
from gpn_hil.robot.config import RIGHT_ARM_JOINTS
from robot_emulator.reality_gap import RealityGap, log_gap
from robot_emulator.world import ArmRun, BaxterEmulator, EmulatorConfig

if TYPE_CHECKING:
    import zenoh

logger = logging.getLogger(__name__)

FAULTS_KEY = "emulator/faults"
STATE_PERIOD_S = 0.01  # joint states at 100 Hz
TRUTH_PERIOD_S = 0.01  # ground truth in 10 ms batches
REST_SPEED = 0.05  # m/s: a landed ball slower than this is at rest
# s after the ball first touches something before the clock may catch up while it still moves:
# the tracker confirms a stop in the air within 0.06 s, and a ball stopped 1.4 m up falls for
# 0.53 s (`_clock_may_jump`).
SETTLE_AFTER_CONTACT_S = 0.6
MIN_COMMAND_GAP_S = 0.001  # closer commands give no velocity estimate (800 Hz is 1.25 ms)
# How the emulated Baxter makes joint targets of position commands between commands. Which
# Baxter's controller does is not published; the two bound it. "step" is the command itself
# with the slope of the last two as the velocity target: the joints are then told to stay and
# to move at once, and their velocity ripples at the command rate (79 % off at release on ideal
# 100 Hz timing, `benchmarks/position_targets.py`; on the wire, `wire_landing_error.py`).
# "hold" moves the target on from the command at that slope, so position and velocity agree,
# as Rethink's later Intera controller does with the velocities its trajectory mode is sent
# ("extrapolate between commanded positions", intera_interface Limb.set_joint_trajectory).
POSITION_TARGETS = ("hold", "step")
# How far a first-order hold carries the target past the last position command, in command gaps.
HOLD_GAPS = 2.0
# Commands waiting for the emulator's clock: 800 Hz for the 50 ms it may fall behind is 40; a
# flood beyond this many drops the oldest.
MAX_PENDING_COMMANDS = 1000
# Baxter's position speed ratio until a client sets one (baxter_interface's
# Limb.set_joint_position_speed: "The default ratio is 0.3").
BAXTER_DEFAULT_SPEED_RATIO = 0.3
_FAULTS = ("normal", "silent", "nan", "renamed", "stale", "future")
FAULT_STAMP_OFFSET_S = 5.0  # how far a "stale" or "future" joint state's stamp is off


class _Declared(Protocol):
    """A zenoh publisher, subscriber or queryable: undeclared on `close()`."""

    def undeclare(self) -> object: ...


class WireRobot(ABC):
    """The physics loop, ground truth and fault injection every impersonation shares.

    Args:
        session: an open zenoh session.
        model: the Baxter model.
        reality_gap: how this "robot" differs from the ideal emulator (off by default), as the
            in-process emulator's (`robot_emulator.reality_gap`): joint offsets, drag and slip
            alike; the gripper opens its drawn lag after the command arrives; and the joint
            velocity error at release, which this robot cannot shape into the motion ahead of
            a release it learns of only then, adds its gripper-point velocity to the ball's.
    """

    def __init__(
        self,
        session: zenoh.Session,
        model: BaxterModel | None = None,
        reality_gap: RealityGap | None = None,
    ) -> None:
        self.session = session
        self.model = model or BaxterModel()
        gap = reality_gap or RealityGap()
        self.emulator = BaxterEmulator(EmulatorConfig(reality_gap=gap), self.model)
        self.run = ArmRun(self.emulator, record=False)
        self.lock = threading.Lock()
        self.target_q = self.model.start_pose.copy()
        self.target_qd = np.zeros(7)
        self.fault = "normal"
        self.ignored: dict[str, int] = {}
        self._release_at: float | None = None  # wall time a gripper "open" takes effect
        self._new_ball = False
        self._running = threading.Event()
        self._truth = session.declare_publisher(messages.GROUND_TRUTH_KEY)
        self._declared: list[_Declared] = [session.declare_subscriber(FAULTS_KEY, self._on_fault)]
        self._batch: dict[str, list] = {"times": [], "ball": [], "arm": [], "phase": []}

    # -- what an impersonation provides --------------------------------------------------------

    @abstractmethod
    def control(self, now: float, q: np.ndarray, qd: np.ndarray) -> None:
        """Update `target_q`/`target_qd` for this step (called with `lock` held)."""

    @abstractmethod
    def publish_states(self, now: float, q: np.ndarray, qd: np.ndarray) -> None:
        """Put the joint states on the wire, as the robot does (`fault` applied)."""

    # -- shared --------------------------------------------------------------------------------

    def ignore(self, reason: str) -> None:
        self.ignored[reason] = self.ignored.get(reason, 0) + 1
        logger.warning("ignored: %s", reason)

    def _on_fault(self, sample) -> None:
        try:
            fault = json.loads(sample.payload.to_bytes())["joint_states"]
        except (ValueError, KeyError, TypeError):
            self.ignore("bad fault request")
            return
        if fault not in _FAULTS:
            self.ignore(f"unknown fault {fault!r}")
            return
        with self.lock:
            self.fault = fault
        logger.warning("joint-state fault: %s", fault)

    def open_gripper(self) -> None:
        with self.lock:
            self._release_at = time.time() + self.run.draw.release_lag_s

    def close_gripper(self) -> None:
        with self.lock:
            # A new ball once the last one is down (or never left): the operator's hand.
            if not self.run.held and self.run.landed_on != "nothing":
                self._new_ball = True

    def state_values(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.fault == "nan":
            return np.full_like(q, np.nan), qd
        return q, qd

    def state_stamp(self, now: float) -> float:
        """The stamp a joint state taken at `now` goes out with (`fault` applied)."""
        offset = {"stale": -FAULT_STAMP_OFFSET_S, "future": FAULT_STAMP_OFFSET_S}
        return now + offset.get(self.fault, 0.0)

    def _phase(self) -> int:
        if self.run.held:
            return messages.BALL_HELD
        speed = np.linalg.norm(self.emulator.ball_state[1])
        if self.run.landed_on != "nothing" and speed < REST_SPEED:
            return messages.BALL_AT_REST
        return messages.BALL_FLYING

    def _clock_may_jump(self, phase: int) -> bool:
        """Whether the emulator's clock may be moved up to the wall clock now: not while the ball
        flies freely (its stamps would jump and its flight would not be ballistic in them), nor
        in the `SETTLE_AFTER_CONTACT_S` after it first touches something (the tracker reads a
        stop in the air, and the fall after it, from those stamps). After that a ball that
        rolls on, with no rolling friction, would hold the clock back until the next ball, and
        the joint states with it: a driver takes states that old as stale."""
        if phase != messages.BALL_FLYING:
            return True
        touched = self.run.landing_time
        return touched is not None and self.run.t - touched > SETTLE_AFTER_CONTACT_S

    def _flush_truth(self) -> None:
        batch = self._batch
        if not batch["times"]:
            return
        msg = messages.message_type("gpn_hil_msgs/msg/BallGroundTruth")(
            header=messages.header(float(batch["times"][0])),
            throw_id=0,
            times=np.array(batch["times"]),
            ball_positions=np.array(batch["ball"], float).ravel(),
            arm_positions=np.array(batch["arm"], float).ravel(),
            phases=np.array(batch["phase"], np.uint8),
        )
        self._truth.put(messages.encode(msg))
        for values in batch.values():
            values.clear()

    def serve(self, stop: threading.Event) -> None:
        """Step the physics in real time until `stop` is set."""
        start = time.time()
        next_state = next_truth = start
        while not stop.is_set():
            now = start + self.run.t  # the emulator's clock (module docstring)
            with self.lock:
                if self._new_ball:
                    self.run.new_ball()
                    self._new_ball = False
                q, qd = np.array(self.run.q), np.array(self.run.qd)
                self.control(now, q, qd)
                self.run.command(self.target_q, self.target_qd)
                due = self._release_at is not None and now >= self._release_at
                release = due and self.run.held
                if due:
                    self._release_at = None
                error = (
                    self.emulator.gap.release_velocity_error(self.run.draw, self.target_qd)
                    if release and self.emulator.gap.velocity_gain is not None
                    else None
                )
            self.run.step(release=release, velocity_error=error)
            q, qd = np.array(self.run.q), np.array(self.run.qd)
            stamp = start + self.run.t
            phase = self._phase()
            self._batch["times"].append(stamp)
            self._batch["ball"].append(self.run.ball)
            self._batch["arm"].append(q)
            self._batch["phase"].append(phase)
            if stamp >= next_truth:
                self._flush_truth()
                next_truth = stamp + TRUTH_PERIOD_S
            if stamp >= next_state:
                if self.fault != "silent":
                    self.publish_states(stamp, q, qd)
                next_state += STATE_PERIOD_S
            lag = stamp - time.time()
            if lag > 0:
                time.sleep(lag)
            elif lag < -0.05 and self._clock_may_jump(phase):
                # Fell behind (a loaded machine): do not try to catch up.
                start = time.time() - self.run.t
        self._flush_truth()

    def close(self) -> None:
        for entity in self._declared:
            entity.undeclare()
        self._truth.undeclare()
        self.emulator.close()


class EmulatedBaxter(WireRobot):
    """Baxter's right arm and gripper on ROS 1 through zenoh-bridge-ros1 (module docstring).

    Args:
        session, model, reality_gap: as `WireRobot`.
        gripper_id: the right gripper's hardware id (commands for another id are ignored).
        position_targets: how POSITION and RAW_POSITION commands become the joints' targets
            between commands: "hold" (a first-order hold, the default) or "step"
            (`POSITION_TARGETS`).
    """

    ARM = tuple(RIGHT_ARM_JOINTS)
    # What Baxter's /robot/joint_states lists, in its order.
    NAMES = (
        "head_nod",
        "head_pan",
        *(f"left_{j}" for j in ("e0", "e1", "s0", "s1", "w0", "w1", "w2")),
        *(f"right_{j}" for j in ("e0", "e1", "s0", "s1", "w0", "w1", "w2")),
        "torso_t0",
    )

    def __init__(
        self,
        session: zenoh.Session,
        model: BaxterModel | None = None,
        *,
        gripper_id: int = 65538,
        reality_gap: RealityGap | None = None,
        position_targets: str = "hold",
    ) -> None:
        if position_targets not in POSITION_TARGETS:
            raise ValueError(
                f"position_targets must be one of {sorted(POSITION_TARGETS)}, "
                f"got {position_targets!r}"
            )
        super().__init__(session, model, reality_gap)
        from gpn_hil.interface.ros1 import baxter_keys

        self.position_targets = position_targets
        self.keys = baxter_keys("right")
        self.gripper_id = gripper_id
        self.command_timeout = 0.2
        self.speed_ratio = BAXTER_DEFAULT_SPEED_RATIO
        # Commands as they arrived, (received, mode, values), each followed once the emulator's
        # clock reaches the wall time it arrived at (module docstring), as the gripper's are.
        self._arrived: collections.deque[tuple[float, int, np.ndarray]] = collections.deque(
            maxlen=MAX_PENDING_COMMANDS
        )
        self._last: tuple[float, int, np.ndarray] | None = None  # the command followed now
        self._previous: tuple[float, np.ndarray] | None = None  # the one before it, same mode
        self._command_rate = np.zeros(7)  # the slope of the last two position commands, rad/s
        self._rate_gap = MIN_COMMAND_GAP_S  # the gap between the commands it was taken from, s
        self._holding = True
        self._seq = 0
        self._states = session.declare_publisher(self.keys["states"])
        self._declared += [
            self._states,
            session.declare_subscriber(self.keys["command"], self._on_command),
            session.declare_subscriber(self.keys["timeout"], self._on_timeout),
            session.declare_subscriber(self.keys["speed_ratio"], self._on_speed_ratio),
            session.declare_subscriber(self.keys["gripper"], self._on_gripper),
        ]

    def _on_command(self, sample) -> None:
        try:
            msg = ros1.decode(sample.payload.to_bytes(), ros1.JOINT_COMMAND)
        except MessageError as exc:
            self.ignore(str(exc))
            return
        names = list(msg.names)
        if sorted(names) != sorted(self.ARM) or len(msg.command) != len(names):
            self.ignore(f"JointCommand for joints {names} with {len(msg.command)} values")
            return
        if msg.mode not in (ros1.POSITION_MODE, ros1.VELOCITY_MODE, ros1.RAW_POSITION_MODE):
            self.ignore(f"JointCommand mode {msg.mode}")
            return
        values = np.array([msg.command[names.index(n)] for n in self.ARM], float)
        if not np.isfinite(values).all():
            self.ignore("JointCommand with NaN")
            return
        # When it came, not when the physics loop lets it in.
        self.take_command(time.time(), int(msg.mode), values)

    def take_command(self, received: float, mode: int, values: np.ndarray) -> None:
        """A JointCommand that arrived at time `received` on the emulator's clock: `mode`
        (ros1.*_MODE), `values` (7,) in `ARM` order, already checked. It is followed from when
        that clock reaches `received` (`control`). The wire's subscriber calls this; `replay`
        too."""
        with self.lock:
            if len(self._arrived) == self._arrived.maxlen:
                self.ignore("JointCommand queue full: the oldest waiting one dropped")
            self._arrived.append((received, mode, np.asarray(values, float)))

    def replay(
        self, commands: Iterable[tuple[float, int, np.ndarray]], duration: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Step the physics on a simulated clock from 0 to `duration` s, each command
        (arrival s, mode, values (7,)) taken as it arrives, as `serve` does on the wall clock:
        the same input always moves the arm the same way, on any host. Only on a robot that
        has taken no command yet (RuntimeError otherwise): its clock starts at 0.

        Returns:
            positions, velocities: (M, 7) each, after each of the M = duration / time step
            steps (the state at time (k + 1) · time step for row k).
        """
        with self.lock:
            if self._last is not None or self._arrived:
                raise RuntimeError("replay needs a robot that has taken no command yet")
        pending = sorted(commands, key=lambda command: command[0])
        dt = self.emulator.time_step
        positions, velocities = [], []
        for k in range(round(duration / dt)):
            now = k * dt
            while pending and pending[0][0] <= now:
                self.take_command(*pending.pop(0))
            with self.lock:
                self.control(now, np.array(self.run.q), np.array(self.run.qd))
                self.run.command(self.target_q, self.target_qd)
            self.run.step()
            positions.append(np.array(self.run.q))
            velocities.append(np.array(self.run.qd))
        return np.array(positions), np.array(velocities)

    def _float64(self, sample) -> float | None:
        """A std_msgs/Float64's value (None, and the reason kept, when it does not decode)."""
        try:
            return float(ros1.decode(sample.payload.to_bytes(), ros1.FLOAT64).data)
        except MessageError as exc:
            self.ignore(str(exc))
            return None

    def _on_timeout(self, sample) -> None:
        value = self._float64(sample)
        if value is not None and value > 0:
            self.command_timeout = value

    def _on_speed_ratio(self, sample) -> None:
        value = self._float64(sample)
        if value is None:
            return
        if not np.isfinite(value):
            self.ignore(f"speed ratio {value}")
            return
        with self.lock:
            self.speed_ratio = float(np.clip(value, 0.0, 1.0))

    def _on_gripper(self, sample) -> None:
        try:
            msg = ros1.decode(sample.payload.to_bytes(), ros1.END_EFFECTOR_COMMAND)
        except MessageError as exc:
            self.ignore(str(exc))
            return
        if msg.id != self.gripper_id:
            self.ignore(f"gripper command for id {msg.id}")
            return
        try:
            position = float(json.loads(msg.args or "{}").get("position", 100.0))
        except (ValueError, AttributeError):
            self.ignore(f"gripper args {msg.args!r}")
            return
        if msg.command == "release" or (msg.command == "go" and position >= 50.0):
            self.open_gripper()
        elif msg.command == "grip" or (msg.command == "go" and position < 50.0):
            self.close_gripper()

    def _follow_arrived(self, now: float) -> None:
        """Take up, in order, the commands that arrived by `now` on the emulator's clock. Taken
        up at once instead, a command that came while the stepping ran behind the wall clock
        (a busy host) moved the arm up to a stall (5-10 ms) early, and ahead of the gripper."""
        while self._arrived and self._arrived[0][0] <= now:
            received, mode, values = self._arrived.popleft()
            if self._last is not None and self._last[1] == mode:
                self._previous = (self._last[0], self._last[2])
            else:
                self._previous = None
            self._last = (received, mode, values)
            self._holding = False

    def control(self, now: float, q: np.ndarray, qd: np.ndarray) -> None:
        self._follow_arrived(now)
        if self._last is None or self._holding:
            return
        received, mode, values = self._last
        if now - received > self.command_timeout:
            self.target_q, self.target_qd = q, np.zeros(7)  # Baxter: hold where it is
            self._holding = True
            logger.info("command timeout: holding")
            return
        dt = self.emulator.time_step
        if mode == ros1.VELOCITY_MODE:
            self.target_qd = values
            self.target_q = self.target_q + values * dt
        else:
            if self._previous is None:
                self._command_rate = np.zeros(7)
            elif received - self._previous[0] >= MIN_COMMAND_GAP_S:
                self._rate_gap = received - self._previous[0]
                self._command_rate = (values - self._previous[1]) / self._rate_gap
            # else: two commands arrived together (network batching, or a driver's ticks caught
            # up after a stall); keep the last estimate, and the gap it came from
            commanded, self.target_qd = self._position_target(now, received, values)
            if mode == ros1.POSITION_MODE and self.speed_ratio < 1.0:
                # The target ramps toward the command at the ratio's speed, and moves at it
                # wherever the ramp is what limits it.
                top = self.speed_ratio * self.model.limits.velocity
                gap = commanded - self.target_q
                limited = np.abs(gap) > top * dt
                self.target_q = self.target_q + np.clip(gap, -top * dt, top * dt)
                self.target_qd = np.where(
                    limited, np.sign(gap) * top, np.clip(self.target_qd, -top, top)
                )
            else:
                self.target_q = commanded

    def _position_target(
        self, now: float, received: float, values: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Where a position command puts the joints' target now, and at what velocity (7,).

        "step": at the command, with the slope of the last two as the velocity. "hold" (first-
        order hold): from the command on at that slope, for up to `HOLD_GAPS` of the gap that
        slope was taken over (one late command does not stop the arm; a stream that stops moves
        it at most that far past its last command), then still at the last place reached. A
        lone command after a stream (a driver's hold on a stop) is carried on so too, at the
        slope from the stream's last command to it."""
        if self.position_targets == "step" or self._previous is None:
            return values, self._command_rate
        horizon = HOLD_GAPS * self._rate_gap
        ahead = now - received
        if ahead <= horizon:
            return values + self._command_rate * ahead, self._command_rate
        return values + self._command_rate * horizon, np.zeros(7)

    def publish_states(self, now: float, q: np.ndarray, qd: np.ndarray) -> None:
        q, qd = self.state_values(q, qd)
        positions, velocities = np.zeros(len(self.NAMES)), np.zeros(len(self.NAMES))
        for k, name in enumerate(self.ARM):
            positions[self.NAMES.index(name)] = q[k]
            velocities[self.NAMES.index(name)] = qd[k]
        names = list(self.NAMES)
        if self.fault == "renamed":
            names[names.index("right_s0")] = "right_shoulder0"
        self._seq += 1
        msg = ros1.message_type(ros1.JOINT_STATE)(
            header=ros1.header(self.state_stamp(now), "", self._seq),
            name=names,
            position=positions,
            velocity=velocities,
            effort=np.zeros(len(names)),
        )
        self._states.put(ros1.encode(msg))


class EmulatedRos2ControlArm(WireRobot):
    """An arm under ros2_control on ROS 2 through zenoh-bridge-ros2dds (module docstring).

    Args:
        session, model, reality_gap: as `WireRobot`.
        joint_names: the robot's names of Baxter's 7 right-arm joints (in that order).
        description: the URDF it serves (the Baxter URDF by default).
        controller: the joint_trajectory_controller's name.
    """

    def __init__(
        self,
        session: zenoh.Session,
        model: BaxterModel | None = None,
        *,
        joint_names: tuple[str, ...] = RIGHT_ARM_JOINTS,
        description: str | None = None,
        controller: str = "joint_trajectory_controller",
        reality_gap: RealityGap | None = None,
    ) -> None:
        super().__init__(session, model, reality_gap)
        self.joint_names = tuple(joint_names)
        self.description = description or source_urdf_path().read_text()
        self._trajectory: tuple[float, JointTrajectory] | None = None  # start, trajectory
        self._states = session.declare_publisher("joint_states")
        self._declared += [
            self._states,
            session.declare_subscriber(f"{controller}/joint_trajectory", self._on_trajectory),
            session.declare_subscriber("gripper_controller/commands", self._on_gripper),
            session.declare_queryable("robot_description", self._on_description),
        ]

    def _on_description(self, query) -> None:
        msg = messages.message_type("std_msgs/msg/String")(data=self.description)
        query.reply("robot_description", messages.encode(msg))

    def _on_trajectory(self, sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), "trajectory_msgs/msg/JointTrajectory")
        except MessageError as exc:
            self.ignore(str(exc))
            return
        names = list(msg.joint_names)
        if sorted(names) != sorted(self.joint_names):
            self.ignore(f"trajectory for joints {names}, not {list(self.joint_names)}")
            return
        order = [names.index(n) for n in self.joint_names]
        now = time.time()
        with self.lock:
            q, qd = np.array(self.run.q), np.array(self.run.qd)
            if not msg.points:  # an empty trajectory: stop and hold
                self._trajectory = None
                self.target_q, self.target_qd = q, np.zeros(7)
                return
            times = [messages.seconds(p.time_from_start) for p in msg.points]
            positions = [np.asarray(p.positions, float)[order] for p in msg.points]
            velocities = [
                np.asarray(p.velocities, float)[order] if len(p.velocities) else np.zeros(7)
                for p in msg.points
            ]
            if times[0] > 0:  # the controller starts from where the arm is
                times, positions, velocities = [0.0, *times], [q, *positions], [qd, *velocities]
            if not (np.diff(times) > 0).all() or not np.isfinite(positions).all():
                self.ignore("trajectory with non-increasing times or NaN")
                return
            stamp = messages.seconds(msg.header.stamp)
            trajectory = JointTrajectory(
                np.array(times),
                np.array(positions),
                np.array(velocities),
                np.zeros((len(times), 7)),
                RIGHT_ARM_JOINTS,
            )
            self._trajectory = (stamp if stamp > 0 else now, trajectory)

    def _on_gripper(self, sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), "std_msgs/msg/Float64MultiArray")
        except MessageError as exc:
            self.ignore(str(exc))
            return
        if len(msg.data) < 1 or not np.isfinite(msg.data[0]):
            self.ignore("gripper command without a finite value")
        elif msg.data[0] >= 0.5:
            self.open_gripper()
        else:
            self.close_gripper()

    def control(self, now: float, q: np.ndarray, qd: np.ndarray) -> None:
        if self._trajectory is None:
            return
        start, trajectory = self._trajectory
        t = now - start
        if t < 0:
            return
        target_q, target_qd = trajectory.interpolate(np.array([t]))
        self.target_q = target_q[0]
        self.target_qd = target_qd[0] if t <= trajectory.duration else np.zeros(7)

    def publish_states(self, now: float, q: np.ndarray, qd: np.ndarray) -> None:
        q, qd = self.state_values(q, qd)
        names = list(self.joint_names)
        if self.fault == "renamed":
            names[0] = f"{names[0]}_renamed"
        stamp = self.state_stamp(now)
        self._states.put(messages.encode(joint_state_msg(stamp, tuple(names), q, qd)))


# The robots impersonated on their own wire, by the name of the driver backend that talks to
# them (`gpn_hil.drivers.BACKENDS` entries with `wire_robot=True`; a test keeps the two equal).
WIRE_ROBOTS: dict[str, type[WireRobot]] = {
    "baxter": EmulatedBaxter,
    "ros2_control": EmulatedRos2ControlArm,
}


def main(argv: list[str] | None = None) -> int:
    """`python -m robot_emulator.wire_robots`: serve one impersonation until SIGINT/SIGTERM."""
    parser = argparse.ArgumentParser(
        description="The pybullet Baxter speaking a real robot's wire protocol over zenoh "
        "(a Baxter through zenoh-bridge-ros1, or a ros2_control arm through "
        "zenoh-bridge-ros2dds), to test the real-arm drivers without the robot."
    )
    parser.add_argument("--robot", choices=WIRE_ROBOTS, required=True)
    parser.add_argument(
        "--joint-names", nargs=7, help="ros2_control: the robot's names of the 7 arm joints"
    )
    parser.add_argument("--description", help="ros2_control: serve this URDF file instead")
    parser.add_argument(
        "--reality-gap",
        metavar="PRESET|JSON",
        help="differ from the ideal emulator as a real arm does (robot_emulator.reality_gap): "
        "'baxter' for the Baxter preset, or a JSON value of its settings, e.g. '{\"seed\": 3}'; "
        "off by default",
    )
    parser.add_argument(
        "--position-targets",
        choices=POSITION_TARGETS,
        help="baxter: how position commands become joint targets between commands: 'hold' "
        "(first-order hold at the slope of the last two commands; the default) or 'step' (the "
        "command itself, with that slope as the velocity target)",
    )
    parser.add_argument("-v", "--verbose", action="store_true")
    add_endpoint_arguments(parser)
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    try:
        gap = RealityGap.from_spec(args.reality_gap or "off", "--reality-gap")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with open_session(args.connect, args.listen) as session:
        options: dict[str, Any] = {}
        if args.joint_names:
            options["joint_names"] = tuple(args.joint_names)
        if args.description:
            options["description"] = Path(args.description).read_text()
        if options and args.robot != "ros2_control":
            print("error: --joint-names and --description are for ros2_control", file=sys.stderr)
            return 2
        if args.position_targets:
            if args.robot != "baxter":
                print("error: --position-targets is for baxter", file=sys.stderr)
                return 2
            options["position_targets"] = args.position_targets
        robot = WIRE_ROBOTS[args.robot](session, reality_gap=gap, **options)
        log_gap(logger, gap, robot.emulator.gap)
        freeze_startup_heap()
        print(f"emulated {args.robot}: ready", flush=True)
        try:
            robot.serve(stop)
        finally:
            robot.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
