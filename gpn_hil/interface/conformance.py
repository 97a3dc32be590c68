"""The driver conformance suite: does a running arm-driver process honour the contract?

Like Gymnasium's `check_env`, it exercises a driver from the outside, only over zenoh, so it runs
against any backend (the emulator, a Baxter bridge, a ros2_control arm) in a process of its own.
Each contract property is one small `check_*` function that returns what it saw or raises
`CheckFailedError` with the most likely cause; `check_driver` runs them all and reports on each:

    with open_session(connect=[endpoint]) as session:
        report = check_driver(session, test_throw)
    print(report)            # per check "ok   name: what it saw", "FAIL …" + likely cause, "skip …"
    report.raise_if_failed() # ConformanceError listing every check that did not pass

`test_throw` is a (JointTrajectory, release_time) the arm can safely execute from its start
pose. The checks, in order: joint states (the 7 right-arm names, finite, ≥ 100 Hz by the median
period of their header stamps); status idle; the world's obstacle map answered on a get, bad
maps refused with the map held unchanged (malformed, NaN, negative size, on the robot's base),
and a valid one either placed (then the earlier one put back) or refused (a real arm); every
kind of bad command refused with its reason while nothing moves (malformed bytes, wrong joint
names, NaN, wrong length, non-monotonic time, out-of-limit position and velocity, start jump,
stale stamp, release outside the trajectory);
motion between samples beyond the limits (a 1 rad jump in 10 ms, stated velocities that do not
match the positions) refused with a reason naming the joint, while nothing moves; a valid throw
executed to "completed" and back to idle; the watchdog stopping a throw whose planner falls
silent, then robot/right_arm/home bringing the arm back to the start pose; the e-stop
refusing commands while engaged, clearing, and stopping a throw, then home again.

A check that needs the driver idle or the arm at the start pose first waits for it (homing the
arm if it is elsewhere) and is skipped, with the reason, if that does not come; a home check is
skipped when the stop before it failed. So one failure does not cascade into meaningless ones.
Every wait is for an event, with a generous timeout: a loaded machine slows the suite down but
does not fail a conforming driver.
"""

from __future__ import annotations

import itertools
import json
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np
import zenoh

from gpn_hil.interface import messages
from gpn_hil.interface.arm import (
    HOME_ENDED,
    HOMING_REASON,
    DriverState,
    ExecutionOutcome,
    HomeProgress,
    starts_away_from_the_arm,
    throw_command,
)
from gpn_hil.motion.obstacles import BoxObstacle, ObstacleMap, ObstacleMapError
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

logger = logging.getLogger(__name__)

BLOCK = zenoh.CongestionControl.BLOCK

PASSED, FAILED, SKIPPED = "passed", "failed", "skipped"

MIN_STATE_RATE_HZ = 100.0
# The median period may exceed 1/100 Hz by 5 %: sleep granularity and clock rounding, not a
# slower publisher (one at 95 Hz has a median period of 10.5 ms and fails).
MAX_STATE_PERIOD_S = 1.05 / MIN_STATE_RATE_HZ
RATE_WINDOW = 100  # joint states collected per rate check
MIN_RATE_SAMPLES = 50  # fewer than this in STATE_TIMEOUT_S and the rate is not judged
# Timeouts wait for an event and are ~10× what a conforming driver needs on an idle machine, so
# that a loaded one (threads delayed by tens of ms, whole seconds now and then) passes too.
STATE_TIMEOUT_S = 10.0  # to collect a window of joint states (1 s at 100 Hz)
EVENT_TIMEOUT_S = 10.0  # for a status, a refusal, a state change, a result after a stop
HOME_TIMEOUT_S = 30.0  # for the drive back to the start pose
THROW_TIMEOUT_MARGIN_S = 30.0  # beyond the throw's duration, for its execution result
HEARTBEAT_PERIOD_S = 0.05  # 20 Hz, the planner's rate in the contract
AT_START_RAD = 0.02  # the arm is at the start pose when every joint is this close
STILL_RAD = 1e-3  # a refused command may move no joint more than this

DRIVER_SERVER_HINT = (
    "DriverServer (gpn_hil/drivers/server.py) does this for every backend; a driver that serves "
    "itself must do it too"
)


class ConformanceError(AssertionError):
    """A driver that does not honour the contract; the message lists every check it failed."""


class CheckFailedError(Exception):
    """Raised by a check whose contract property does not hold.

    Args:
        detail: what the check saw.
        likely_cause: what the driver most likely does wrong, told to its author.
    """

    def __init__(self, detail: str, likely_cause: str) -> None:
        super().__init__(detail)
        self.detail = detail
        self.likely_cause = likely_cause


def require(condition: bool, detail: str, likely_cause: str) -> None:
    """Raise `CheckFailedError(detail, likely_cause)` unless `condition`.

    Raises:
        CheckFailedError: `condition` is false.
    """
    if not condition:
        raise CheckFailedError(detail, likely_cause)


def wait_until(
    condition: Callable[[], bool],
    timeout: float,
    every: float = 0.02,
    each_poll: Callable[[], None] | None = None,
) -> bool:
    """Poll `condition` until it holds or `timeout` s pass.

    Args:
        condition: what to wait for.
        timeout: the most seconds to wait.
        every: seconds between polls.
        each_poll: called before every poll (e.g. to send a heartbeat), or None.

    Returns:
        Whether `condition` held (its value at the deadline if it never did before).
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if each_poll is not None:
            each_poll()
        if condition():
            return True
        time.sleep(every)
    return bool(condition())


def median_period(stamps: Sequence[float]) -> float:
    """The median interval between consecutive `stamps` (s), robust to occasional gaps.

    A publisher delayed now and then by a loaded machine leaves a few long intervals; the median
    of the intervals stays the publisher's period, where a count per second would not.

    Args:
        stamps: ≥ 2 times, in the order the messages were sent.

    Returns:
        The median of the differences, s.

    Raises:
        ValueError: fewer than 2 stamps.
    """
    if len(stamps) < 2:
        raise ValueError(f"a period needs at least 2 stamps, got {len(stamps)}")
    return float(np.median(np.diff(np.asarray(stamps, float))))


# -- the report ------------------------------------------------------------------------------------

_MARKS = {PASSED: "ok  ", FAILED: "FAIL", SKIPPED: "skip"}


@dataclass(frozen=True)
class CheckResult:
    """One check's outcome.

    Attributes:
        name: the check, e.g. "refuses NaN position".
        status: PASSED, FAILED or SKIPPED.
        detail: what the check saw; for a skipped check, why it could not run.
        likely_cause: for a failed check, what the driver most likely does wrong; else "".
    """

    name: str
    status: str
    detail: str
    likely_cause: str = ""

    @property
    def passed(self) -> bool:
        """Whether the check ran and the property holds."""
        return self.status == PASSED

    def lines(self) -> list[str]:
        """'ok   name: detail' (FAIL, skip), then the likely cause of a failure on its own line."""
        lines = [f"{_MARKS[self.status]} {self.name}: {self.detail}"]
        if self.likely_cause:
            lines.append(f"     likely cause: {self.likely_cause}")
        return lines

    def __str__(self) -> str:
        return "\n".join(self.lines())


@dataclass(frozen=True)
class ConformanceReport:
    """Every check's result, in the order they ran.

    Attributes:
        results: one `CheckResult` per check.
    """

    results: tuple[CheckResult, ...]

    @property
    def failures(self) -> list[CheckResult]:
        """The checks that ran and failed."""
        return [result for result in self.results if result.status == FAILED]

    @property
    def skipped(self) -> list[CheckResult]:
        """The checks that could not run (an earlier failure left no state to run them in)."""
        return [result for result in self.results if result.status == SKIPPED]

    @property
    def all_passed(self) -> bool:
        """Whether every check ran and passed."""
        return all(result.passed for result in self.results)

    def result(self, name: str) -> CheckResult:
        """The result of the check called `name`.

        Raises:
            KeyError: no check of that name ran.
        """
        for result in self.results:
            if result.name == name:
                return result
        raise KeyError(name)

    def summary(self) -> str:
        """E.g. '21 checks: 19 passed, 1 failed, 1 skipped'."""
        counts = Counter(result.status for result in self.results)
        return (
            f"{len(self.results)} checks: {counts[PASSED]} passed, {counts[FAILED]} failed, "
            f"{counts[SKIPPED]} skipped"
        )

    def lines(self) -> list[str]:
        """Every result's lines, then the summary."""
        return [line for result in self.results for line in result.lines()] + [self.summary()]

    def __str__(self) -> str:
        return "\n".join(self.lines())

    def raise_if_failed(self) -> None:
        """Raise unless every check passed.

        Raises:
            ConformanceError: naming every failed check (with its likely cause) and every
                skipped one (with why it could not run).
        """
        if self.all_passed:
            return
        unproven = [line for result in self.failures + self.skipped for line in result.lines()]
        raise ConformanceError("\n".join([f"driver conformance: {self.summary()}", *unproven]))


# -- the runner ------------------------------------------------------------------------------------

Precondition = Callable[["DriverUnderTest"], "str | None"]


@dataclass(frozen=True)
class Check:
    """One contract property and how to check it.

    Attributes:
        name: how the report names it.
        run: checks the property on a `DriverUnderTest`; returns what it saw, raises
            `CheckFailedError` if the property does not hold.
        needs: what must hold before it can run, each returning why not (or None); the check is
            skipped with the first such reason.
        after: the name of an earlier check that must have passed because this one starts from
            the state it leaves (e.g. home after a stop), or None.
    """

    name: str
    run: Callable[[DriverUnderTest], str]
    needs: tuple[Precondition, ...] = ()
    after: str | None = None


# A driver that faults while the robot's feed stalls (a loaded machine can stall an emulated
# robot for longer than the driver's feed timeout) conforms, but leaves that probe proving
# nothing: the probe is made again, and fails only if the driver faults every time.
ATTEMPTS_WHEN_FAULTED = 3


def run_checks(checks: Sequence[Check], driver: DriverUnderTest) -> ConformanceReport:
    """Run every check in order, whatever the earlier ones gave.

    A check that does not pass while the driver reports a fault is made again (after its
    preconditions), up to ATTEMPTS_WHEN_FAULTED attempts; its detail then says so.

    Args:
        checks: the checks, in the order the driver's state flows through them.
        driver: what they exercise (its `faults_seen` and `last_fault` tell of faults).

    Returns:
        One result per check.
    """
    results: list[CheckResult] = []
    passed: set[str] = set()
    for check in checks:
        result = _run_check(check, driver, passed)
        if result.passed:
            passed.add(check.name)
        results.append(result)
    return ConformanceReport(tuple(results))


def _run_check(check: Check, driver: DriverUnderTest, passed: set[str]) -> CheckResult:
    """`check`'s result: skipped if it needs an earlier check that did not pass (not in
    `passed`), else what an attempt gave; an attempt that did not pass while the driver
    reported a fault is made again, up to ATTEMPTS_WHEN_FAULTED in all."""
    if check.after is not None and check.after not in passed:
        return CheckResult(check.name, SKIPPED, f"needs {check.after!r} to pass first")
    for attempt in range(1, ATTEMPTS_WHEN_FAULTED + 1):
        faults_before = driver.faults_seen
        result = _attempt_check(check, driver)
        faulted = driver.faults_seen > faults_before
        if result.passed or not faulted:
            break
        logger.warning("conformance check %r, attempt %d: %s", check.name, attempt, result.detail)
    if attempt == 1:
        return result
    if result.passed:
        note = f"passed on attempt {attempt}; the driver faulted in the earlier ones"
    elif faulted:
        note = f"the driver faulted in each of {attempt} attempts: {driver.last_fault}"
    else:
        note = f"on attempt {attempt}; the driver faulted in the earlier ones"
    return CheckResult(result.name, result.status, f"{result.detail} ({note})", result.likely_cause)


def _attempt_check(check: Check, driver: DriverUnderTest) -> CheckResult:
    """One attempt at `check`: skipped if a precondition does not hold, else what it gave."""
    try:
        for precondition in check.needs:
            unmet = precondition(driver)
            if unmet:
                return CheckResult(check.name, SKIPPED, unmet)
        detail = check.run(driver)
    except CheckFailedError as failure:
        return CheckResult(check.name, FAILED, failure.detail, failure.likely_cause)
    except Exception as exc:  # one check that breaks must not keep the others from running
        logger.exception("conformance check %r raised", check.name)
        return CheckResult(
            check.name,
            FAILED,
            f"the check raised {type(exc).__name__}: {exc}",
            "the driver sent something the check cannot handle, or the check has a bug "
            "(the traceback is in the log)",
        )
    return CheckResult(check.name, PASSED, detail)


# -- the driver as the checks see it ---------------------------------------------------------------

STATE_HISTORY = 1000  # joint states kept (10 s at 100 Hz), enough for any window read at once


class DriverUnderTest:
    """A driver process seen from the bus: what it publishes, and the commands the checks send.

    A context manager; closing it undeclares its subscribers and publishers.

    Args:
        session: an open zenoh session that reaches the driver.
        test_throw: a (trajectory, release time) safe to execute from the start pose.
        limits: the arm's `JointLimits` (for the out-of-limit probes).
    """

    def __init__(self, session, test_throw: tuple[JointTrajectory, float], limits) -> None:
        self.session = session
        self.trajectory, self.release_time = test_throw
        self.limits = limits
        self.start_pose = np.asarray(self.trajectory.positions[0], float)
        self.undecodable: Counter[str] = Counter()  # per key, messages that did not decode
        self.faults_seen = 0  # status messages reporting state "fault"
        self.last_fault = ""  # the reason in the latest of them
        self._lock = threading.Lock()
        self._states: deque = deque(maxlen=STATE_HISTORY)
        self._states_received = 0
        self._status = None
        self._home: HomeProgress | None = None  # the latest home's, fed every status
        self._results: list = []
        # Ids unlikely to repeat those of an earlier run against the same driver.
        self._throw_ids = itertools.count(int(time.time()) % 100_000 * 100 + 1)
        # zenoh drops a sample when the send queue is full, which a loaded machine makes likely
        # for a 300 kB throw command; a probe lost that way would read as a driver ignoring it.
        self._throws = session.declare_publisher(messages.THROW_KEY, congestion_control=BLOCK)
        self._heartbeats = session.declare_publisher(
            messages.HEARTBEAT_KEY, congestion_control=BLOCK
        )
        self._maps = session.declare_publisher(messages.OBSTACLES_KEY, congestion_control=BLOCK)
        self._subscribers = [
            session.declare_subscriber(messages.JOINT_STATES_KEY, self._on_state),
            session.declare_subscriber(messages.DRIVER_STATUS_KEY, self._on_status),
            session.declare_subscriber(messages.EXECUTION_KEY, self._on_result),
        ]

    def __enter__(self) -> DriverUnderTest:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare what was declared on the session."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._throws.undeclare()
        self._heartbeats.undeclare()
        self._maps.undeclare()

    # -- what the driver says -------------------------------------------------------------------

    def _decode(self, sample, key: str, type_name: str):
        try:
            return messages.decode(sample.payload.to_bytes(), type_name)
        except messages.MessageError:
            with self._lock:
                self.undecodable[key] += 1
            return None

    def _on_state(self, sample) -> None:
        msg = self._decode(sample, messages.JOINT_STATES_KEY, "sensor_msgs/msg/JointState")
        if msg is not None:
            with self._lock:
                self._states.append(msg)
                self._states_received += 1

    def _on_status(self, sample) -> None:
        msg = self._decode(sample, messages.DRIVER_STATUS_KEY, "gpn_hil_msgs/msg/DriverStatus")
        if msg is not None:
            self._status = msg
            home = self._home
            if home is not None:
                home.follow(msg)
            if msg.state == DriverState.FAULT:
                self.faults_seen += 1
                self.last_fault = msg.reason

    def _on_result(self, sample) -> None:
        msg = self._decode(sample, messages.EXECUTION_KEY, "gpn_hil_msgs/msg/ExecutionResult")
        if msg is not None:
            with self._lock:
                self._results.append(msg)

    def next_states(self, count: int, timeout: float) -> list:
        """The next `count` joint states to arrive, fewer if `timeout` s pass first.

        Args:
            count: how many (at most STATE_HISTORY).
            timeout: the most seconds to wait for them.

        Returns:
            sensor_msgs/msg/JointState messages, in arrival order.
        """
        with self._lock:
            start = self._states_received
        wait_until(lambda: self._states_received - start >= count, timeout)
        with self._lock:
            arrived = min(self._states_received - start, len(self._states))
            return list(self._states)[len(self._states) - arrived :][:count]

    @property
    def position(self) -> np.ndarray | None:
        """The latest joint positions (7,), or None before any joint state."""
        with self._lock:
            return np.asarray(self._states[-1].position, float) if self._states else None

    def away_from_start(self) -> float:
        """How far the arm is from the start pose: its largest joint error, rad (inf if unknown)."""
        position = self.position
        if position is None or position.shape != self.start_pose.shape:
            return float("inf")
        return float(np.abs(position - self.start_pose).max())

    @property
    def status(self):
        """The latest gpn_hil_msgs/msg/DriverStatus, or None before any."""
        return self._status

    @property
    def state(self) -> str | None:
        """The driver's state in its latest status (idle, executing, fault, estop), or None."""
        status = self._status
        return None if status is None else status.state

    @property
    def rejected(self) -> int:
        """The refused-command count in the latest status (0 before any)."""
        status = self._status
        return 0 if status is None else status.rejected

    def result_for(self, throw_id: int):
        """The gpn_hil_msgs/msg/ExecutionResult for `throw_id`, or None yet."""
        with self._lock:
            return next((r for r in self._results if r.throw_id == throw_id), None)

    def result_ids(self) -> list[int]:
        """The throw ids of every execution result so far."""
        with self._lock:
            return [result.throw_id for result in self._results]

    # -- what the checks send -------------------------------------------------------------------

    def new_command(self):
        """A fresh ThrowCommand of the test throw, stamped now, with a new throw id (not sent)."""
        return self.command_for(self.trajectory, self.release_time)

    def command_for(self, trajectory: JointTrajectory, release_time: float):
        """A fresh ThrowCommand of `trajectory`, stamped now, with a new throw id (not sent)."""
        return throw_command(next(self._throw_ids), trajectory, release_time)

    def send_payload(self, payload: bytes) -> None:
        """Put `payload` on the throw key as it is."""
        self._throws.put(payload)

    def send_throw(self) -> int:
        """Send the test throw, as it is; its throw id."""
        command = self.new_command()
        self._throws.put(messages.encode(command))
        return command.throw_id

    def heartbeat(self) -> None:
        """One planner heartbeat (what keeps the watchdog from stopping a throw)."""
        self._heartbeats.put(messages.encode(messages.header(time.time())))

    def home(self) -> HomeProgress:
        """Ask the driver to drive the arm to the start pose; what its statuses say of the home
        from now on is read into the returned `HomeProgress`."""
        self._home = HomeProgress(self.rejected)
        empty = messages.message_type("std_msgs/msg/Empty")()
        self.session.put(messages.HOME_KEY, messages.encode(empty), congestion_control=BLOCK)
        return self._home

    def estop(self, engaged: bool) -> None:
        """Engage the e-stop (True: true on robot/estop) or release it (False: an Empty on
        robot/estop/release)."""
        if engaged:
            self.put(messages.ESTOP_KEY, messages.message_type("std_msgs/msg/Bool")(data=True))
        else:
            self.put(messages.ESTOP_RELEASE_KEY, messages.message_type("std_msgs/msg/Empty")())

    def put(self, key: str, message) -> None:
        """Put one message (CDR-encoded) on `key`, which may be any key expression."""
        self.session.put(key, messages.encode(message), congestion_control=BLOCK)

    def put_map(self, payload: bytes) -> None:
        """Put `payload` on world/obstacles as it is."""
        self._maps.put(payload)

    def world(self) -> ObstacleMap | str:
        """The map the driver holds (its answer to a get on world/obstacles), or what was wrong
        with the answers: none in EVENT_TIMEOUT_S, more than one, or one that is not a map."""
        replies = list(self.session.get(messages.OBSTACLES_KEY, timeout=EVENT_TIMEOUT_S))
        answers = [reply.ok for reply in replies if reply.ok is not None]
        if len(answers) != 1:
            return f"{len(answers)} answers to a get on {messages.OBSTACLES_KEY} (one expected)"
        try:
            return ObstacleMap.decode(answers[0].payload.to_bytes(), messages.OBSTACLES_KEY)
        except ObstacleMapError as exc:
            return f"an answer that is not an obstacle map: {exc}"


# -- preconditions: each returns why a check cannot run, or None -----------------------------------


def joint_states_arriving(driver: DriverUnderTest) -> str | None:
    """None once a joint state has arrived; else why not."""
    if wait_until(lambda: driver.position is not None, STATE_TIMEOUT_S):
        return None
    return f"no joint states on {messages.JOINT_STATES_KEY} in {STATE_TIMEOUT_S:.0f} s"


def driver_idle(driver: DriverUnderTest) -> str | None:
    """None once the driver reports idle; else its state."""
    if wait_until(lambda: driver.state == DriverState.IDLE, EVENT_TIMEOUT_S):
        return None
    if driver.status is None:
        return f"no status on {messages.DRIVER_STATUS_KEY} in {EVENT_TIMEOUT_S:.0f} s"
    return f"the driver is {driver.state} ({driver.status.reason}), not idle"


def arm_at_start(driver: DriverUnderTest) -> str | None:
    """None once the idle arm is at the start pose, homing it if it is elsewhere; else why not."""
    if driver.away_from_start() < AT_START_RAD:
        return None
    driver.home()
    if wait_until(
        lambda: driver.away_from_start() < AT_START_RAD and driver.state == DriverState.IDLE,
        HOME_TIMEOUT_S,
    ):
        return None
    return (
        f"the arm is {driver.away_from_start():.3f} rad from the start pose and "
        f"{messages.HOME_KEY} did not bring it back in {HOME_TIMEOUT_S:.0f} s"
    )


READY_AT_START = (joint_states_arriving, driver_idle, arm_at_start)


# -- joint states and status -----------------------------------------------------------------------

NAMES_WINDOW = 10  # joint states whose names are checked

NO_STATES_CAUSE = (
    f"the driver must publish sensor_msgs/msg/JointState (CDR) on {messages.JOINT_STATES_KEY} "
    "at 100 Hz from the moment it is ready"
)


def _require_states(driver: DriverUnderTest, states: list) -> None:
    undecodable = driver.undecodable[messages.JOINT_STATES_KEY]
    require(
        bool(states),
        f"no joint states in {STATE_TIMEOUT_S:.0f} s"
        + (f" ({undecodable} messages that are not a JointState)" if undecodable else ""),
        NO_STATES_CAUSE,
    )


def check_joint_state_names(driver: DriverUnderTest) -> str:
    """Every joint state names the 7 right-arm joints, in order, with one position each."""
    states = driver.next_states(NAMES_WINDOW, STATE_TIMEOUT_S)
    _require_states(driver, states)
    wrong = [tuple(msg.name) for msg in states if tuple(msg.name) != RIGHT_ARM_JOINTS]
    require(
        not wrong,
        f"names {wrong[0] if wrong else ()}",
        f"publish the arm's joints as {', '.join(RIGHT_ARM_JOINTS)}, in that order: map the "
        "robot's own names (and order) to these in the driver's joint_names",
    )
    lengths = sorted({len(msg.position) for msg in states})
    require(
        lengths == [len(RIGHT_ARM_JOINTS)],
        f"{lengths} positions per message",
        "one position per named joint: publish the 7 arm joints' positions, nothing else",
    )
    return f"the 7 right-arm joints ({RIGHT_ARM_JOINTS[0]} … {RIGHT_ARM_JOINTS[-1]}) in order"


def check_joint_states_finite(driver: DriverUnderTest) -> str:
    """No joint state has a NaN or infinite position."""
    states = driver.next_states(RATE_WINDOW, STATE_TIMEOUT_S)
    _require_states(driver, states)
    bad = sum(not np.isfinite(np.asarray(msg.position, float)).all() for msg in states)
    require(
        bad == 0,
        f"{bad} of {len(states)} joint states with NaN or infinite positions",
        "the driver forwards bad feedback: publish only finite states, and report the problem "
        "from ArmDriver.fault() (the status then says 'fault') while the arm's feedback is bad",
    )
    return f"{len(states)} joint states, all positions finite"


def check_joint_state_rate(driver: DriverUnderTest, window: int = RATE_WINDOW) -> str:
    """Joint states come at ≥ 100 Hz, judged by the median period of their header stamps.

    The stamps are the driver's, so neither the bus nor this process being slow to deliver them
    changes the verdict, and the median ignores the driver's own occasional delays.

    Args:
        driver: the driver under test.
        window: how many joint states to judge (at least MIN_RATE_SAMPLES must come in
            STATE_TIMEOUT_S).

    Returns:
        The median period seen.

    Raises:
        CheckFailedError: too few joint states, stamps that do not advance, or a median period
            over MAX_STATE_PERIOD_S.
    """
    states = driver.next_states(window, STATE_TIMEOUT_S)
    _require_states(driver, states)
    require(
        len(states) >= MIN_RATE_SAMPLES,
        f"{len(states)} joint states in {STATE_TIMEOUT_S:.0f} s (need {MIN_RATE_SAMPLES} to "
        "judge the rate)",
        f"publish joint states at {MIN_STATE_RATE_HZ:.0f} Hz, steadily (DriverServer's state_hz)",
    )
    period = median_period([messages.seconds(msg.header.stamp) for msg in states])
    require(
        period > 0,
        f"the header stamps do not advance (median period {period * 1e3:.1f} ms)",
        "stamp every joint state with the time of the arm's feedback, in wall-clock seconds "
        "(time.time())",
    )
    require(
        period <= MAX_STATE_PERIOD_S,
        f"median period {period * 1e3:.1f} ms ({1 / period:.0f} Hz) over {len(states)} header "
        f"stamps (need ≤ {MAX_STATE_PERIOD_S * 1e3:.1f} ms, ≥ {MIN_STATE_RATE_HZ:.0f} Hz)",
        f"publish joint states at ≥ {MIN_STATE_RATE_HZ:.0f} Hz (DriverServer's state_hz); when "
        "the stamps are the arm's feedback times, its feedback must come that fast too",
    )
    return (
        f"median period {period * 1e3:.1f} ms over {len(states)} header stamps "
        f"(≤ {MAX_STATE_PERIOD_S * 1e3:.1f} ms: ≥ {MIN_STATE_RATE_HZ:.0f} Hz)"
    )


def check_status_idle(driver: DriverUnderTest) -> str:
    """The driver publishes its status and, with nothing to do, is idle."""
    arrived = wait_until(lambda: driver.status is not None, EVENT_TIMEOUT_S)
    undecodable = driver.undecodable[messages.DRIVER_STATUS_KEY]
    require(
        arrived,
        f"no status on {messages.DRIVER_STATUS_KEY} in {EVENT_TIMEOUT_S:.0f} s"
        + (f" ({undecodable} messages that are not a DriverStatus)" if undecodable else ""),
        "publish gpn_hil_msgs/msg/DriverStatus at 10 Hz and on every change; " + DRIVER_SERVER_HINT,
    )
    idle = wait_until(lambda: driver.state == DriverState.IDLE, EVENT_TIMEOUT_S)
    require(
        idle,
        f"state {driver.state} ({driver.status.reason})",
        "a ready driver with nothing to do is 'idle'; 'fault' means ArmDriver.fault() returns a "
        "reason (e.g. no joint states from the robot), the reason says which",
    )
    return f"idle ({driver.status.backend})"


# -- refusals --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BadCommand:
    """A family of commands the driver must refuse.

    Attributes:
        name: the family, e.g. "NaN position".
        payload: makes one such command (bytes for the throw key) from the driver under test.
        likely_cause: why a driver would accept it, told to its author.
        reason_means: where clients act on this refusal, recognises its reason (None: any
            reason will do).
    """

    name: str
    payload: Callable[[DriverUnderTest], bytes]
    likely_cause: str
    reason_means: Callable[[str], bool] | None = None


def _corrupted(change: Callable[[object, object], None]) -> Callable[[DriverUnderTest], bytes]:
    """A payload maker: the test throw with `change(command, limits)` applied."""

    def payload(driver: DriverUnderTest) -> bytes:
        command = driver.new_command()
        change(command, driver.limits)
        return messages.encode(command)

    return payload


def _malformed_bytes(driver: DriverUnderTest) -> bytes:
    return b"\x00\x01 definitely not CDR"


def _wrong_joint_names(command, limits) -> None:
    names = command.trajectory.joint_names
    command.trajectory.joint_names = ["left_" + name.removeprefix("right_") for name in names]


def _nan_position(command, limits) -> None:
    command.trajectory.points[3].positions[2] = float("nan")


def _short_point(command, limits) -> None:
    point = command.trajectory.points[2]
    point.positions = point.positions[:6]


def _times_backwards(command, limits) -> None:
    points = command.trajectory.points
    points[4].time_from_start, points[5].time_from_start = (
        points[5].time_from_start,
        points[4].time_from_start,
    )


def _position_beyond_limit(command, limits) -> None:
    command.trajectory.points[5].positions[1] = limits.upper[1] + 0.2


def _velocity_beyond_limit(command, limits) -> None:
    command.trajectory.points[5].velocities[0] = limits.velocity[0] * 1.5


def _start_jump(command, limits) -> None:
    # The whole trajectory moved 0.3 rad on one joint, toward the middle of its range: the
    # motion is as valid as before, only the start is not where the arm is.
    joint = RIGHT_ARM_JOINTS.index(command.trajectory.joint_names[0])
    middle = (limits.lower[joint] + limits.upper[joint]) / 2
    shift = 0.3 if command.trajectory.points[0].positions[0] < middle else -0.3
    for point in command.trajectory.points:
        point.positions[0] += shift


def _stale_stamp(command, limits) -> None:
    command.header = messages.header(time.time() - 30.0, "base")


def _moving_start(command, limits) -> None:
    command.trajectory.points[0].velocities[0] = limits.velocity[0] / 2


def _future_stamp(command, limits) -> None:
    command.header = messages.header(time.time() + 86400.0, "base")


def _late_release(command, limits) -> None:
    command.release_time = 99.0


BAD_COMMANDS = (
    BadCommand(
        "malformed bytes",
        _malformed_bytes,
        "decode every payload on the throw key inside a try and refuse what is not a "
        "ThrowCommand, counting it in the status, without crashing",
    ),
    BadCommand(
        "wrong joint names",
        _corrupted(_wrong_joint_names),
        "compare the trajectory's joint_names with the arm's 7, in order, before executing",
    ),
    BadCommand(
        "NaN position",
        _corrupted(_nan_position),
        "refuse a trajectory with any NaN or infinite position or velocity",
    ),
    BadCommand(
        "wrong length",
        _corrupted(_short_point),
        "refuse a trajectory point whose positions or velocities are not 7 long",
    ),
    BadCommand(
        "non-monotonic time",
        _corrupted(_times_backwards),
        "refuse a trajectory whose time_from_start does not start at 0 and increase strictly",
    ),
    BadCommand(
        "position out of limits",
        _corrupted(_position_beyond_limit),
        "check every point's positions against the arm's limits (ArmDriver.limits, narrowed to "
        "the real arm's if they are tighter)",
    ),
    BadCommand(
        "velocity out of limits",
        _corrupted(_velocity_beyond_limit),
        "check every point's velocities against the arm's velocity limits (ArmDriver.limits)",
    ),
    BadCommand(
        "start jump",
        _corrupted(_start_jump),
        "refuse a trajectory whose first point is more than 0.05 rad from the present position, "
        "taken from the arm's own feedback (joint_state()), never from the commanded values",
        starts_away_from_the_arm,
    ),
    BadCommand(
        "stale command",
        _corrupted(_stale_stamp),
        "refuse a command stamped more than 1 s ago (stamps are time.time(); the driver host's "
        "clock must agree with the planner's, e.g. by NTP)",
    ),
    BadCommand(
        "future-stamped command",
        _corrupted(_future_stamp),
        f"refuse a command stamped more than {messages.MAX_FUTURE_S:g} s ahead of the driver's "
        "clock (messages.stamp_problem): staleness needs a bound on both sides",
    ),
    BadCommand(
        "start not at rest",
        _corrupted(_moving_start),
        "refuse a command whose first point's velocity is not zero (the arm is at rest before "
        "a throw) or whose positions imply a jump to speed (arm.check_motion)",
    ),
    BadCommand(
        "release outside the trajectory",
        _corrupted(_late_release),
        "refuse a release_time outside [0, the trajectory's duration]",
    ),
)


def check_refuses(driver: DriverUnderTest, bad: BadCommand) -> str:
    """The driver refuses `bad`, says so in its status, stays idle and does not move the arm.

    Args:
        driver: the idle driver under test, its arm at the start pose.
        bad: the family of bad command to send.

    Returns:
        The refusal's reason, from the status.

    Raises:
        CheckFailedError: no refusal, the driver not idle after it, or the arm moved.
    """
    still = driver.position
    before = driver.rejected
    driver.send_payload(bad.payload(driver))
    refused = wait_until(lambda: driver.rejected > before, EVENT_TIMEOUT_S)
    require(
        refused,
        f"no refusal in the status in {EVENT_TIMEOUT_S:.0f} s (refused count stays {before})",
        f"{bad.likely_cause}; then raise the status's refused count and give the reason. "
        + DRIVER_SERVER_HINT,
    )
    reason = driver.status.reason
    require(
        bad.reason_means is None or bad.reason_means(reason),
        f"refused, but not in the words clients act on: {reason!r}",
        "word the refusal as gpn_hil.interface.arm.validate_throw does: clients act on it "
        "(on a start jump the planner homes the arm and resends); " + DRIVER_SERVER_HINT,
    )
    require(
        driver.state != DriverState.FAULT,
        f"the driver went to fault during the probe ({reason})",
        "the fault's reason says why (e.g. the robot's joint states stalled for longer than the "
        "driver's feed timeout); with the driver faulted the refusal proves nothing",
    )
    require(
        driver.state == DriverState.IDLE,
        f"state {driver.state} after the refusal",
        "a refused command changes nothing: the driver stays idle",
    )
    if driver.position is None:
        raise CheckFailedError(
            "no joint state since the refusal", "a driver streams joint states at all times"
        )
    moved = float(np.abs(driver.position - still).max())
    require(
        moved < STILL_RAD,
        f"the arm moved {moved:.4f} rad",
        "a refused command must not reach the arm: validate all of it before sending any of it",
    )
    return reason


def _refusal_check(bad: BadCommand) -> Check:
    return Check(f"refuses {bad.name}", partial(check_refuses, bad=bad), needs=READY_AT_START)


JUMP_RAD = 1.0  # the issue #17 attack: one joint 1 rad further …
JUMP_S = 0.01  # … 10 ms after the start, every sample inside the limits, velocities all 0


def _jump_attack(driver: DriverUnderTest) -> tuple[bytes, str]:
    """The first joint jumps JUMP_RAD in JUMP_S s from the start pose and holds, velocities all
    given as 0: every sample is inside the limits, the motion between them 100 rad/s. The payload
    and the joint its refusal must name."""
    names = driver.trajectory.joint_names
    start = driver.start_pose
    target = start.copy()
    up = start[0] + JUMP_RAD <= driver.limits.upper[RIGHT_ARM_JOINTS.index(names[0])]
    target[0] += JUMP_RAD if up else -JUMP_RAD
    positions = np.stack([start, target, target])
    still = np.zeros_like(positions)
    jump = JointTrajectory(np.array([0.0, JUMP_S, 0.5]), positions, still, still, names)
    return messages.encode(driver.command_for(jump, 0.25)), names[0]


def _velocities_not_the_motion(driver: DriverUnderTest) -> tuple[bytes, str]:
    """The test throw with the stated velocities of its most-moving joint all 0: positions,
    velocities, their changes all inside the limits, but the velocities are not the positions'.
    The payload and the joint its refusal must name."""
    moving = int(np.argmax(np.ptp(driver.trajectory.positions, axis=0)))
    command = driver.new_command()
    for point in command.trajectory.points:
        point.velocities[moving] = 0.0
    return messages.encode(command), driver.trajectory.joint_names[moving]


def _as_given(payload: bytes, driver: DriverUnderTest) -> bytes:
    return payload


IMPLIED_MOTION_CAUSE = (
    "judge the motion between consecutive points, not only the points, since the arm follows "
    "the line between them: implied velocity |Δq|/Δt and acceleration |Δv|/Δt per segment, "
    "implied jerk between segments, and the stated velocities against the positions "
    "(gpn_hil.interface.arm.check_motion)"
)


def check_refuses_implied_motion(driver: DriverUnderTest) -> str:
    """Motion between samples beyond the limits is refused, the reason naming the joint, and
    nothing moves: the issue #17 attack (a 1 rad jump in 10 ms, every sample inside the limits)
    and the test throw with one joint's stated velocities zeroed.

    Args:
        driver: the idle driver under test, its arm at the start pose.

    Returns:
        Both refusals' reasons.

    Raises:
        CheckFailedError: either accepted, a reason that does not name the joint, or the arm
            moved (`check_refuses`).
    """
    reasons = []
    for name, probe in (
        (f"a {JUMP_RAD:g} rad jump in {JUMP_S * 1e3:g} ms", _jump_attack),
        ("stated velocities not the motion's", _velocities_not_the_motion),
    ):
        payload, joint = probe(driver)
        bad = BadCommand(name, partial(_as_given, payload), IMPLIED_MOTION_CAUSE)
        reason = check_refuses(driver, bad)
        require(
            joint in reason,
            f"{name} refused, but the reason does not name {joint}: {reason!r}",
            "name the joint, the segment (point indices and times) and the excess (value "
            "against limit) in the refusal",
        )
        reasons.append(f"{name}: {reason}")
    return "; ".join(reasons)


# -- throws, the watchdog, home and the e-stop -----------------------------------------------------


def _throw_timeout(driver: DriverUnderTest) -> float:
    return driver.trajectory.duration + THROW_TIMEOUT_MARGIN_S


def _await_result(driver: DriverUnderTest, throw_id: int, rejected_before: int, heartbeats: bool):
    """The execution result of `throw_id`; fails if the throw is refused or never reported."""
    wait_until(
        lambda: driver.result_for(throw_id) is not None or driver.rejected > rejected_before,
        _throw_timeout(driver),
        every=HEARTBEAT_PERIOD_S,
        each_poll=driver.heartbeat if heartbeats else None,
    )
    result = driver.result_for(throw_id)
    if result is not None:
        return result
    require(
        driver.rejected == rejected_before,
        f"the test throw was refused: {driver.status.reason}",
        "a valid throw from the start pose must be accepted: check the driver's limits and "
        "start tolerance against the arm's (and that the test throw is safe for this arm)",
    )
    others = driver.result_ids()
    raise CheckFailedError(
        f"no execution result for throw {throw_id} in {_throw_timeout(driver):.0f} s"
        + (f" (results for throws {others})" if others else ""),
        f"publish one gpn_hil_msgs/msg/ExecutionResult on {messages.EXECUTION_KEY} per accepted "
        "throw, carrying the command's throw_id, when it ends",
    )


def _incomplete_throw_cause(result) -> str:
    """Why a valid throw, sent with heartbeats, most likely did not complete."""
    if result.outcome == "collision":
        return (
            "the arm reported a contact or fault mid-throw: clear the workspace, and check that "
            "the test throw is safe for this arm"
        )
    if "watchdog" in result.reason:
        return (
            "the watchdog tripped although heartbeats came at 20 Hz: measure the silence from "
            "the last planner/heartbeat received, against 0.25 s"
        )
    return (
        "the driver stopped the throw for the reason given; a fault mid-throw means "
        "ArmDriver.fault() reported a problem (e.g. the robot's joint states went silent)"
    )


def check_valid_throw(driver: DriverUnderTest) -> str:
    """A valid throw, with heartbeats at 20 Hz, runs to "completed"; the driver is idle after."""
    before = driver.rejected
    throw_id = driver.send_throw()
    result = _await_result(driver, throw_id, before, heartbeats=True)
    require(
        result.outcome == ExecutionOutcome.COMPLETED,
        f"{result.outcome}: {result.reason}",
        _incomplete_throw_cause(result),
    )
    idle = wait_until(lambda: driver.state == DriverState.IDLE, EVENT_TIMEOUT_S)
    require(
        idle,
        f"state {driver.state} after the throw",
        "after a throw ends, publish its result and return to 'idle'",
    )
    return f"completed, released at {result.release_time:.3f} s, back to idle"


def check_watchdog(driver: DriverUnderTest) -> str:
    """A throw with no heartbeat at all is stopped by the watchdog, which the result names."""
    before = driver.rejected
    throw_id = driver.send_throw()
    result = _await_result(driver, throw_id, before, heartbeats=False)
    require(
        result.outcome == ExecutionOutcome.STOPPED and "watchdog" in result.reason,
        f"{result.outcome}: {result.reason}",
        "hold the arm when planner/heartbeat is silent for 0.25 s mid-throw, and report the "
        "throw 'stopped' with a reason naming the watchdog; " + DRIVER_SERVER_HINT,
    )
    return f"stopped ({result.reason})"


def check_home(driver: DriverUnderTest) -> str:
    """robot/right_arm/home brings the stopped arm back to the start pose, and the driver idle;
    its statuses word the home as the contract does (`arm.HomeProgress` reads them)."""
    away = driver.away_from_start()
    before = driver.rejected
    progress = driver.home()
    wait_until(
        lambda: (
            (driver.away_from_start() < AT_START_RAD and progress.completed)
            or bool(progress.failure())
            or driver.rejected > before
        ),
        HOME_TIMEOUT_S,
    )
    require(
        driver.rejected == before,
        f"home refused: {driver.status.reason}",
        "accept a home command while idle (ArmDriver.home drives to the start pose)",
    )
    require(
        progress.completed,
        f"the statuses said {progress.failure() or progress.ended or 'nothing of its end'}"
        + ("" if progress.moving_since is not None else ", and nothing of the move"),
        f"while homing publish state 'executing' with reason {HOMING_REASON!r}, then 'idle' "
        f"with arm.home_ended_reason(report) ('{HOME_ENDED}completed' once at the start pose); "
        + DRIVER_SERVER_HINT,
    )
    require(
        driver.away_from_start() < AT_START_RAD,
        f"the arm is {driver.away_from_start():.3f} rad from the start pose after "
        f"{HOME_TIMEOUT_S:.0f} s",
        "implement ArmDriver.home: a real arm stays where a stopped throw left it, and home "
        "must drive it to the start pose",
    )
    require(
        driver.state == DriverState.IDLE,
        f"state {driver.state} after homing",
        "return to 'idle' when the arm is home",
    )
    return f"back at the start pose from {away:.2f} rad away, idle"


ESTOP_CAUSE = (
    f"on {messages.ESTOP_KEY} true, hold the arm at once (ArmDriver.stop) and go to state "
    "'estop'; " + DRIVER_SERVER_HINT
)


def _engage_estop(driver: DriverUnderTest) -> None:
    driver.estop(True)
    engaged = wait_until(lambda: driver.state == DriverState.ESTOP, EVENT_TIMEOUT_S)
    require(engaged, f"state {driver.state} after the e-stop", ESTOP_CAUSE)


def check_estop_refuses_commands(driver: DriverUnderTest) -> str:
    """While the e-stop is engaged, a throw that would otherwise be valid is refused.

    The arm is idle at the start pose, so the refusal can only be the e-stop's. Clears the e-stop
    at the end, so that the checks after it can run.
    """
    try:
        _engage_estop(driver)
        before = driver.rejected
        throw_id = driver.send_throw()  # no heartbeat: should it run, the watchdog stops it
        wait_until(
            lambda: driver.rejected > before or driver.result_for(throw_id) is not None,
            EVENT_TIMEOUT_S,
        )
        require(
            driver.rejected > before and driver.result_for(throw_id) is None,
            "a command ran while the e-stop was engaged"
            if driver.result_for(throw_id) is not None
            else f"no refusal in the status in {EVENT_TIMEOUT_S:.0f} s",
            "while the e-stop is engaged refuse every command (counted in the status) until it "
            "is cleared",
        )
        reason = driver.status.reason
        require(
            driver.state == DriverState.ESTOP,
            f"state {driver.state} after the refusal",
            "a refused command changes nothing: the e-stop stays engaged until cleared",
        )
        return reason
    finally:
        driver.estop(False)


def check_estop_clears(driver: DriverUnderTest) -> str:
    """An engaged e-stop, cleared, leaves the driver idle."""
    _engage_estop(driver)
    driver.estop(False)
    cleared = wait_until(lambda: driver.state == DriverState.IDLE, EVENT_TIMEOUT_S)
    require(
        cleared,
        f"state {driver.state} after clearing the e-stop",
        f"on {messages.ESTOP_KEY} false, go from 'estop' back to 'idle'",
    )
    return "estop, then idle once cleared"


def check_estop_stops_throw(driver: DriverUnderTest) -> str:
    """An e-stop mid-throw stops it: result "stopped", state estop. Clears the e-stop after."""
    before = driver.rejected
    throw_id = driver.send_throw()

    def executing() -> bool:
        status = driver.status
        return status.state == "executing" and status.throw_id == throw_id

    try:
        # Heartbeats throughout, so that only the e-stop can stop this throw.
        started = wait_until(
            lambda: (
                executing() or driver.result_for(throw_id) is not None or driver.rejected > before
            ),
            EVENT_TIMEOUT_S,
            every=HEARTBEAT_PERIOD_S,
            each_poll=driver.heartbeat,
        )
        require(
            driver.rejected == before,
            f"the test throw was refused: {driver.status.reason}",
            "a valid throw from the start pose must be accepted",
        )
        require(
            driver.result_for(throw_id) is None,
            "the throw ended before the e-stop could be sent",
            "publish the status on every change: 'executing' with the throw id when a throw starts",
        )
        require(
            started,
            f"state {driver.state} {EVENT_TIMEOUT_S:.0f} s after a valid throw",
            "go to 'executing', with the command's throw id in the status, when a throw starts",
        )
        driver.estop(True)
        result = _await_result(driver, throw_id, before, heartbeats=True)
        require(
            result.outcome == ExecutionOutcome.STOPPED,
            f"{result.outcome}: {result.reason}",
            "an e-stop ends the throw: hold at once (ArmDriver.stop may be called from another "
            "thread while execute runs) and report it 'stopped'",
        )
        engaged = wait_until(lambda: driver.state == DriverState.ESTOP, EVENT_TIMEOUT_S)
        require(engaged, f"state {driver.state} after the stopped throw", ESTOP_CAUSE)
        return f"stopped ({result.reason}), state estop"
    finally:
        driver.estop(False)


def check_estop_false_does_not_release(driver: DriverUnderTest) -> str:
    """false on robot/estop, which every user may put on, leaves the e-stop engaged: only
    robot/estop/release (planner and admin users) releases it. Releases it at the end."""
    try:
        _engage_estop(driver)
        before = driver.rejected
        driver.put(messages.ESTOP_KEY, messages.message_type("std_msgs/msg/Bool")(data=False))
        refused = wait_until(lambda: driver.rejected > before, EVENT_TIMEOUT_S)
        require(
            refused and driver.state == DriverState.ESTOP,
            f"state {driver.state}, {driver.rejected - before} refusals after false on "
            f"{messages.ESTOP_KEY}",
            f"refuse false on {messages.ESTOP_KEY} (counted in the status) and stay in 'estop'; "
            f"release only on {messages.ESTOP_RELEASE_KEY}",
        )
        return f"still estop ({driver.status.reason})"
    finally:
        driver.estop(False)


# Wildcards that overlap the throw key and no other key a driver subscribes to, each paired with
# one that overlaps the heartbeat key only: each put is then exactly one refusal to wait for.
# (`robot/**` and `**` also reach the e-stop, home and obstacle subscribers; the router's
# deny-by-default ACL and tests/hil/test_deploy.py cover those.)
WILDCARD_KEYS = (("robot/*/throw", "planner/*"), ("*/right_arm/throw", "*/heartbeat"))


def check_wildcard_throw_ignored(driver: DriverUnderTest) -> str:
    """The valid test throw put on wildcard keys that overlap the throw key, with heartbeats on
    wildcards that overlap the heartbeat key, is refused: nothing moves and no result comes."""
    before, still = driver.rejected, driver.position
    if still is None:
        raise CheckFailedError("no joint state yet", "a driver streams joint states at all times")
    ids = []
    for throw_key, heartbeat_key in WILDCARD_KEYS:
        command = driver.new_command()
        ids.append(command.throw_id)
        driver.put(throw_key, command)
        driver.put(heartbeat_key, messages.header(time.time()))
    expected = 2 * len(WILDCARD_KEYS)
    refused = wait_until(lambda: driver.rejected - before >= expected, EVENT_TIMEOUT_S)
    ran = [i for i in ids if driver.result_for(i) is not None]
    now = driver.position
    moved = float("inf") if now is None else float(np.abs(now - still).max())
    require(
        refused and not ran and moved < STILL_RAD,
        f"{driver.rejected - before} of {expected} refusals, results for {ran}, the arm moved "
        f"{moved:.4f} rad",
        f"accept a command only when the sample's key is exactly {messages.THROW_KEY} "
        "(gpn_hil.interface.bus.declare_exact_subscriber); " + DRIVER_SERVER_HINT,
    )
    return "refused on " + ", ".join(key for pair in WILDCARD_KEYS for key in pair)


# -- the world's obstacles ---------------------------------------------------------------------

WORLD_CAUSE = (
    f"answer a get on {messages.OBSTACLES_KEY} with the map placed now (an empty map before "
    "any), and refuse a map put there that is malformed, out of range or on the robot's base, "
    "keeping the one it holds; "
)
# A box far out on the floor, clear of the robot's base and of the test throw: a driver with a
# world to place it in places it, a real arm's refuses it (its obstacles are physical).
PROBE_BOX = BoxObstacle("conformance probe", (3.0, 3.0, 0.1), (0.05, 0.05, 0.1))


def _held_map(driver: DriverUnderTest) -> ObstacleMap:
    world = driver.world()
    if isinstance(world, str):
        raise CheckFailedError(world, WORLD_CAUSE + DRIVER_SERVER_HINT)
    return world


def _map_payload(*boxes: dict) -> bytes:
    """An obstacle map of `boxes` (BoxObstacle fields), encoded as they are, unchecked."""
    data = {**ObstacleMap().to_dict(), "description": "conformance", "obstacles": list(boxes)}
    return json.dumps(data).encode()


def _box(center: list[float], half: list[float]) -> dict:
    return {"name": "bad", "center": center, "half_extents": half, "yaw": 0.0}


BAD_MAPS = (
    ("malformed JSON", b'{"format": '),
    ("a NaN centre", _map_payload(_box([float("nan"), 2.0, 0.5], [0.1, 0.1, 0.1]))),
    ("a negative size", _map_payload(_box([2.0, 2.0, 0.5], [0.1, -0.1, 0.1]))),
    ("a box on the robot's base", _map_payload(_box([0.0, 0.0, 0.5], [0.2, 0.2, 0.5]))),
)


def _refused_since(driver: DriverUnderTest, count: int) -> bool:
    return driver.rejected > count


def check_world_answers(driver: DriverUnderTest) -> str:
    """A get on world/obstacles has one answer, an obstacle map."""
    world = _held_map(driver)
    return f"holds {len(world.obstacles)} boxes ({world.description or 'no description'})"


def check_refuses_bad_maps(driver: DriverUnderTest) -> str:
    """Each of BAD_MAPS put on world/obstacles is refused with a reason, the driver stays idle
    and the map it holds is unchanged."""
    before_world = _held_map(driver)
    reasons = []
    for name, payload in BAD_MAPS:
        before = driver.rejected
        driver.put_map(payload)
        refused = wait_until(partial(_refused_since, driver, before), EVENT_TIMEOUT_S)
        require(
            refused,
            f"{name}: no refusal in the status in {EVENT_TIMEOUT_S:.0f} s",
            WORLD_CAUSE + "raise the status's refused count and give the reason",
        )
        reasons.append(driver.status.reason)
        require(
            driver.state == DriverState.IDLE,
            f"{name}: state {driver.state} after the refusal",
            "a refused map changes nothing: the driver stays idle",
        )
        after = _held_map(driver)
        require(
            after == before_world,
            f"{name}: the driver now holds {len(after.obstacles)} boxes, "
            f"not the {len(before_world.obstacles)} it held",
            WORLD_CAUSE + "validate the whole map before placing any of it",
        )
    return "; ".join(reasons)


def check_places_or_refuses_a_map(driver: DriverUnderTest) -> str:
    """A valid map (one box far out on the floor) is either placed, so that a get on
    world/obstacles answers it (then the map held before is put back, and answered), or
    refused with a reason and the map held unchanged (a real arm, whose obstacles are
    physical). Both conform; the detail says which."""
    before_world = _held_map(driver)
    probe = ObstacleMap((PROBE_BOX,), "conformance probe")
    before = driver.rejected
    driver.put_map(json.dumps(probe.to_dict()).encode())
    answered = wait_until(
        lambda: driver.rejected > before or driver.world() == probe, EVENT_TIMEOUT_S, every=0.1
    )
    refused = False
    try:
        if not answered:
            raise CheckFailedError(
                f"neither placed (a get answers {driver.world()!r}) nor refused in "
                f"{EVENT_TIMEOUT_S:.0f} s",
                WORLD_CAUSE + "place a valid map, or refuse it with the reason",
            )
        refused = driver.rejected > before
        if refused:
            reason = driver.status.reason
            after = _held_map(driver)
            require(
                after == before_world,
                f"refused ({reason}), yet the driver now holds {len(after.obstacles)} boxes",
                WORLD_CAUSE + "a refused map changes nothing",
            )
            return f"refused: {reason}"
    finally:
        # Back to the map held before, for every subscriber of world/obstacles (a tracker
        # beside a driver that refused the probe took it all the same). A driver that refused
        # the probe refuses this too: its refusal is awaited here, so that a later check does
        # not take it for its own.
        restoring = driver.rejected
        driver.put_map(json.dumps(before_world.to_dict()).encode())
        if refused:
            wait_until(lambda: driver.rejected > restoring, EVENT_TIMEOUT_S)
    require(
        wait_until(lambda: driver.world() == before_world, EVENT_TIMEOUT_S, every=0.1),
        f"placed, but the map held before ({len(before_world.obstacles)} boxes) put back was "
        "not answered",
        WORLD_CAUSE + "a new map replaces the one held",
    )
    return f"placed (one box), then the {len(before_world.obstacles)} boxes held before put back"


CHECKS: tuple[Check, ...] = (
    Check("joint state names", check_joint_state_names),
    Check("joint states finite", check_joint_states_finite),
    Check("joint state rate", check_joint_state_rate),
    Check("status idle", check_status_idle),
    Check("answers a get on the world's obstacles", check_world_answers),
    Check("refuses bad obstacle maps", check_refuses_bad_maps, needs=(driver_idle,)),
    Check(
        "places or refuses a valid obstacle map",
        check_places_or_refuses_a_map,
        needs=(driver_idle,),
    ),
    *(_refusal_check(bad) for bad in BAD_COMMANDS),
    # With the refusals, before any motion: a throw or an e-stop's hold leaves a real arm
    # settling for a while (1.7 mrad of a Baxter's velocity mode after the e-stop checks).
    Check("wildcard-keyed throw ignored", check_wildcard_throw_ignored, needs=READY_AT_START),
    Check(
        "refuses motion beyond the limits between samples",
        check_refuses_implied_motion,
        needs=READY_AT_START,
    ),
    Check("executes a valid throw", check_valid_throw, needs=READY_AT_START),
    Check("watchdog", check_watchdog, needs=READY_AT_START),
    Check("home after the watchdog stop", check_home, needs=(driver_idle,), after="watchdog"),
    Check(
        "e-stop refuses commands while engaged",
        check_estop_refuses_commands,
        needs=READY_AT_START,
    ),
    Check("e-stop clears", check_estop_clears, needs=(driver_idle,)),
    Check(
        "e-stop release only on its key",
        check_estop_false_does_not_release,
        needs=(driver_idle,),
    ),
    Check("e-stop stops a throw", check_estop_stops_throw, needs=READY_AT_START),
    Check("home after the e-stop", check_home, needs=(driver_idle,), after="e-stop stops a throw"),
)


def check_driver(
    session, test_throw: tuple[JointTrajectory, float], model=None
) -> ConformanceReport:
    """Run every conformance check against the driver reachable through `session`.

    Args:
        session: an open zenoh session that reaches the driver.
        test_throw: a (trajectory, release time) safe to execute from the start pose.
        model: the Baxter model (limits for the out-of-limit probes); the default one if None.

    Returns:
        Every check's result; `raise_if_failed()` raises `ConformanceError` unless all passed.
    """
    from gpn_hil.robot.baxter import BaxterModel

    model = model or BaxterModel()
    with DriverUnderTest(session, test_throw, model.limits) as driver:
        return run_checks(CHECKS, driver)
