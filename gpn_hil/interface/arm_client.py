"""The planner's view of an arm: `ArmClient` knows only the contract, not the backend.

    client = ArmClient(session)
    execution = client.run(throw_id, trajectory, release_time)   # ExecutionResult message

`run` checks that a driver is there and idle (waiting up to `IDLE_WAIT_S` for one that says it
is executing), sends the ThrowCommand, keeps the planner's heartbeat going at 20 Hz (the
driver's watchdog holds the arm without it), and returns the driver's ExecutionResult for that
throw. It never waits forever: a driver that goes silent
mid-throw raises `DriverLostError`, and a command the driver refuses raises
`CommandRefusedError` with the driver's reason.
"""

from __future__ import annotations

import threading
import time

from gpn_hil.interface import messages
from gpn_hil.interface.arm import DriverState, throw_command
from gpn_hil.interface.bus import declare_exact_subscriber, declare_publisher
from gpn_hil.motion.trajectory import JointTrajectory

HEARTBEAT_PERIOD = 0.05
# How long after the trajectory's end a driver that still reports its status may take to send
# the result: a real arm's drive home comes first, and one that ends short is followed by more
# moves (`gpn_hil.drivers.ros_arm.HOME_MOVES`, each from where the arm settled).
RESULT_ALLOWANCE_S = 30.0
# How long a throw waits for a driver whose latest status says "executing" to say "idle" before
# it is refused. The driver sends "idle" before a throw's result, yet the next throw can read a
# stale "executing": the two come on subscribers of their own, which zenoh-python calls on
# threads of their own, so the result can be handled first; and the driver's periodic status,
# read before the "idle" one, can go out after it. (4 of 75 throws of one Experiment 1r column
# were refused so, back to back; which of the two it was is not known.) The driver's status
# goes out every 0.1 s.
IDLE_WAIT_S = 2.0


class DriverLostError(RuntimeError):
    """No driver answers (before or during a throw)."""


class CommandRefusedError(RuntimeError):
    """The driver refused the command; the message is its reason."""


class ArmClient:
    """Sends throws to whichever driver serves the contract on `session`.

    Args:
        session: an open zenoh session.
        silence_s: a driver whose status has been silent this long is lost.
        idle_wait_s: how long a throw waits for an executing driver to be idle
            (`IDLE_WAIT_S`).
    """

    def __init__(self, session, silence_s: float = 1.0, idle_wait_s: float = IDLE_WAIT_S) -> None:
        self.silence_s = silence_s
        self.idle_wait_s = idle_wait_s
        self._lock = threading.Condition()
        self._status = None
        self._status_at = 0.0
        self._executions: dict[int, object] = {}
        self._throws = declare_publisher(session, messages.THROW_KEY)
        self._heartbeat = declare_publisher(session, messages.HEARTBEAT_KEY)
        self._subscribers = [
            declare_exact_subscriber(session, key, handler, lambda reason: None)
            for key, handler in (
                (messages.DRIVER_STATUS_KEY, self._on_status),
                (messages.EXECUTION_KEY, self._on_execution),
            )
        ]

    def _on_status(self, sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus")
        except messages.MessageError:
            return  # not a status; the driver's next one will come
        with self._lock:
            self._status, self._status_at = msg, time.monotonic()
            self._lock.notify_all()

    def _on_execution(self, sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/ExecutionResult")
        except messages.MessageError:
            return
        with self._lock:
            self._executions[msg.throw_id] = msg
            self._lock.notify_all()

    def status(self):
        """(latest DriverStatus or None, seconds since it arrived)."""
        with self._lock:
            return self._status, time.monotonic() - self._status_at

    def run(
        self,
        throw_id: int,
        trajectory: JointTrajectory,
        release_time: float,
        abort: threading.Event | None = None,
    ):
        """Execute one throw; its ExecutionResult message.

        Heartbeats go out every `HEARTBEAT_PERIOD` while the throw runs. Once `abort` is set
        they stop, so the driver's watchdog holds the arm within its window (0.25 s by
        default), and this waits for that "stopped" result.

        Raises:
            DriverLostError: no status for `2 × silence_s` before (a driver that has not said
                anything yet is waited for that long), or `silence_s` during.
            CommandRefusedError: the driver is not idle (executing for `idle_wait_s`), or
                refused this command.
        """
        with self._lock:
            self._lock.wait_for(lambda: self._status is not None, 2 * self.silence_s)
            self._lock.wait_for(
                lambda: self._status is None or self._status.state != DriverState.EXECUTING,
                self.idle_wait_s,
            )
        status, silent = self.status()
        if status is None or silent > 2 * self.silence_s:
            raise DriverLostError(
                "no driver status yet" if status is None else f"no driver status for {silent:.1f} s"
            )
        if status.state != DriverState.IDLE:
            why = f": {status.reason}" if status.reason else ""
            raise CommandRefusedError(f"the driver is {status.state}{why}")
        if abort is not None and abort.is_set():
            raise CommandRefusedError("aborted before the throw was sent")
        self._throws.put(messages.encode(throw_command(throw_id, trajectory, release_time)))
        deadline = time.monotonic() + trajectory.duration + RESULT_ALLOWANCE_S
        while time.monotonic() < deadline:
            if abort is None or not abort.is_set():
                self._heartbeat.put(messages.encode(messages.header(time.time())))
            with self._lock:
                self._lock.wait_for(lambda: throw_id in self._executions, HEARTBEAT_PERIOD)
                execution = self._executions.pop(throw_id, None)
                status, silent = self._status, time.monotonic() - self._status_at
            if execution is not None:
                return execution
            if status is not None and status.reason.startswith(f"throw {throw_id} refused"):
                raise CommandRefusedError(status.reason)
            if silent > self.silence_s:
                raise DriverLostError(f"driver silent for {silent:.1f} s mid-throw")
        raise DriverLostError("no execution result from the driver")

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
