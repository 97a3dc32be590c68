"""`RosArmDriver.home` is completed only where the measured arm is back at the start pose: an arm
that lags its commands (a loaded controller; a starved emulated robot, measured under load in
the VELOCITY 500 Hz conformance run) gets further moves from where it is, then a stop that says
how far off it is. The arm here is a backend whose joint states follow its commands only from
a chosen move on."""

from __future__ import annotations

import time

import numpy as np

from gpn_hil.drivers.joint_feed import JointFeed
from gpn_hil.drivers.ros_arm import HOME_MOVES, RosArmDriver
from gpn_hil.interface.arm import ExecutionOutcome
from gpn_hil.motion.retiming import move_to
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

AWAY_RAD = 0.2  # right_w0 off the start pose


class LaggingArm(RosArmDriver):
    """Joint states that follow the commanded positions from move `follows_from` (1-based) on;
    None: the arm never moves. The states are reported at every command (no wire)."""

    backend = "lagging"

    def __init__(self, model, follows_from: int | None) -> None:
        super().__init__(
            model,
            session=None,
            feed=JointFeed(RIGHT_ARM_JOINTS, timeout_s=600.0),
            loop_hz=100.0,
            return_speed=1.0,
            startup_timeout_s=1.0,
        )
        self.follows_from = follows_from
        self.moves = 0
        self.q = model.start_pose.copy()
        self.q[4] += AWAY_RAD
        self._report()

    def _report(self) -> None:
        self.feed.update(time.time(), RIGHT_ARM_JOINTS, self.q, np.zeros(7))

    def _declare(self) -> None:
        pass

    def _begin(self, trajectory: JointTrajectory) -> float:
        self.moves += 1
        return time.time()

    def _tick(self, trajectory: JointTrajectory, t: float, q: np.ndarray) -> None:
        if self.follows_from is not None and self.moves >= self.follows_from:
            self.q = trajectory.interpolate(np.array([t]))[0][0]
        self._report()

    def _hold(self, q: np.ndarray) -> None:
        if self.follows_from is not None and self.moves >= self.follows_from:
            self.q = np.asarray(q, float).copy()
        self._report()

    def _gripper(self, open_: bool) -> None:
        pass


def keep_going(t: float, q: np.ndarray, qd: np.ndarray) -> bool:
    return True


def test_a_home_the_arm_does_not_follow_is_stopped_with_how_far_off_it_is(model) -> None:
    arm = LaggingArm(model, follows_from=None)
    report = arm.home(keep_going)
    assert report.outcome == ExecutionOutcome.STOPPED
    assert report.reason == (
        f"the arm did not follow the move home: after {HOME_MOVES} moves right_w0 is "
        f"{AWAY_RAD:.3f} rad from the start pose"
    ), report.reason
    assert arm.moves == HOME_MOVES


def test_a_home_that_ends_short_moves_again_from_where_the_arm_is(model) -> None:
    arm = LaggingArm(model, follows_from=2)
    report = arm.home(keep_going)
    assert report.outcome == ExecutionOutcome.COMPLETED, report
    assert arm.moves == 2
    assert np.abs(arm.q - model.start_pose).max() < 1e-6


def test_a_throw_whose_drive_home_stops_short_is_still_completed(model) -> None:
    """Its ball flew: the throw's own outcome stands, and the reason says the arm is not home."""
    arm = LaggingArm(model, follows_from=None)
    throw = move_to(model, arm.q, arm.q + 0.01, arm.period)
    report = arm.execute(1, throw, 0.5 * throw.duration, keep_going)
    assert report.outcome == ExecutionOutcome.COMPLETED
    assert report.reason.startswith("then driving home: the arm did not follow"), report
    assert arm.moves == 1 + HOME_MOVES


def test_a_home_the_monitor_stops_moves_nothing_and_says_stopped(model) -> None:
    """The e-stop (the driver's monitor) is asked before every move: none is started."""
    arm = LaggingArm(model, follows_from=1)
    report = arm.home(lambda t, q, qd: False)
    assert (report.outcome, report.reason) == (ExecutionOutcome.STOPPED, "stopped")
    assert arm.moves == 0


def test_velocity_commands_stay_within_the_limits_however_far_the_arm_lags(model) -> None:
    """Baxter in VELOCITY mode: the position feedback on an arm that does not follow asks for
    more than the joints may do; what goes on the wire is clipped to their velocity limits.
    The robot is only its joint states, held away from the start pose, and the commands are
    read off the wire."""
    from gpn_hil.drivers.baxter import BaxterConfig, BaxterDriver
    from gpn_hil.hil.stack import free_port
    from gpn_hil.interface import ros1
    from gpn_hil.interface.bus import open_session

    config = BaxterConfig(mode="VELOCITY", rate_hz=500, state_timeout_s=600.0)
    commands: list[np.ndarray] = []
    with open_session(listen=[f"tcp/127.0.0.1:{free_port()}"]) as session:
        driver = BaxterDriver(model, session, config)

        def record(sample) -> None:
            msg = ros1.decode(sample.payload.to_bytes(), ros1.JOINT_COMMAND)
            if msg.mode == ros1.VELOCITY_MODE:
                commands.append(np.array(msg.command))

        subscriber = session.declare_subscriber(driver.keys["command"], record)
        away = model.start_pose.copy()
        away[0] += 1.0  # right_s0, 1.5 rad/s at most
        driver.feed.update(time.time(), driver.feed.arm_joints, away, np.zeros(7))
        driver.connect()
        try:
            report = driver.home(keep_going)
        finally:
            subscriber.undeclare()
            driver.close()
    assert report.outcome == ExecutionOutcome.STOPPED  # the arm never moved
    sent = np.array(commands)
    assert len(sent) > 100, len(sent)
    top = model.limits.velocity
    assert (np.abs(sent) <= top + 1e-12).all(), np.abs(sent).max(axis=0)
    # The clip was needed: the feedback alone asked for the limit on s0.
    assert np.isclose(np.abs(sent[:, 0]).max(), top[0]), np.abs(sent[:, 0]).max()
