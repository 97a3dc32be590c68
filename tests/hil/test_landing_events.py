"""Which landing event judges a throw: the first final one of the throw in flight.

The tracker may see a ball again after it landed (rolling on, re-armed on a source
that numbers no throws) while the arm is still finishing, and a late event of an earlier throw
may come in: through the Baxter wire the planner took such a second event, 2.5-3.3 m from where
the ball had touched down, for the throw's (`tracking/daemon.py`). The arm here publishes its
throw's landing events from inside `execute`, before the driver reports the throw done, as the
tracker does while a real arm follows through; the planner is the real `PlannerDaemon` served
on loopback zenoh.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from gpn_hil.hil.operator import Operator
from gpn_hil.interface import messages
from gpn_hil.interface.arm import ArmDriver, ExecutionOutcome, ExecutionReport, Monitor
from gpn_hil.interface.bus import put
from gpn_hil.interface.landing import LandingEvent, LandingOutcome, landing_to_msg
from gpn_hil.interface.requests import AttemptOutcome, RequestStatus
from gpn_hil.motion.trajectory import JointTrajectory
from tests.drivers.test_driver_server import serving
from tests.hil.test_homing import ServedPlanner

pytestmark = pytest.mark.stack

TARGET = np.array([1.2, -1.0])
FAR = TARGET + np.array([2.0, 2.0])  # where a second "landing" was seen, 2.8 m off


def final(outcome: LandingOutcome, point, throw_id: int) -> LandingEvent:
    return LandingEvent(outcome, np.asarray(point, float), 1.0, 0.033, 0.002, 40, True, throw_id)


class TrackedArm(ArmDriver):
    """An arm at the start pose whose every throw, while it runs, is reported landed on the
    target, then seen "landing" 2.8 m away, then "not observed"."""

    backend = "tracked-arm"

    def __init__(self, model) -> None:
        super().__init__(model)
        self.session = None  # the bus the tracker's events go out on, set once serving

    def connect(self) -> None:
        pass

    def joint_state(self) -> tuple[float, np.ndarray, np.ndarray]:
        return time.time(), self.model.start_pose.copy(), np.zeros(7)

    def execute(
        self, throw_id: int, trajectory: JointTrajectory, release_time: float, monitor: Monitor
    ) -> ExecutionReport:
        events = [
            final(LandingOutcome.LANDED, TARGET, throw_id),
            final(LandingOutcome.LANDED, FAR, throw_id),
            final(LandingOutcome.NOT_OBSERVED, FAR, throw_id),
        ]
        for event in events:  # blocking puts, delivered before the driver's result
            put(self.session, messages.LANDING_KEY, messages.encode(landing_to_msg(event)))
        return ExecutionReport(ExecutionOutcome.COMPLETED, "", release_time)

    def home(self, monitor: Monitor) -> ExecutionReport:
        return ExecutionReport(ExecutionOutcome.COMPLETED)

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def test_the_first_final_event_of_the_throw_in_flight_judges_it(model) -> None:
    arm = TrackedArm(model)
    with serving(arm) as session, ServedPlanner(session):
        arm.session = session
        operator = Operator(session)
        result, attempts = operator.throw(tuple(TARGET), 0.1, 2, seed=0)
        operator.close()
    assert result.status == RequestStatus.HIT, (result, attempts)
    assert [a.outcome for a in attempts] == [AttemptOutcome.HIT]
    np.testing.assert_allclose(attempts[0].observed, TARGET)
