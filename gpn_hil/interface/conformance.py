"""The driver conformance suite: does a running arm-driver process honour the contract?

Like Gymnasium's `check_env`, it exercises a driver from the outside, only over zenoh, so it runs
against any backend (the emulator, a Baxter bridge, a ros2_control arm) in a process of its own:

    with open_session(connect=[endpoint]) as session:
        for check in check_driver(session, test_throw):
            print(check)                         # "ok   joint states: 7 right-arm joints at 100 Hz"

`test_throw` is a (JointTrajectory, release_time) the arm can safely execute from its start
pose. Checks, in order: joint states (names, rate ≥ 100 Hz, finite); status idle; every kind of
bad command refused with its reason while nothing moves (malformed bytes, wrong joint names, NaN,
wrong length, non-monotonic time, out-of-limit position and velocity, start jump, stale stamp,
release outside the trajectory); a valid throw executed to "completed" and back to idle; the
watchdog stopping a throw whose planner falls silent; e-stop stopping a throw at once, refusing
commands while engaged, and clearing; after each stop, robot/right_arm/home bringing the arm back
to the start pose. Each failed check raises `ConformanceError` naming it.
"""

from __future__ import annotations

import time

import numpy as np

from gpn_hil.interface import messages
from gpn_hil.interface.arm import throw_command
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.config import RIGHT_ARM_JOINTS


class ConformanceError(AssertionError):
    """A driver that does not honour the contract; the message names the check."""


class _Probe:
    """What the driver says, collected from the bus."""

    def __init__(self, session) -> None:
        self.states: list[tuple[float, object]] = []
        self.status: list[object] = []
        self.results: list[object] = []
        self._subscribers = [
            session.declare_subscriber(messages.JOINT_STATES_KEY, self._on_state),
            session.declare_subscriber(messages.DRIVER_STATUS_KEY, self._on_status),
            session.declare_subscriber(messages.EXECUTION_KEY, self._on_result),
        ]

    def _on_state(self, sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), "sensor_msgs/msg/JointState")
        self.states.append((time.monotonic(), msg))

    def _on_status(self, sample) -> None:
        self.status.append(
            messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus")
        )

    def _on_result(self, sample) -> None:
        self.results.append(
            messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/ExecutionResult")
        )

    def latest(self):
        return self.status[-1] if self.status else None

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def _wait(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return bool(condition())


def _require(condition: bool, check: str, detail: str) -> None:
    if not condition:
        raise ConformanceError(f"{check}: {detail}")


def check_driver(session, test_throw: tuple[JointTrajectory, float], model=None) -> list[str]:
    """Run every check against the driver reachable through `session`; the passed checks.

    Args:
        session: an open zenoh session that reaches the driver.
        test_throw: a (trajectory, release time) safe to execute from the start pose.
        model: the Baxter model (limits for the out-of-limit probes); the default one if None.

    Raises:
        ConformanceError: the first check that fails.
    """
    from gpn_hil.robot.baxter import BaxterModel

    model = model or BaxterModel()
    probe = _Probe(session)
    passed: list[str] = []
    heartbeat = session.declare_publisher(messages.HEARTBEAT_KEY)
    throws = session.declare_publisher(messages.THROW_KEY)
    throw_id = int(time.time()) % 100_000 * 100
    try:
        # -- joint states and status ---------------------------------------------------------------
        probe.states.clear()
        time.sleep(1.0)
        count = len(probe.states)
        _require(count >= 95, "joint states", f"{count} messages in 1 s (need ≥ 100 Hz)")
        names = tuple(probe.states[-1][1].name)
        _require(names == RIGHT_ARM_JOINTS, "joint states", f"names {names}")
        positions = np.array([m.position for _, m in probe.states])
        _require(np.isfinite(positions).all(), "joint states", "NaN or infinite positions")
        passed.append(f"joint states: 7 right-arm joints at {count:.0f} Hz")
        _require(_wait(lambda: probe.latest() is not None, 2.0), "status", "no status in 2 s")
        _require(probe.latest().state == "idle", "status", f"state {probe.latest().state}")
        passed.append(f"status: idle ({probe.latest().backend})")

        # -- refusals ------------------------------------------------------------------------------
        trajectory, release = test_throw
        still = positions[-1].copy()

        def command(change=None):
            nonlocal throw_id
            throw_id += 1
            msg = throw_command(throw_id, trajectory, release)
            if change is not None:
                change(msg)
            return msg

        def bad_position(msg) -> None:
            msg.trajectory.points[5].positions[1] = model.limits.upper[1] + 0.2

        def bad_velocity(msg) -> None:
            msg.trajectory.points[5].velocities[0] = model.limits.velocity[0] * 1.5

        def nan(msg) -> None:
            msg.trajectory.points[3].positions[2] = float("nan")

        def short(msg) -> None:
            msg.trajectory.points[2].positions = msg.trajectory.points[2].positions[:6]

        def backwards(msg) -> None:
            points = msg.trajectory.points
            points[4].time_from_start, points[5].time_from_start = (
                points[5].time_from_start,
                points[4].time_from_start,
            )

        def names_wrong(msg) -> None:
            msg.trajectory.joint_names = ["left_" + n[6:] for n in msg.trajectory.joint_names]

        def jump(msg) -> None:
            for point in msg.trajectory.points[:1]:
                point.positions[0] += 0.3

        def stale(msg) -> None:
            msg.header = messages.header(time.time() - 30.0, "base")

        def late_release(msg) -> None:
            msg.release_time = 99.0

        cases = {
            "malformed bytes": None,
            "wrong joint names": names_wrong,
            "NaN position": nan,
            "wrong length": short,
            "non-monotonic time": backwards,
            "position out of limits": bad_position,
            "velocity out of limits": bad_velocity,
            "start jump": jump,
            "stale command": stale,
            "release outside the trajectory": late_release,
        }
        for name, change in cases.items():
            before = probe.latest().rejected
            if change is None:
                throws.put(b"\x00\x01 definitely not CDR")
            else:
                throws.put(messages.encode(command(change)))
            refused = _wait(lambda b=before: probe.latest().rejected > b, 2.0)
            _require(refused, f"refuses {name}", "no refusal reported in the status")
            _require(
                probe.latest().state == "idle", f"refuses {name}", f"state {probe.latest().state}"
            )
            moved = np.abs(probe.states[-1][1].position - still).max()
            _require(moved < 1e-3, f"refuses {name}", f"the arm moved {moved:.4f} rad")
            passed.append(f"refuses {name}: {probe.latest().reason}")

        start_pose = trajectory.positions[0]

        def home(when: str) -> str:
            """A stopped real arm stays where it stopped: robot/right_arm/home brings it back."""
            check = f"home {when}"
            _require(_wait(lambda: probe.latest().state == "idle", 3.0), check, "not idle")
            session.put(
                messages.HOME_KEY, messages.encode(messages.message_type("std_msgs/msg/Empty")())
            )

            def at_start() -> bool:
                away = np.abs(np.asarray(probe.states[-1][1].position) - start_pose).max()
                return away < 0.02 and probe.latest().state == "idle"

            _require(_wait(at_start, 20.0), check, "the arm is not back at the start pose")
            return f"{check}: back at the start pose, idle"

        # -- a valid throw -------------------------------------------------------------------------
        probe.results.clear()
        msg = command()
        throws.put(messages.encode(msg))
        deadline = time.monotonic() + trajectory.duration + 10.0
        while time.monotonic() < deadline and not probe.results:
            heartbeat.put(messages.encode(messages.header(time.time())))
            time.sleep(0.05)
        _require(bool(probe.results), "executes a valid throw", "no execution result")
        result = probe.results[-1]
        _require(
            result.throw_id == msg.throw_id,
            "executes a valid throw",
            f"result for {result.throw_id}",
        )
        _require(
            result.outcome == "completed",
            "executes a valid throw",
            f"{result.outcome} {result.reason}",
        )
        _require(
            _wait(lambda: probe.latest().state == "idle", 3.0), "back to idle", probe.latest().state
        )
        passed.append(f"executes a valid throw: completed, released at {result.release_time:.3f} s")

        # -- watchdog ------------------------------------------------------------------------------
        probe.results.clear()
        throws.put(messages.encode(command()))  # and no heartbeat at all
        _require(
            _wait(lambda: bool(probe.results), trajectory.duration + 10.0), "watchdog", "no result"
        )
        result = probe.results[-1]
        _require(
            result.outcome == "stopped" and "watchdog" in result.reason,
            "watchdog",
            f"{result.outcome} {result.reason}",
        )
        passed.append(f"watchdog: {result.reason}")
        passed.append(home("after the watchdog stop"))

        # -- e-stop --------------------------------------------------------------------------------
        _require(_wait(lambda: probe.latest().state == "idle", 3.0), "e-stop", "not idle before")
        probe.results.clear()
        estop = messages.message_type("std_msgs/msg/Bool")
        throws.put(messages.encode(command()))
        started = time.monotonic()
        while time.monotonic() - started < 0.3:
            heartbeat.put(messages.encode(messages.header(time.time())))
            time.sleep(0.05)
        session.put(messages.ESTOP_KEY, messages.encode(estop(data=True)))
        _require(_wait(lambda: bool(probe.results), 5.0), "e-stop", "no execution result")
        _require(probe.results[-1].outcome == "stopped", "e-stop", probe.results[-1].outcome)
        _require(
            _wait(lambda: probe.latest().state == "estop", 2.0), "e-stop", probe.latest().state
        )
        before = probe.latest().rejected
        throws.put(messages.encode(command()))
        _require(
            _wait(lambda: probe.latest().rejected > before, 2.0),
            "e-stop",
            "a command ran while engaged",
        )
        session.put(messages.ESTOP_KEY, messages.encode(estop(data=False)))
        _require(_wait(lambda: probe.latest().state == "idle", 2.0), "e-stop", "not cleared")
        passed.append("e-stop: stops the throw, refuses commands while engaged, clears")
        passed.append(home("after the e-stop"))
    finally:
        probe.close()
    return passed
