"""The operator's direct commands to the arm driver: e-stop, its release, and home.

    with open_client_session([endpoint], []) as session, ArmCommands(session) as arm:
        outcome = arm.estop()          # robot/estop true; waits for the driver to say "estop"
        print(outcome.message)

`gpn-hil estop`, `gpn-hil home` and the console's buttons all go through this class, so they say
the same things. Each command waits for the driver's own status (robot/status) to confirm it and
returns an `ArmCommandOutcome`; nothing here raises for a driver that does not answer. The
publishers are declared once, when the class is made, so an e-stop is one put, not a declaration
and a put. Joint states (the driver's 100 Hz stream) are subscribed to only while `home` runs: a
console or command nobody is homing with takes nothing from the stack's busiest stream.

Under the shipped router configuration (`deploy/zenohd.json5`) any user may engage the e-stop,
but only users "planner" and "admin" may release it, and only "planner" may home the arm: the
router hides the driver's subscription from a user it may not put to, which is what "no arm
driver subscribes" then means.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from gpn_hil.hil.stack import wait_for, wait_until_matched
from gpn_hil.interface import messages
from gpn_hil.interface.arm import DriverState, HomeProgress, right_arm_positions
from gpn_hil.interface.bus import declare_publisher
from gpn_hil.robot.baxter import BaxterModel

# How far (rad, any joint) from the start pose the arm may be and count as home: the driver's
# own start-pose tolerance for a throw is tighter, and "home" here only confirms the move ended.
HOME_TOLERANCE_RAD = 0.02


@dataclass(frozen=True)
class ArmCommandOutcome:
    """What became of one command.

    Attributes:
        confirmed: the driver's status (and, for home, its joint states) confirmed the command.
        message: one line for the operator: the confirmation, or what the driver reports.
        ended_short: a home the driver ran to its end, idle, without the arm arriving (its
            backend said so: an arm that does not follow its moves), as against one refused,
            stopped by the e-stop or a fault, or not answered.
    """

    confirmed: bool
    message: str
    ended_short: bool = False


class ArmCommands:
    """E-stop, release and home over an open zenoh session.

    Args:
        session: an open zenoh session.
    """

    def __init__(self, session) -> None:
        self.session = session
        self._lock = threading.Lock()
        self._status = None  # the latest DriverStatus
        self._joints: np.ndarray | None = None  # the latest joint positions, rad (7,)
        self._home_progress: HomeProgress | None = None  # while `home` waits
        self._homing = threading.Lock()  # one home at a time through this object
        self._start = BaxterModel().start_pose
        self._estop = declare_publisher(session, messages.ESTOP_KEY)
        self._release = declare_publisher(session, messages.ESTOP_RELEASE_KEY)
        self._home = declare_publisher(session, messages.HOME_KEY)
        self._status_subscriber = session.declare_subscriber(
            messages.DRIVER_STATUS_KEY, self._on_status
        )

    def _on_status(self, sample) -> None:
        try:
            status = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus")
        except messages.MessageError:
            return
        with self._lock:
            self._status = status
            if self._home_progress is not None:
                self._home_progress.follow(status)

    def _on_joints(self, sample) -> None:
        positions = right_arm_positions(sample.payload.to_bytes())
        if positions is not None:
            with self._lock:
                self._joints = positions

    def _state(self) -> str | None:
        with self._lock:
            return None if self._status is None else self._status.state

    def _describe(self) -> str:
        with self._lock:
            status = self._status
        return "no status" if status is None else f"{status.state} ({status.reason})"

    def estop(self, timeout_s: float = 5.0) -> ArmCommandOutcome:
        """Put true on robot/estop and wait for the driver to report "estop"."""
        engage = messages.message_type("std_msgs/msg/Bool")(data=True)
        return self._command(self._estop, engage, DriverState.ESTOP, "e-stop engaged", timeout_s)

    def release(self, timeout_s: float = 5.0) -> ArmCommandOutcome:
        """Put an Empty on robot/estop/release and wait for the driver to report "idle"."""
        return self._command(
            self._release,
            messages.message_type("std_msgs/msg/Empty")(),
            DriverState.IDLE,
            "e-stop released: the driver is idle",
            timeout_s,
        )

    def _command(self, publisher, message, wanted: str, done: str, timeout_s: float):
        if not wait_until_matched(publisher, timeout=timeout_s):
            return ArmCommandOutcome(False, self._unheard(publisher))
        publisher.put(messages.encode(message))
        if wait_for(lambda: self._state() == wanted, timeout_s):
            return ArmCommandOutcome(True, done)
        return ArmCommandOutcome(
            False, f"sent on {publisher.key_expr}, but the driver reports {self._describe()}"
        )

    @staticmethod
    def _unheard(publisher) -> str:
        # The router hides a subscription from a user it may not put to: both read the same.
        return f"no arm driver subscribes to {publisher.key_expr}, or this user may not put on it"

    def home(self, timeout_s: float = 30.0) -> ArmCommandOutcome:
        """Put an Empty on robot/right_arm/home and wait until the driver is idle with the arm
        within `HOME_TOLERANCE_RAD` of the start pose; `timeout_s` bounds the whole call. A home
        the driver refuses (it is not idle) or whose move ends short (an e-stop, the backend's
        own stop) is answered as soon as the driver says so, with its reason (`HomeProgress`
        says how, and what the statuses cannot tell). One home at a time through this object:
        a second call waits for the first, within its own `timeout_s`."""
        started = time.monotonic()
        if not self._homing.acquire(timeout=timeout_s):
            return ArmCommandOutcome(False, "another home through this client is still running")
        try:
            with self._lock:
                self._joints = None  # only positions heard during this call count
            joints = self.session.declare_subscriber(messages.JOINT_STATES_KEY, self._on_joints)
            try:
                return self._home_with_joint_states(timeout_s - (time.monotonic() - started))
            finally:
                joints.undeclare()
                with self._lock:
                    self._home_progress = None
        finally:
            self._homing.release()

    def _home_with_joint_states(self, timeout_s: float) -> ArmCommandOutcome:
        def heard() -> bool:
            with self._lock:
                return self._status is not None and self._joints is not None

        deadline = time.monotonic() + timeout_s  # one budget for the three waits

        def left() -> float:
            return max(deadline - time.monotonic(), 0.0)

        if not wait_for(heard, left()):
            return ArmCommandOutcome(False, "no arm driver answers on this endpoint")
        if not wait_until_matched(self._home, timeout=left()):
            return ArmCommandOutcome(False, self._unheard(self._home))
        with self._lock:
            assert self._status is not None  # heard() held
            progress = HomeProgress(int(self._status.rejected))
            self._home_progress = progress
        self._home.put(messages.encode(messages.message_type("std_msgs/msg/Empty")()))

        def at_start() -> bool:
            with self._lock:
                joints, status = self._joints, self._status
            assert joints is not None and status is not None  # heard() held
            away = float(np.abs(joints - self._start).max())
            return away < HOME_TOLERANCE_RAD and status.state == DriverState.IDLE

        def answered() -> bool:
            with self._lock:
                failed = progress.failure()
            return bool(failed) or at_start()

        wait_for(answered, left())
        with self._lock:
            failed, ended_short = progress.failure(), progress.ended_short
        if failed:
            return ArmCommandOutcome(False, failed, ended_short)
        if at_start():
            return ArmCommandOutcome(True, "the arm is at the start pose")
        return ArmCommandOutcome(False, f"not at the start pose: driver {self._describe()}")

    def close(self) -> None:
        """Undeclare the publishers and subscribers (the session stays open)."""
        for entity in (self._status_subscriber, self._estop, self._release, self._home):
            entity.undeclare()

    def __enter__(self) -> ArmCommands:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
