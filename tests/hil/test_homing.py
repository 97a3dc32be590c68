"""Homing an arm that a stopped throw left away from the start pose (issue #16).

`ArmCommands.home` answers a home the driver refuses, or whose move ends short, as soon as the
driver says so; the planner homes such an arm, not again after a failed homing until a throw is
accepted, and ends the attempt as the driver and the operator say. The arm is a backend that
stands where a stopped throw left it, served by the real `DriverServer` on loopback zenoh; the
planner is the real `PlannerDaemon`.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.hil.arm_commands import ArmCommands
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.planner_daemon import PlannerDaemon, load_live_sampler
from gpn_hil.hil.stack import wait_for
from gpn_hil.interface import messages
from gpn_hil.interface.arm import (
    ArmDriver,
    ExecutionOutcome,
    ExecutionReport,
    HomeProgress,
    Monitor,
)
from gpn_hil.interface.requests import AttemptOutcome, RequestStatus, ThrowRequest
from gpn_hil.motion.trajectory import JointTrajectory
from tests.drivers.test_driver_server import serving

pytestmark = pytest.mark.stack

AWAY_RAD = 0.2  # right_w0 off the start pose: past the driver's 0.05 rad start-jump check


class StoppedArm(ArmDriver):
    """An arm standing where a stopped throw left it. Its home either drives it to the start
    pose or stops short with `home_failure`; with `hold_home` set it waits for `release_home`
    first, so that a test can act while the arm drives home."""

    backend = "stopped-arm"

    def __init__(self, model, home_failure: str = "", hold_home: bool = False) -> None:
        super().__init__(model)
        self.positions = model.start_pose.copy()
        self.positions[4] += AWAY_RAD
        self.home_failure = home_failure
        self.homing = threading.Event()
        self.release_home = threading.Event()
        if not hold_home:
            self.release_home.set()
        self.homes = 0
        self.throws = 0

    def connect(self) -> None:
        pass

    def joint_state(self) -> tuple[float, np.ndarray, np.ndarray]:
        return time.time(), self.positions.copy(), np.zeros(7)

    def execute(
        self, throw_id: int, trajectory: JointTrajectory, release_time: float, monitor: Monitor
    ) -> ExecutionReport:
        self.throws += 1
        return ExecutionReport(ExecutionOutcome.COMPLETED, "", release_time)

    def home(self, monitor: Monitor) -> ExecutionReport:
        self.homes += 1
        self.homing.set()
        assert self.release_home.wait(60)
        if self.home_failure:
            return ExecutionReport(ExecutionOutcome.STOPPED, self.home_failure)
        self.positions = self.model.start_pose.copy()
        return ExecutionReport(ExecutionOutcome.COMPLETED)

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_home_under_the_estop_is_answered_with_the_refusal(model) -> None:
    arm_driver = StoppedArm(model)
    with serving(arm_driver) as session, ArmCommands(session) as arm:
        assert arm.estop().confirmed
        outcome = arm.home(timeout_s=120)
    assert not outcome.confirmed
    assert outcome.message.startswith("home refused: the driver is estop"), outcome.message
    assert arm_driver.homes == 0


def test_a_home_that_ends_short_is_answered_with_its_reason(model) -> None:
    arm_driver = StoppedArm(model, home_failure="the arm's brakes did not release")
    with serving(arm_driver) as session, ArmCommands(session) as arm:
        outcome = arm.home(timeout_s=120)
    assert not outcome.confirmed
    assert outcome.message == (
        "the home move ended short: driver idle (home: stopped the arm's brakes did not release)"
    ), outcome.message
    assert arm_driver.homes == 1


def test_a_home_that_arrives_is_confirmed(model) -> None:
    """The path the refused and failed homes branch from still ends in a confirmation."""
    arm_driver = StoppedArm(model)
    with serving(arm_driver) as session, ArmCommands(session) as arm:
        outcome = arm.home(timeout_s=120)
    assert outcome.confirmed and outcome.message == "the arm is at the start pose", outcome
    assert arm_driver.homes == 1


def _status(stamp: float, state: str, reason: str, rejected: int = 0):
    return messages.message_type("gpn_hil_msgs/msg/DriverStatus")(
        header=messages.header(stamp, "base"),
        backend="test",
        state=state,
        reason=reason,
        throw_id=0,
        rejected=rejected,
    )


def test_home_progress_orders_the_statuses_by_their_stamps() -> None:
    """A status built before the home began that arrives after one built once it had, and the
    end arriving before the start, are read in stamp order."""
    progress = HomeProgress(rejected_before=0)
    progress.follow(_status(10.2, "idle", "home: completed"))  # arrives first
    assert not progress.ended
    progress.follow(_status(10.0, "executing", "driving to the start pose"))
    progress.follow(_status(9.9, "idle", "home: stopped an earlier home"))  # stale
    assert progress.ended == "idle (home: completed)" and progress.completed
    assert progress.failure() == "" and not progress.ended_short


def test_home_progress_tells_the_ends_of_a_home_apart() -> None:
    moving = _status(1.0, "executing", "driving to the start pose")
    cases = {
        # A refusal of another message changes an executing driver's reason: not an end.
        ("executing", "bad heartbeat: not a std_msgs/msg/Header"): ("", False),
        ("idle", "home: stopped the arm did not follow"): (
            "the home move ended short: driver idle (home: stopped the arm did not follow)",
            True,
        ),
        ("estop", "e-stop engaged"): (
            "the home move ended short: driver estop (e-stop engaged)",
            False,
        ),
        ("fault", "robot fault: no joint states"): (
            "the home move ended short: driver fault (robot fault: no joint states)",
            False,
        ),
    }
    for (state, reason), (failure, ended_short) in cases.items():
        progress = HomeProgress(rejected_before=0)
        progress.follow(moving)
        progress.follow(_status(1.1, state, reason))
        assert (progress.failure(), progress.ended_short) == (failure, ended_short), reason
    refused = HomeProgress(rejected_before=3)
    refused.follow(_status(1.0, "estop", "home refused: the driver is estop (e-stop)", 4))
    assert refused.failure() == "home refused: the driver is estop (e-stop)"
    assert not refused.ended_short


class ServedPlanner:
    """`PlannerDaemon` on `session`, polled from a thread until the block ends."""

    def __init__(self, session) -> None:
        self.daemon = PlannerDaemon(
            session, load_live_sampler(str(shipped.FLOW)), landing_timeout_s=1.0
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def _poll(self) -> None:
        while not self._stop.is_set():
            self.daemon.poll()

    def __enter__(self) -> PlannerDaemon:
        self._thread.start()
        return self.daemon

    def __exit__(self, *exc_info) -> None:
        self._stop.set()
        self._thread.join(timeout=30)


TARGET = (1.2, -1.0)


def test_after_a_failed_homing_the_planner_homes_no_more_and_says_why(model) -> None:
    arm_driver = StoppedArm(model, home_failure="the arm's brakes did not release")
    failed = (
        "the home move ended short: driver idle (home: stopped the arm's brakes did not release)"
    )
    with serving(arm_driver) as session, ServedPlanner(session):
        operator = Operator(session)
        first_result, first_attempts = operator.throw(TARGET, 0.15, 2, seed=0)
        later_result, later_attempts = operator.throw(TARGET, 0.15, 1, seed=1)
    assert first_result.status == later_result.status == RequestStatus.MISS
    attempts = first_attempts + later_attempts
    assert [a.outcome for a in attempts] == [AttemptOutcome.REFUSED] * 3, attempts
    reasons = [a.reason for a in attempts]
    assert all("right_w0's present position" in reason for reason in reasons), reasons
    assert reasons[0].endswith(f"; homing the arm failed: {failed}"), reasons[0]
    # Not again, in this request or the next: the arm did not follow the last homing.
    for reason in reasons[1:]:
        assert reason.endswith(
            f"; not homing the arm again, the last homing failed ({failed}): home it with "
            "gpn-hil home once it is checked"
        ), reason
    assert arm_driver.homes == 1
    assert arm_driver.throws == 0


def test_a_cancel_while_the_arm_is_homed_sends_no_throw(model) -> None:
    arm_driver = StoppedArm(model, hold_home=True)
    sent: list[ThrowRequest] = []
    answers: list = []
    with serving(arm_driver) as session, ServedPlanner(session) as planner:
        operator = Operator(session)
        thrower = threading.Thread(
            target=lambda: answers.append(
                operator.throw(TARGET, 0.15, 3, seed=0, on_sent=sent.append)
            )
        )
        thrower.start()
        try:
            assert arm_driver.homing.wait(120)
            assert wait_for(lambda: sent, 60)
            operator.cancel(sent[0].request_id)
            assert wait_for(lambda: planner.is_cancelled(sent[0].request_id), 60)
        finally:
            arm_driver.release_home.set()  # the driver's thread is never left waiting
        thrower.join(120)
    assert answers, "the request got no answer"
    result, attempts = answers[0]
    assert result.status == RequestStatus.CANCELLED, result
    assert [a.outcome for a in attempts] == [AttemptOutcome.STOPPED], attempts
    assert attempts[0].reason == (
        "cancelled by the operator (aborted before the throw was sent)"
    ), attempts[0].reason
    assert arm_driver.homes == 1
    assert arm_driver.throws == 0
