"""`ArmClient` against a stand-in driver on loopback zenoh: a stale "executing" status is waited
out, a driver that stays executing is refused after the wait, and a faulted or e-stopped one at
once."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.hil.stack import free_port, wait_until_matched
from gpn_hil.interface import messages
from gpn_hil.interface.arm_client import ArmClient, CommandRefusedError
from gpn_hil.interface.bus import declare_exact_subscriber, declare_publisher, open_session
from gpn_hil.motion.retiming import ThrowRetimer


class StandInDriver:
    """Publishes a DriverStatus every 0.1 s with whatever `state` is now, and answers every
    throw with a completed ExecutionResult."""

    def __init__(self, session, state: str) -> None:
        self.state = state
        self.throws: list[int] = []
        self._status = declare_publisher(session, messages.DRIVER_STATUS_KEY)
        self._results = declare_publisher(session, messages.EXECUTION_KEY)
        self._subscriber = declare_exact_subscriber(
            session, messages.THROW_KEY, self._on_throw, lambda reason: None
        )
        self._running = True
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self._thread.start()

    def _publish(self) -> None:
        status = messages.message_type("gpn_hil_msgs/msg/DriverStatus")
        while self._running:
            msg = status(
                header=messages.header(time.time(), "base"),
                backend="stand-in",
                state=self.state,
                reason="",
                throw_id=0,
                rejected=0,
            )
            self._status.put(messages.encode(msg))
            time.sleep(0.1)

    def _on_throw(self, sample) -> None:
        command = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/ThrowCommand")
        self.throws.append(int(command.throw_id))
        result = messages.message_type("gpn_hil_msgs/msg/ExecutionResult")(
            header=messages.header(time.time(), "base"),
            throw_id=command.throw_id,
            outcome="completed",
            reason="",
            release_time=0.5,
        )
        self._results.put(messages.encode(result))

    def close(self) -> None:
        self._running = False
        self._thread.join()
        self._subscriber.undeclare()


@contextlib.contextmanager
def driver_and_client(state: str, idle_wait_s: float) -> Iterator[tuple[StandInDriver, ArmClient]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(listen=[endpoint]) as side, open_session(connect=[endpoint]) as planner:
        driver = StandInDriver(side, state)
        client = ArmClient(planner, idle_wait_s=idle_wait_s)
        try:
            assert wait_until_matched(planner, messages.THROW_KEY, 30)
            yield driver, client
        finally:
            client.close()
            driver.close()


@pytest.fixture(scope="module")
def throw(model):
    with np.load(shipped.REPERTOIRE) as data:
        return ThrowRetimer(model).retime(data["policies"][5])


def test_a_throw_waits_for_an_executing_driver_to_say_idle(throw) -> None:
    with driver_and_client("executing", idle_wait_s=120.0) as (driver, client):
        results: list = []
        running = threading.Thread(
            target=lambda: results.append(client.run(7, throw.trajectory, throw.release_time))
        )
        running.start()
        running.join(0.5)
        assert running.is_alive() and driver.throws == []  # waiting, nothing sent
        driver.state = "idle"
        running.join(60)  # a hang guard
        assert not running.is_alive()
        (execution,) = results
        assert execution.throw_id == 7 and execution.outcome == "completed"
        assert driver.throws == [7]


def test_a_driver_that_stays_executing_is_refused_after_the_wait(throw) -> None:
    with driver_and_client("executing", idle_wait_s=0.3) as (driver, client):
        asked = time.monotonic()
        with pytest.raises(CommandRefusedError, match="the driver is executing"):
            client.run(8, throw.trajectory, throw.release_time)
        assert time.monotonic() - asked >= 0.3  # it waited
        time.sleep(0.2)  # a throw put before the refusal would have arrived by now
        assert driver.throws == []


@pytest.mark.parametrize("state", ["fault", "estop"])
def test_a_faulted_or_stopped_driver_is_refused_without_the_wait(throw, state) -> None:
    with driver_and_client(state, idle_wait_s=120.0) as (driver, client):
        asked = time.monotonic()
        with pytest.raises(CommandRefusedError, match=f"the driver is {state}"):
            client.run(9, throw.trajectory, throw.release_time)
        assert time.monotonic() - asked < 60  # not the 120 s an executing driver gets
        assert driver.throws == []
