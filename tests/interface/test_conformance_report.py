"""The conformance runner and report, without a driver: every check runs whatever the others
gave, failures carry their likely cause, dependants are skipped with the reason; and the rate
check judges joint states by their stamps, so a publisher delayed now and then still passes."""

from __future__ import annotations

import itertools
import re
import threading
import time

import numpy as np
import pytest

from gpn_hil.hil.stack import free_port, wait_for, wait_until_matched
from gpn_hil.interface import conformance, messages
from gpn_hil.interface.arm import HOME_ENDED, HOMING_REASON, joint_state_msg
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.conformance import (
    FAILED,
    PASSED,
    SKIPPED,
    Check,
    CheckFailedError,
    ConformanceError,
    DriverUnderTest,
    check_home,
    check_joint_state_rate,
    median_period,
    require,
    run_checks,
)
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.config import RIGHT_ARM_JOINTS


class _FakeDriver:
    """What the runner reads of a driver: whether it reported a fault."""

    def __init__(self) -> None:
        self.faults_seen = 0
        self.last_fault = ""

    def fault(self, reason: str) -> None:
        self.faults_seen += 1
        self.last_fault = reason


def _passes(driver) -> str:
    return "fine"


def _fails(driver) -> str:
    require(False, "saw nothing", "publish something")
    return "unreachable"


def _breaks(driver) -> str:
    raise RuntimeError("boom")


def _never_ready(driver) -> str | None:
    return "the driver is fault (no joint states), not idle"


def test_every_check_runs_and_failures_carry_their_cause() -> None:
    driver = _FakeDriver()
    ran = []

    def passes_and_records(driver) -> str:
        ran.append(driver)
        return "still ran"

    report = run_checks(
        [
            Check("first", _passes),
            Check("broken", _fails),
            Check("after broken", _passes, after="broken"),
            Check("not ready", _passes, needs=(_never_ready,)),
            Check("raises", _breaks),
            Check("last", passes_and_records),
        ],
        driver,
    )
    assert [r.status for r in report.results] == [PASSED, FAILED, SKIPPED, SKIPPED, FAILED, PASSED]
    assert ran == [driver]  # the checks after the failures still ran
    broken = report.result("broken")
    assert (broken.detail, broken.likely_cause) == ("saw nothing", "publish something")
    assert report.result("after broken").detail == "needs 'broken' to pass first"
    assert report.result("not ready").detail == _never_ready(None)
    assert "RuntimeError: boom" in report.result("raises").detail
    assert [r.name for r in report.failures] == ["broken", "raises"]
    assert [r.name for r in report.skipped] == ["after broken", "not ready"]
    assert not report.all_passed

    text = str(report)
    assert "ok   first: fine" in text
    assert "FAIL broken: saw nothing\n     likely cause: publish something" in text
    assert "skip after broken: needs 'broken' to pass first" in text
    assert text.endswith("6 checks: 2 passed, 2 failed, 2 skipped")
    with pytest.raises(ConformanceError) as raised:
        report.raise_if_failed()
    message = str(raised.value)
    assert message.startswith("driver conformance: 6 checks: 2 passed, 2 failed, 2 skipped")
    for name in ("broken", "raises", "after broken", "not ready"):
        assert f" {name}: " in message
    assert "ok   " not in message  # only what did not pass


def test_a_report_of_passed_checks_raises_nothing() -> None:
    report = run_checks([Check("a", _passes), Check("b", _passes, after="a")], _FakeDriver())
    assert report.all_passed and not report.failures and not report.skipped
    report.raise_if_failed()
    assert report.lines() == [
        "ok   a: fine",
        "ok   b: fine",
        "2 checks: 2 passed, 0 failed, 0 skipped",
    ]
    with pytest.raises(KeyError):
        report.result("c")


def test_a_check_the_driver_faulted_in_is_made_again() -> None:
    driver = _FakeDriver()
    attempts = []

    def faults_once(driver) -> str:
        attempts.append(1)
        if len(attempts) == 1:
            driver.fault("the robot's joint states stopped")
            require(False, "state fault after the refusal", "stay idle")
        return "refused"

    def always_faults(driver) -> str:
        driver.fault("the robot's joint states stopped")
        require(False, "state fault after the refusal", "stay idle")
        return "unreachable"

    report = run_checks(
        [Check("transient", faults_once), Check("persistent", always_faults)], driver
    )
    assert len(attempts) == 2
    transient, persistent = report.results
    assert transient.passed
    assert (
        transient.detail == "refused (passed on attempt 2; the driver faulted in the earlier ones)"
    )
    assert persistent.status == FAILED and persistent.likely_cause == "stay idle"
    assert persistent.detail == (
        "state fault after the refusal (the driver faulted in each of 3 attempts: "
        "the robot's joint states stopped)"
    )


def test_median_period_ignores_occasional_stalls() -> None:
    steady = np.arange(100) * 0.01
    stalled = steady + np.repeat(np.arange(5) * 0.15, 20)  # 150 ms stalls, 5 in 100 messages
    assert median_period(stalled) == pytest.approx(0.01)
    assert median_period(np.arange(100) * 0.02) == pytest.approx(0.02)
    with pytest.raises(ValueError):
        median_period([1.0])


def _publish_states(session, period: float, stop: threading.Event) -> None:
    """Joint states stamped every `period` s but for a 150 ms gap every 20 (a driver delayed now
    and then), sent in bursts of 10 every 150 ms (a slow bus or a delayed subscriber): ~67 a
    second arrive, which a count per second fails however steady the driver's stamps."""
    publisher = session.declare_publisher(messages.JOINT_STATES_KEY)
    q = np.zeros(7)
    stamp = time.time()
    for sent in itertools.count(1):
        if stop.is_set():
            break
        publisher.put(messages.encode(joint_state_msg(stamp, RIGHT_ARM_JOINTS, q, q)))
        stamp += period + (0.15 if sent % 20 == 0 else 0.0)
        if sent % 10 == 0:
            time.sleep(0.15)
    publisher.undeclare()


def _median_ms(detail: str) -> float:
    return float(re.search(r"median period ([\d.]+) ms", detail).group(1))


def _rate_check(model, period: float) -> str:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    still = np.zeros((2, 7))
    throw = JointTrajectory(np.array([0.0, 1.0]), still, still, still, RIGHT_ARM_JOINTS)
    stop = threading.Event()
    with open_session(listen=[endpoint]) as fake_driver, open_session(connect=[endpoint]) as bus:
        publisher = threading.Thread(target=_publish_states, args=(fake_driver, period, stop))
        publisher.start()
        try:
            with DriverUnderTest(bus, (throw, 0.5), model.limits) as driver:
                return check_joint_state_rate(driver)
        finally:
            stop.set()
            publisher.join()


def test_rate_check_passes_a_100_hz_publisher_delayed_now_and_then(model) -> None:
    assert _median_ms(_rate_check(model, period=0.01)) == 10.0


def test_rate_check_fails_a_50_hz_publisher_with_the_likely_cause(model) -> None:
    with pytest.raises(CheckFailedError) as failed:
        _rate_check(model, period=0.02)
    assert "median period 20.0 ms (50 Hz) over 100 header stamps" in failed.value.detail
    assert "≥ 100 Hz" in failed.value.likely_cause


def _home_check(model, homing: str, ended: str) -> str:
    """`check_home` against a fake driver on the bus whose arm is at the start pose, and which
    answers a home with an 'executing' status reasoned `homing`, then an 'idle' one `ended`."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    start = np.asarray(model.start_pose, float)
    still = np.repeat(start[None], 2, axis=0)
    throw = JointTrajectory(np.array([0.0, 1.0]), still, 0 * still, 0 * still, RIGHT_ARM_JOINTS)
    stop = threading.Event()
    with open_session(listen=[endpoint]) as fake_driver, open_session(connect=[endpoint]) as bus:
        statuses = fake_driver.declare_publisher(messages.DRIVER_STATUS_KEY)
        states = fake_driver.declare_publisher(messages.JOINT_STATES_KEY)

        current = ["idle", ""]  # state, reason: what the status says, as a driver's
        publishing = threading.Lock()  # a status is built and put in one go, as a driver's

        def status(*change: str) -> None:
            """Publish the status, first changed to `change` (state, reason) if given."""
            with publishing:
                if change:
                    current[:] = change
                msg = messages.message_type("gpn_hil_msgs/msg/DriverStatus")(
                    header=messages.header(time.time(), "base"),
                    backend="fake",
                    state=current[0],
                    reason=current[1],
                    throw_id=0,
                    rejected=0,
                )
                statuses.put(messages.encode(msg))

        def home(sample) -> None:
            status("executing", homing)
            # Long enough for the 10 Hz status to say it again: one lost put loses nothing.
            time.sleep(0.3)
            status("idle", ended)

        def publish() -> None:  # joint states at 100 Hz, the status again at 10 Hz
            for tick in itertools.count():
                if stop.wait(0.01):
                    break
                zero = np.zeros(7)
                states.put(
                    messages.encode(joint_state_msg(time.time(), RIGHT_ARM_JOINTS, start, zero))
                )
                if tick % 10 == 0:
                    status()

        homes = fake_driver.declare_subscriber(messages.HOME_KEY, home)
        publisher = threading.Thread(target=publish)
        publisher.start()
        try:
            with DriverUnderTest(bus, (throw, 0.5), model.limits) as driver:
                assert wait_until_matched(bus, messages.HOME_KEY, timeout=30)
                assert wait_for(lambda: driver.state == "idle" and driver.position is not None, 30)
                return check_home(driver)
        finally:
            stop.set()
            publisher.join()
            homes.undeclare()


def test_home_check_passes_a_home_worded_as_the_contract_says(model) -> None:
    assert _home_check(model, HOMING_REASON, f"{HOME_ENDED}completed").startswith(
        "back at the start pose"
    )


def test_home_check_fails_a_home_worded_otherwise_with_the_likely_cause(model, monkeypatch) -> None:
    # Wrong wording fails whenever the wait ends; a short one keeps the test short.
    monkeypatch.setattr(conformance, "HOME_TIMEOUT_S", 2.0)
    with pytest.raises(CheckFailedError) as failed:
        _home_check(model, "homing", "done")
    assert "nothing of the move" in failed.value.detail
    assert f"reason {HOMING_REASON!r}" in failed.value.likely_cause
    with pytest.raises(CheckFailedError) as failed:
        _home_check(model, HOMING_REASON, "done")
    assert "the statuses said nothing of its end" in failed.value.detail
