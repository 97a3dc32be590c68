"""What the real-arm backends share: watching the robot's joint states, refusing a robot that
disagrees with the config, running a throw against the monitor, releasing on time, driving home.

A backend says how to put things on its wire (`_begin`, `_tick`, `_hold`, `_gripper`); this
class runs the loop at `loop_hz`:

- before anything is sent, and at every tick, the joint states must be usable (`JointFeed`); on
  a fault the loop stops sending at once and reports it. Nothing is sent again until the
  states recover (the server refuses throws while `fault()` is set). The robot itself then holds
  (Baxter after its command timeout; a joint_trajectory_controller at the end of the validated
  trajectory it was given).
- the monitor (e-stop, watchdog) is asked at every tick with the measured state; when it says
  stop, the arm is told to hold where it is.
- the gripper opens at the release instant itself: the loop sleeps to that instant rather than
  rounding it to a tick (a 10 ms error would move the landing by about 3 cm).
- after a completed throw the arm drives back to the start pose (ruckig, at `return_speed` of
  the limits), where the next throw starts, and the gripper closes (the operator hands it a
  ball; the emulated robots take a new one).
"""

from __future__ import annotations

import logging
import threading
import time
from abc import abstractmethod
from typing import TYPE_CHECKING

import numpy as np

from gpn_hil.drivers.description import limit_disagreements
from gpn_hil.drivers.joint_feed import JointFeed
from gpn_hil.interface.arm import ArmDriver, ExecutionOutcome, ExecutionReport, Monitor
from gpn_hil.motion.retiming import RetimingRefusedError, move_to
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.baxter import BaxterModel

if TYPE_CHECKING:
    import zenoh

logger = logging.getLogger(__name__)

AT_START_RAD = 0.02  # how close to the start pose homing must end
# Moves a home may make: an arm that lags its commands (a loaded controller, a joint that meets
# resistance) ends its first move short; each further move starts from where it was measured.
HOME_MOVES = 3
# A move's end is measured once the arm has settled: every joint slower than this, or after
# `SETTLE_S` (a lagging arm is still moving when its commands end).
SETTLED_RAD_S = 0.02
SETTLE_S = 1.0


class RobotDisagreesError(ConnectionError):
    """The robot reports joints or limits that differ from the driver's config."""


class RosArmDriver(ArmDriver):
    """A real arm behind a ROS bridge on zenoh (see the module docstring).

    Args:
        model: the Baxter model (start pose; limits unless the backend overrides them).
        session: an open zenoh session that reaches the bridge.
        feed: the joint-state watcher the backend's subscriber updates.
        loop_hz: ticks per second of a throw's loop.
        return_speed: share of the limits the drive home uses.
        startup_timeout_s: how long `connect` waits for usable joint states.
    """

    def __init__(
        self,
        model: BaxterModel,
        session: zenoh.Session,
        feed: JointFeed,
        loop_hz: float,
        return_speed: float,
        startup_timeout_s: float,
    ) -> None:
        super().__init__(model)
        self.session = session
        self.feed = feed
        self.period = 1.0 / loop_hz
        self.return_speed = return_speed
        self.startup_timeout_s = startup_timeout_s
        self.bad_messages = 0
        self._stop = threading.Event()
        self._declared: list = []

    # -- what a backend provides ---------------------------------------------------------------

    @abstractmethod
    def _declare(self) -> None:
        """Declare the backend's publishers and subscribers (into `self._declared`)."""

    @abstractmethod
    def _begin(self, trajectory: JointTrajectory) -> float:
        """Start a trajectory; returns the time.time() at which its t = 0 falls."""

    @abstractmethod
    def _tick(self, trajectory: JointTrajectory, t: float, q: np.ndarray) -> None:
        """Called every tick at trajectory time `t` with the measured positions `q`."""

    @abstractmethod
    def _hold(self, q: np.ndarray) -> None:
        """Tell the arm to hold at `q` now."""

    @abstractmethod
    def _gripper(self, open_: bool) -> None:
        """Open (release the ball) or close the gripper."""

    def _description(self) -> str | None:
        """The robot's URDF, if the backend is configured to check it (None: no check)."""
        return None

    # -- ArmDriver -----------------------------------------------------------------------------

    def connect(self) -> None:
        self._declare()
        fault = self.feed.wait(self.startup_timeout_s)
        if fault is not None:
            disagrees = fault.startswith("unexpected joint names")
            error = RobotDisagreesError if disagrees else ConnectionError
            raise error(f"{self.backend}: {fault}")
        urdf = self._description()
        if urdf is not None:
            problems = limit_disagreements(
                urdf,
                self.feed.arm_joints,
                self.limits.lower,
                self.limits.upper,
                self.limits.velocity,
            )
            if problems:
                raise RobotDisagreesError(
                    f"{self.backend}: the robot's limits disagree with the config: "
                    + "; ".join(problems)
                )
        _, q, _ = self.feed.latest()
        outside = (q < self.limits.lower - 1e-3) | (q > self.limits.upper + 1e-3)
        if outside.any():
            names = [self.feed.arm_joints[j] for j in np.flatnonzero(outside)]
            raise RobotDisagreesError(
                f"{self.backend}: the robot reports {names} outside the configured limits"
            )

    def joint_state(self) -> tuple[float, np.ndarray, np.ndarray]:
        return self.feed.latest()

    def fault(self) -> str | None:
        return self.feed.fault()

    def stop(self) -> None:
        self._stop.set()

    def execute(
        self, throw_id: int, trajectory: JointTrajectory, release_time: float, monitor: Monitor
    ) -> ExecutionReport:
        self._stop.clear()
        report = self._run(trajectory, release_time, monitor)
        if report.outcome != ExecutionOutcome.COMPLETED:
            return report
        home, interrupted = self._home(monitor)
        if home.outcome == ExecutionOutcome.COMPLETED:
            return report
        if interrupted:  # the e-stop, the watchdog or a fault stopped the drive home
            return ExecutionReport(
                home.outcome, f"driving home: {home.reason}", report.release_time
            )
        # The throw completed and its ball flew; that the arm then fell short of the start
        # pose does not unmake it. The next throw is refused until the arm is homed (the
        # planner does that, `home_when_away`).
        return ExecutionReport(
            report.outcome, f"then driving home: {home.reason}", report.release_time
        )

    def home(self, monitor: Monitor) -> ExecutionReport:
        """Drive to the start pose from where the arm is, then close the gripper. Completed
        only where the measured pose ends within `AT_START_RAD` of it: a move that ends short
        is followed by another from the measured pose, up to `HOME_MOVES`, and then the home is
        reported stopped with how far off the arm is."""
        return self._home(monitor)[0]

    def _home(self, monitor: Monitor) -> tuple[ExecutionReport, bool]:
        """`home`'s report, and whether the monitor, `stop` or a fault stopped it (rather than
        the arm falling short or no move being found)."""
        self._stop.clear()
        for moves in range(HOME_MOVES + 1):
            stopped = self._settle(monitor)
            if stopped is not None:
                return stopped, True
            _, q, _ = self.feed.latest()
            away = np.abs(q - self.model.start_pose)
            if away.max() <= AT_START_RAD / 2:
                break
            if moves == HOME_MOVES:  # the last move ended short too
                if away.max() <= AT_START_RAD:
                    break
                joint = self.feed.arm_joints[int(away.argmax())]
                short = (
                    f"the arm did not follow the move home: after {HOME_MOVES} moves {joint} is "
                    f"{away.max():.3f} rad from the start pose"
                )
                return ExecutionReport(ExecutionOutcome.STOPPED, short), False
            try:
                move = move_to(self.model, q, self.model.start_pose, self.period, self.return_speed)
            except RetimingRefusedError as exc:
                return ExecutionReport(ExecutionOutcome.STOPPED, f"no move home: {exc}"), False
            report = self._run(move, None, monitor)
            if report.outcome != ExecutionOutcome.COMPLETED:
                return report, True  # `_run` ends early only on a fault, the monitor or stop
        self._gripper(False)
        return ExecutionReport(ExecutionOutcome.COMPLETED), False

    def _settle(self, monitor: Monitor) -> ExecutionReport | None:
        """Wait, at the loop's rate, until every joint is slower than `SETTLED_RAD_S` or for
        `SETTLE_S`: None then, or how the wait was stopped (a fault, the monitor, `stop`), with
        the arm told to hold."""
        deadline = time.time() + SETTLE_S
        while True:
            fault = self.feed.fault()
            if fault is not None:  # where the arm is, is not known
                return ExecutionReport(ExecutionOutcome.STOPPED, f"robot fault: {fault}")
            _, q, qd = self.feed.latest()
            if self._stop.is_set() or not monitor(0.0, q, qd):
                self._hold(q)
                return ExecutionReport(ExecutionOutcome.STOPPED, "stopped")
            if np.abs(qd).max() < SETTLED_RAD_S or time.time() > deadline:
                return None
            time.sleep(self.period)

    def _run(
        self, trajectory: JointTrajectory, release_time: float | None, monitor: Monitor
    ) -> ExecutionReport:
        """Execute one trajectory against the monitor (see the module docstring)."""
        fault = self.feed.fault()
        if fault is not None:
            return ExecutionReport(ExecutionOutcome.STOPPED, f"robot fault: {fault}")
        origin = self._begin(trajectory)
        released: float | None = None
        tick = 0
        while True:
            t = time.time() - origin
            fault = self.feed.fault()
            if fault is not None:
                logger.error("robot fault mid-trajectory, nothing more is sent: %s", fault)
                return ExecutionReport(ExecutionOutcome.STOPPED, f"robot fault: {fault}", released)
            _, q, qd = self.feed.latest()
            if self._stop.is_set() or not monitor(max(t, 0.0), q, qd):
                self._hold(q)
                return ExecutionReport(ExecutionOutcome.STOPPED, "stopped", released)
            if t > trajectory.duration:
                break
            if t >= 0:
                # Sampled at the send, not at the top of the loop: a position command's time is
                # its arrival, and the checks above take the GIL's time on a busy host.
                self._tick(trajectory, max(time.time() - origin, t), q)
            tick += 1
            wake = origin + tick * self.period
            if release_time is not None and released is None and release_time < wake - origin:
                # The release falls before the next tick: sleep to it exactly.
                delay = origin + release_time - time.time()
                if delay > 0:
                    time.sleep(delay)
                self._gripper(True)
                released = time.time() - origin
                logger.info("released at %.4f s (planned %.4f s)", released, release_time)
            delay = wake - time.time()
            if delay > 0:
                time.sleep(delay)
        self._hold(trajectory.positions[-1])
        return ExecutionReport(ExecutionOutcome.COMPLETED, "", released)

    def close(self) -> None:
        for entity in self._declared:
            entity.undeclare()
        self._declared = []
