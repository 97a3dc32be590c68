"""The real-arm backends (issue #9): Baxter over zenoh-bridge-ros1 and ros2_control over
zenoh-bridge-ros2dds, against the pybullet Baxter impersonating each robot on its own wire.

Real processes on loopback zenoh: router, emulated robot, driver daemon (and tracker and planner
for the end-to-end runs). Nothing is mocked but the robot, and the robot is the emulator. The
parts that need no process are test_real_arm_configs.py.

The robot runs in real time, but no assertion here is about time: each waits for an event (a
status, a result, a joint state with some property) under a hang guard a passing run never
reaches, and "nothing more was sent" is judged by what arrived before later messages of the same
sender, which travel the same links in order."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from gpn_hil import shipped
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import free_port, local_stack, running, wait_for, wait_until_matched
from gpn_hil.interface import messages, ros1
from gpn_hil.interface.arm import throw_command
from gpn_hil.interface.bus import open_session, put
from gpn_hil.interface.conformance import check_driver
from gpn_hil.interface.requests import AttemptOutcome, RequestStatus
from gpn_hil.interface.ros1 import baxter_keys
from gpn_hil.motion.retiming import ThrowRetimer
from gpn_hil.robot.baxter import source_urdf_path
from gpn_hil.robot.config import RIGHT_ARM_JOINTS
from robot_emulator.wire_robots import FAULTS_KEY

pytestmark = pytest.mark.stack


def test_driver_daemon_refuses_a_bad_config_file(tmp_path):
    config = tmp_path / "baxter.json"
    config.write_text(json.dumps({"rate_hz": 5000}))
    run = subprocess.run(
        [
            *(sys.executable, "-m", "gpn_hil.drivers.daemon", "--backend", "baxter"),
            *("--config", str(config), "--listen", f"tcp/127.0.0.1:{free_port()}"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 1
    assert "bad driver config" in run.stderr and "rate_hz must be within 100–800 Hz" in run.stderr


# -- conformance, faults and start-up, per backend ------------------------------------------------

BACKENDS = {
    "baxter": ("baxter", None),
    "baxter-velocity-500Hz": ("baxter", {"mode": "VELOCITY", "rate_hz": 500}),
    "ros2_control": ("ros2_control", None),
}


@contextlib.contextmanager
def robot_and_driver(backend: str, config: dict | None, tmp_path, robot_args=(), driver_args=()):
    """Router, emulated robot and driver daemon, `config` in the driver's config file.

    Two settings are made for a busy machine, not for the robot: the driver waits up to 30 s
    for the first joint states (a hang guard), and joint states count as stopped after 1 s of
    silence (and as stale when stamped 1 s behind) rather than 0.1 s: the emulated robot is a
    Python process stepping physics in real time, and on two loaded cores it misses its 100 Hz
    now and then (a throw "stopped: the robot's joint states stopped: none for 0.11 s" was
    seen). Faults injected on purpose are still seen, a second later.
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    path = tmp_path / f"{backend}.json"
    busy = {"startup_timeout_s": 30.0, "state_timeout_s": 1.0}
    path.write_text(json.dumps({**busy, **(config or {})}))
    driver_args = ["--backend", backend, *connect, "-v", "--config", str(path), *driver_args]
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("robot_emulator.wire_robots", "--robot", backend, *robot_args, *connect),
        running("gpn_hil.drivers.daemon", *driver_args) as driver,
        open_session(connect=[endpoint]) as session,
    ):
        yield session, driver, endpoint


def _refusing_config(tmp_path) -> list[str]:
    """--config for a driver that is to refuse its robot: it waits its startup timeout for
    usable joint states, then names what is wrong with the last ones. Silence counted from
    0.1 s would let a busy machine's late state read "stopped" instead; 10 s for the first
    states is the hang guard (a refusing driver waits all of it)."""
    path = tmp_path / "refusing.json"
    path.write_text(json.dumps({"startup_timeout_s": 10.0, "state_timeout_s": 30.0}))
    return ["--config", str(path)]


def _test_throw(model):
    with np.load(shipped.REPERTOIRE) as data:
        throw = ThrowRetimer(model).retime(data["policies"][5])
    return throw.trajectory, throw.release_time


@pytest.mark.parametrize("name", list(BACKENDS))
def test_backend_conforms(name, model, tmp_path):
    backend, config = BACKENDS[name]
    # The checker's heartbeats come from this (busy) test process: a CI run on two loaded cores
    # saw them 0.26 s apart and the 0.25 s watchdog stop the valid throw. With 1 s their pace
    # stays out of the check, and the watchdog check still sees a throw with none stopped
    # (1 s into its 2.3 s).
    with robot_and_driver(backend, config, tmp_path, driver_args=["--watchdog", "1"]) as (
        session,
        driver,
        _,
    ):
        report = check_driver(session, _test_throw(model), model)
    assert report.all_passed, f"\n{report}\ndriver's log, last lines:\n" + "\n".join(
        driver.log[-40:]
    )
    assert report.result("status idle").detail == f"idle ({backend})"
    # A real arm's obstacles are physical: a map put on world/obstacles at run time is refused.
    refused = report.result("places or refuses a valid obstacle map").detail
    assert refused.startswith("refused") and "drives a real arm" in refused, refused
    assert sum("refused" in line for line in driver.log) >= 10


class _Status:
    """The driver's statuses and execution results, and the commands on `command_key` (the
    driver's to the robot), as they arrive.

    One subscriber takes them all: zenoh-python runs each subscriber's callback on a thread of
    its own, so only one subscriber sees messages on different keys in their order of arrival.
    The driver's messages arrive in the order it sent them (one link to the router, one from
    it), so `commands_at_result[i]`, the commands counted when result i arrived, are all it
    sent before that result.
    """

    def __init__(self, session, command_key: str | None = None) -> None:
        self.latest = None
        self.statuses = 0
        self.results = []
        self.commands = 0
        self.commands_at_result: list[int] = []
        self._command_key = command_key
        self._subscriber = session.declare_subscriber("**", self._on_sample)

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        if key == messages.DRIVER_STATUS_KEY:
            payload, kind = sample.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus"
            self.latest = messages.decode(payload, kind)
            self.statuses += 1
        elif key == messages.EXECUTION_KEY:
            self.commands_at_result.append(self.commands)
            payload, kind = sample.payload.to_bytes(), "gpn_hil_msgs/msg/ExecutionResult"
            self.results.append(messages.decode(payload, kind))
        elif key == self._command_key:
            self.commands += 1

    def close(self) -> None:
        self._subscriber.undeclare()


def _inject(session, fault: str) -> None:
    # Blocking, as every command goes: a dropped injection reads as a driver that ignored it.
    put(
        session,
        FAULTS_KEY,
        json.dumps({"joint_states": fault}).encode(),
        congestion_control=zenoh.CongestionControl.BLOCK,
    )


def _heartbeat_until(heartbeat, condition, timeout: float) -> bool:
    """Keep the planner's heartbeat going (every 20 ms) until `condition()`; whether it held."""

    def beat_then_check() -> object:
        heartbeat.put(messages.encode(messages.header(time.time())))
        return condition()

    return wait_for(beat_then_check, timeout, every=0.02)


@pytest.mark.parametrize("backend", ["baxter", "ros2_control"])
def test_bad_joint_states_fault_the_driver_and_nothing_is_sent(backend, model, tmp_path):
    trajectory, release = _test_throw(model)
    command_key = (
        baxter_keys("right")["command"]
        if backend == "baxter"
        else "joint_trajectory_controller/joint_trajectory"
    )
    # The heartbeats below come from this (busy) test process; a watchdog of 30 s keeps their
    # pace out of a test about joint-state faults.
    with robot_and_driver(backend, None, tmp_path, driver_args=["--watchdog", "30"]) as (
        session,
        driver,
        _,
    ):
        status = _Status(session, command_key)
        heartbeat = session.declare_publisher(messages.HEARTBEAT_KEY)
        try:
            assert wait_for(lambda: status.latest is not None and status.latest.state == "idle")
            assert wait_until_matched(session, FAULTS_KEY, 30)
            for fault, reason in (
                ("silent", "joint states stopped"),
                ("nan", "NaN"),
                ("renamed", "unexpected joint names"),
                ("stale", "stale: stamped "),
                ("future", "future-stamped: "),
            ):
                _inject(session, fault)
                # By its reason: a busy machine may add a passing fault of its own.
                assert wait_for(
                    lambda r=reason: status.latest.state == "fault" and r in status.latest.reason,
                    30,
                ), (fault, status.latest)
                before = status.latest.rejected
                put(
                    session,
                    messages.THROW_KEY,
                    messages.encode(throw_command(1, trajectory, release)),
                )
                assert wait_for(lambda b=before: status.latest.rejected > b, 30), (
                    f"{fault}: {status.latest}\n" + "\n".join(driver.log[-30:])
                )
                assert "fault" in status.latest.reason
                _inject(session, "normal")
                assert wait_for(lambda: status.latest.state == "idle", 30), fault
            # No command ever went to the robot: one would have arrived before the statuses
            # that followed it.
            assert status.commands == 0
            # Mid-throw: once the throw's first commands arrive, the states stop; the throw ends
            # with the reason and nothing more is sent.
            put(session, messages.THROW_KEY, messages.encode(throw_command(2, trajectory, release)))
            assert _heartbeat_until(heartbeat, lambda: status.commands, 30), "it never started"
            _inject(session, "silent")
            assert _heartbeat_until(heartbeat, lambda: status.results, 60)
            assert status.results[-1].outcome == "stopped"
            assert "robot fault" in status.results[-1].reason
            # The commands that arrived before the result are all there ever were: a later one
            # would arrive before the driver's later statuses (a second of them, here).
            at_result = status.commands_at_result[-1]
            assert at_result > 0, "the throw was started"
            later = status.statuses
            assert wait_for(lambda: status.statuses >= later + 10, 30)
            assert status.commands == at_result, (status.commands, at_result)
            _inject(session, "normal")
            assert wait_for(lambda: status.latest.state == "idle", 30)
        finally:
            heartbeat.undeclare()
            status.close()


def test_driver_refuses_a_robot_whose_limits_or_names_disagree(tmp_path):
    urdf = source_urdf_path().read_text()
    at = urdf.index('name="right_s1"')
    changed = urdf[:at] + urdf[at:].replace('lower="-2.147"', 'lower="-1.9"', 1)
    assert changed != urdf
    description = tmp_path / "other.urdf"
    description.write_text(changed)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    for robot_args, expected in (
        (["--description", str(description)], "right_s1: lower limit -1.9000 on the robot"),
        (["--joint-names", *(f"joint{i}" for i in range(1, 8))], "unexpected joint names"),
    ):
        with (
            running("gpn_hil.interface.router", "--listen", endpoint),
            running("robot_emulator.wire_robots", "--robot", "ros2_control", *robot_args, *connect),
        ):
            run = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "gpn_hil.drivers.daemon",
                    "--backend",
                    "ros2_control",
                    *connect,
                    *_refusing_config(tmp_path),
                ],
                capture_output=True,
                text=True,
                timeout=60,
            )
        assert run.returncode == 1, run.stdout + run.stderr
        assert "cannot start the ros2_control driver" in run.stderr
        assert expected in run.stderr, run.stderr


@contextlib.contextmanager
def _wire_baxter():
    """A router and the emulated Baxter on it: yields an open session on the router and the
    router's endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("robot_emulator.wire_robots", "--robot", "baxter", "--connect", endpoint),
        open_session(connect=[endpoint]) as session,
    ):
        yield session, endpoint


def _arm_state_recorder(states: list[tuple[np.ndarray, np.ndarray]]):
    """A /robot/joint_states callback that appends the right arm's (positions, velocities),
    each (7,) in `RIGHT_ARM_JOINTS` order, to `states`."""

    def on_state(sample) -> None:
        msg = ros1.decode(sample.payload.to_bytes(), ros1.JOINT_STATE)
        index = [list(msg.name).index(n) for n in RIGHT_ARM_JOINTS]
        states.append((np.asarray(msg.position)[index], np.asarray(msg.velocity)[index]))

    return on_state


def test_emulated_baxter_moves_at_its_speed_ratio_and_the_driver_sets_it(tmp_path, model):
    """Baxter moves in POSITION mode at no more than its speed ratio times each joint's maximum
    speed, 0.3 until a client sets it (baxter_interface's `Limb.set_joint_position_speed`).

    The emulation obeys it: a POSITION command 0.4 rad away on s0, repeated as a driver does, is
    followed at 0.3 of s0's limit; after a ratio of 1.0 the move back is faster than that.
    The Baxter driver sets its configured ratio when it connects (1.0 shipped): without it a throw
    streamed in POSITION mode would run at a third of its speed. By the joint states' reported
    velocities, not by how long anything took.
    """
    keys = baxter_keys("right")
    top = 0.3 * model.limits.velocity[0]
    states: list[tuple[np.ndarray, np.ndarray]] = []
    ratios: list[float] = []
    with _wire_baxter() as (session, endpoint):
        names = list(RIGHT_ARM_JOINTS)
        on_state = _arm_state_recorder(states)
        subscribers = [
            session.declare_subscriber(keys["states"], on_state),
            session.declare_subscriber(
                keys["speed_ratio"],
                lambda sample: ratios.append(
                    ros1.decode(sample.payload.to_bytes(), ros1.FLOAT64).data
                ),
            ),
        ]
        command = session.declare_publisher(keys["command"])
        ratio = session.declare_publisher(keys["speed_ratio"])
        assert wait_for(lambda: len(states) > 5, 60)
        assert wait_until_matched(command, timeout=30) and wait_until_matched(ratio, timeout=30)

        def cruise_speed_moving_to(goal: np.ndarray) -> float:
            """Command `goal` in POSITION mode every 10 ms until s0 is within 0.05 rad of it;
            the median s0 speed the joint states reported over the middle half of the way,
            rad/s (a step's first moments overshoot the ramp)."""
            message = ros1.encode(
                ros1.message_type(ros1.JOINT_COMMAND)(
                    mode=ros1.POSITION_MODE, command=goal, names=names
                )
            )
            first = len(states)

            def arrived() -> bool:
                command.put(message)
                return abs(states[-1][0][0] - goal[0]) < 0.05

            assert wait_for(arrived, 60, every=0.01), "the arm did not follow"
            start_at = states[first][0][0]
            middle = [
                abs(velocity[0])
                for position, velocity in states[first:]
                if 0.25 < (position[0] - start_at) / (goal[0] - start_at) < 0.75
            ]
            return float(np.median(middle))

        start = states[-1][0].copy()
        away = start.copy()
        away[0] += 0.4
        slow = cruise_speed_moving_to(away)
        ratio.put(ros1.encode(ros1.message_type(ros1.FLOAT64)(data=1.0)))
        assert wait_for(lambda: ratios == [1.0], 30)
        fast = cruise_speed_moving_to(start)
        assert 0.7 * top < slow < 1.1 * top, (slow, top)
        assert fast > 1.5 * top, (fast, top)
        # A driver connecting sets the ratio of its config.
        config = tmp_path / "baxter.json"
        busy = {"startup_timeout_s": 30.0, "state_timeout_s": 1.0}
        config.write_text(json.dumps({**busy, "position_speed_ratio": 0.6}))
        daemon = ("--backend", "baxter", "--connect", endpoint, "--config", str(config))
        with running("gpn_hil.drivers.daemon", *daemon):
            assert wait_for(lambda: len(ratios) >= 2, 60), ratios
        assert ratios[1:] and all(value == 0.6 for value in ratios[1:]), ratios
        for subscriber in subscribers:
            subscriber.undeclare()


def test_emulated_baxter_holds_when_commands_stop():
    """The emulation obeys Baxter's command timeout: no command for 0.2 s, the arm holds.

    The commands are VELOCITY commands (s0 at 0.8 rad/s), which the emulation integrates: an arm
    that did not hold would go on turning after the last one. The test goes by what the joint
    states show, not by how long anything took: it commands until s0 has moved 0.1 rad, goes
    silent, waits for the arm to stand still (10 states in a row with no joint faster than
    0.01 rad/s) and then checks it stays put over the next 50 states.
    """
    keys = baxter_keys("right")
    states: list[tuple[np.ndarray, np.ndarray]] = []  # (positions, velocities) of the arm
    with _wire_baxter() as (session, _):
        names = list(RIGHT_ARM_JOINTS)
        on_state = _arm_state_recorder(states)
        subscriber = session.declare_subscriber(keys["states"], on_state)
        command = session.declare_publisher(keys["command"])
        assert wait_for(lambda: len(states) > 5, 60)
        assert wait_until_matched(command, timeout=30)
        start = states[-1][0].copy()
        velocity = np.zeros(7)
        velocity[0] = 0.8
        turn = ros1.encode(
            ros1.message_type(ros1.JOINT_COMMAND)(
                mode=ros1.VELOCITY_MODE, command=velocity, names=names
            )
        )

        def command_then_moved() -> bool:
            command.put(turn)  # every 10 ms, as a driver would; a late one only pauses the arm
            return states[-1][0][0] - start[0] > 0.1

        assert wait_for(command_then_moved, 30, every=0.01), "the arm did not follow"
        # Silence from here on.
        silent_from = len(states)

        def standing_still() -> bool:
            latest = states[silent_from:][-10:]
            return len(latest) == 10 and all(np.abs(qd).max() < 0.01 for _, qd in latest)

        assert wait_for(standing_still, 30), states[-1]
        held_at = len(states)
        held = states[held_at - 1][0].copy()
        assert wait_for(lambda: len(states) >= held_at + 50, 30)
        after = np.array([q for q, _ in states[held_at : held_at + 50]])
        subscriber.undeclare()
        command.undeclare()
    assert held[0] - start[0] > 0.1  # it followed the commands
    assert np.abs(after - held).max() < 0.01  # and then held still


@pytest.mark.parametrize("refine", [False, True], ids=["sampled", "refined"])
@pytest.mark.parametrize("backend", ["baxter", "ros2_control"])
def test_planner_driver_robot_tracker_landing(backend, refine):
    """planner → driver → emulated robot on its wire → tracker → landing, retry until hit;
    with the planner's candidates as sampled and refined.

    The flow model, not the planner's default GPN: the GPN's throws are 1.6-2x as sensitive to
    a joint-speed error at release (benchmarks/landing_sensitivity.py), which the POSITION
    wire makes on a loaded host, and one CI run saw all 5 of its sampled throws here land
    28-40 cm off. This test is about the wire's plumbing; the GPN through it is Experiment
    1r's measurement (docs/real_arms.md). Flow's throws through the POSITION wire missed too:
    all 5 sampled ones by 21-36 cm on a clean-clone CI run of stop 40 that had passed the same
    code an hour before, and a refined run here once. So through Baxter's POSITION wire it is
    asserted that every throw ran and was seen landing near the target; ros2_control retries
    until a hit."""
    with (
        local_stack(backend=backend, refine=refine, model=str(shipped.FLOW)) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        operator = Operator(session)  # local_stack and Operator wait for the subscriptions
        try:
            result, attempts = operator.throw((1.2, -1.0), 0.15, 5, seed=0)
        finally:
            operator.close()
    seen = [(a.outcome, a.reason, a.error_m) for a in attempts]
    # Every attempt ran and the tracker's landing, attributed to its throw, came back, near the
    # target (the throw that was planned).
    landed = (AttemptOutcome.HIT, AttemptOutcome.MISS)
    assert attempts and all(a.outcome in landed and a.observed is not None for a in attempts), seen
    assert all(a.error_m < 0.5 for a in attempts), seen
    if backend == "baxter":
        return  # the wire's velocity error on a loaded host moves these 20-40 cm (docstring)
    assert result.status == RequestStatus.HIT, seen
    final = attempts[-1]
    assert final.outcome == AttemptOutcome.HIT and final.error_m <= 0.15


def test_home_cli_brings_a_stopped_arm_back(model, tmp_path):
    trajectory, release = _test_throw(model)

    def off_start() -> float:
        return float(np.abs(states[-1] - model.start_pose).max()) if states else 0.0

    # A 1 s watchdog: this busy test process's heartbeats may pause for a while, and the throw
    # (2.3 s) is still under way when it fires after they stop.
    with robot_and_driver("baxter", None, tmp_path, driver_args=["--watchdog", "1.0"]) as (
        session,
        driver,
        endpoint,
    ):
        status = _Status(session)
        states: list[np.ndarray] = []
        joint_states = session.declare_subscriber(
            messages.JOINT_STATES_KEY,
            lambda s: states.append(
                messages.decode(s.payload.to_bytes(), "sensor_msgs/msg/JointState").position
            ),
        )
        heartbeat = session.declare_publisher(messages.HEARTBEAT_KEY)
        try:
            assert wait_for(lambda: status.latest is not None and status.latest.state == "idle")
            # Heartbeats until the arm is seen away from the start pose, then none: the
            # watchdog stops the throw there.
            put(session, messages.THROW_KEY, messages.encode(throw_command(3, trajectory, release)))
            moved = _heartbeat_until(heartbeat, lambda: off_start() > 0.02, 30)
            assert moved, f"it never moved: {status.latest}\n" + "\n".join(driver.log[-30:])
            assert wait_for(lambda: bool(status.results), 30)
            assert "watchdog" in status.results[-1].reason
            assert off_start() > 0.02  # it holds where it stopped
            run = subprocess.run(
                [sys.executable, "-m", "gpn_hil.cli", "home", "--connect", endpoint],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert run.returncode == 0, run.stdout + run.stderr
            assert "the arm is at the start pose" in run.stdout
            # The command saw it there; our own subscriber sees it too, sooner or later.
            assert wait_for(lambda: off_start() < 0.02, 30), off_start()
        finally:
            heartbeat.undeclare()
            joint_states.undeclare()
            status.close()


def test_the_planner_homes_an_arm_an_estop_left_away_from_the_start(model):
    """A real arm stops where the e-stop finds it; the next throw must not be refused for it
    (issue #16): the planner homes the arm, sends the throw again and says so."""
    from gpn_hil.hil.arm_commands import ArmCommands

    with (
        local_stack(backend="baxter", refine=False) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        operator, arm = Operator(session), ArmCommands(session)
        states: list[np.ndarray] = []
        joint_states = session.declare_subscriber(
            messages.JOINT_STATES_KEY,
            lambda s: states.append(
                messages.decode(s.payload.to_bytes(), "sensor_msgs/msg/JointState").position
            ),
        )

        def off_start() -> float:
            return float(np.abs(states[-1] - model.start_pose).max()) if states else 0.0

        try:
            # The e-stop goes in once the arm is seen well away from the start pose.
            first: list = []
            thrower = threading.Thread(
                target=lambda: first.append(operator.throw((1.2, -1.0), 0.15, 1, seed=0))
            )
            thrower.start()
            assert wait_for(lambda: off_start() > 0.1, 60), off_start()
            assert arm.estop().confirmed
            thrower.join(120)
            assert first and [a.outcome for a in first[0][1]] == [AttemptOutcome.STOPPED], first
            assert arm.release().confirmed
            assert wait_for(lambda: off_start() > 0.05, 5)  # it holds where it stopped
            result, attempts = operator.throw((1.2, -1.0), 0.15, 5, seed=0)
        finally:
            joint_states.undeclare()
            arm.close()
            operator.close()
    reasons = [(a.outcome, a.reason) for a in attempts]
    assert result.status == RequestStatus.HIT, reasons
    assert "homed the arm first" in attempts[0].reason, reasons
    assert "present position" in attempts[0].reason, reasons
    assert attempts[0].outcome != AttemptOutcome.REFUSED, reasons


def test_baxter_driver_refuses_a_robot_with_other_joint_names(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("robot_emulator.wire_robots", "--robot", "baxter", *connect),
        open_session(connect=[endpoint]) as session,
    ):
        names: list[list[str]] = []
        states = session.declare_subscriber(
            baxter_keys("right")["states"],
            lambda s: names.append(list(ros1.decode(s.payload.to_bytes(), ros1.JOINT_STATE).name)),
        )
        assert wait_until_matched(session, FAULTS_KEY, 30)
        _inject(session, "renamed")
        # The fault has reached the robot once its joint states carry the wrong name.
        assert wait_for(lambda: names and "right_shoulder0" in names[-1], 30), names[-1:]
        states.undeclare()
        run = subprocess.run(
            [
                *(sys.executable, "-m", "gpn_hil.drivers.daemon", "--backend", "baxter"),
                *connect,
                *_refusing_config(tmp_path),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert run.returncode == 1, run.stdout + run.stderr
    assert "cannot start the baxter driver" in run.stderr
    assert "missing ['right_s0']" in run.stderr and "unknown ['right_shoulder0']" in run.stderr
