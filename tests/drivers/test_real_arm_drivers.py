"""The real-arm backends (issue #9): Baxter over zenoh-bridge-ros1 and ros2_control over
zenoh-bridge-ros2dds, against the pybullet Baxter impersonating each robot on its own wire.

Real processes on loopback zenoh: router, emulated robot, driver daemon (and tracker and planner
for the end-to-end runs). Nothing is mocked but the robot, and the robot is the emulator."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.drivers.baxter import BaxterConfig
from gpn_hil.drivers.configs import ConfigError, config_from_dict
from gpn_hil.drivers.description import limit_disagreements
from gpn_hil.drivers.joint_feed import JointFeed
from gpn_hil.drivers.ros2_control import Ros2ControlConfig
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import free_port, local_stack, running, wait_for
from gpn_hil.interface import messages, ros1
from gpn_hil.interface.arm import throw_command
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.conformance import check_driver
from gpn_hil.interface.messages import MessageError
from gpn_hil.interface.requests import AttemptOutcome, RequestStatus
from gpn_hil.interface.ros1 import baxter_keys
from gpn_hil.motion.retiming import ThrowRetimer
from gpn_hil.robot.baxter import source_urdf_path
from gpn_hil.robot.config import RIGHT_ARM_JOINTS
from robot_emulator.wire_robots import FAULTS_KEY

pytestmark = pytest.mark.stack

# -- the wire formats -----------------------------------------------------------------------------


def test_ros1_messages_match_the_robot_packages():
    # The md5 sums ROS 1 (and zenoh-bridge-ros1) check: those of baxter_common and common_msgs.
    assert ros1.md5sum(ros1.JOINT_COMMAND) == "19bfec8434dd568ab3c633d187c36f2e"
    assert ros1.md5sum(ros1.END_EFFECTOR_COMMAND) == "c003234e90416f2ca02ac7837c42cbb7"
    assert ros1.md5sum(ros1.JOINT_STATE) == "3066dcd76a6cfaef579bd0f34173e9fd"
    key = ros1.ros1_key("/robot/limb/right/joint_command", ros1.JOINT_COMMAND)
    datatype, md5, topic = key.split("/", 2)
    assert bytes.fromhex(datatype).decode() == "baxter_core_msgs/JointCommand"
    assert md5 == "19bfec8434dd568ab3c633d187c36f2e"
    assert topic == "robot/limb/right/joint_command"
    command = ros1.message_type(ros1.JOINT_COMMAND)(
        mode=ros1.POSITION_MODE, command=np.arange(7.0), names=list(RIGHT_ARM_JOINTS)
    )
    payload = ros1.encode(command)
    # ROS 1 layout: int32 mode, then uint32 length + 7 float64, then the names.
    assert payload[:4] == (1).to_bytes(4, "little") and payload[4:8] == (7).to_bytes(4, "little")
    back = ros1.decode(payload, ros1.JOINT_COMMAND)
    assert back.mode == 1 and back.command.tolist() == list(range(7))
    assert list(back.names) == list(RIGHT_ARM_JOINTS)
    with pytest.raises(MessageError):
        ros1.decode(payload[:10], ros1.JOINT_COMMAND)


def test_ros2_keys_follow_the_bridge():
    config = Ros2ControlConfig(namespace="/lab1")
    assert config.key("/joint_states") == "lab1/joint_states"
    assert Ros2ControlConfig().key("/joint_trajectory_controller/joint_trajectory") == (
        "joint_trajectory_controller/joint_trajectory"
    )


# -- configs --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"rate_hz": 50}, "rate_hz must be within 100–800 Hz"),
        ({"mode": "TORQUE"}, "mode must be one of"),
        ({"limb": "left"}, "limb must be 'right'"),
        ({"rate": 100}, "unknown setting(s) ['rate']"),
    ],
)
def test_bad_baxter_configs_are_refused(data, message):
    with pytest.raises(ConfigError) as error:
        config_from_dict(BaxterConfig, data, "baxter.json")
    assert message in str(error.value) and "baxter.json" in str(error.value)


def test_bad_ros2_config_is_refused():
    with pytest.raises(ConfigError, match="joint_names needs 7 distinct names"):
        config_from_dict(Ros2ControlConfig, {"joint_names": ["a"] * 7})
    with pytest.raises(ConfigError, match="upper needs 7 finite numbers"):
        config_from_dict(Ros2ControlConfig, {"upper": [1.0] * 6})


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


# -- the joint-state watch and the description check ----------------------------------------------


def test_joint_feed_faults_and_recovers():
    arm = tuple(RIGHT_ARM_JOINTS)
    feed = JointFeed(arm, timeout_s=0.1, expected=(*arm, "head_pan"))
    assert feed.fault() == "no joint states from the robot yet"
    feed.update(1.0, [*arm, "head_pan"], np.arange(8.0), np.zeros(8))
    assert feed.fault() is None
    assert feed.latest()[1].tolist() == list(range(7))
    feed.update(1.01, list(arm), [0.0] * 6 + [np.nan], [])
    assert "NaN" in feed.fault()
    assert feed.latest()[1].tolist() == list(range(7))  # the last good state is kept
    feed.update(1.02, [*arm[:6], "right_w9"], np.zeros(7), [])
    assert "missing ['right_w2']" in feed.fault() and "unknown ['right_w9']" in feed.fault()
    feed.update(1.03, list(arm), np.ones(7), np.zeros(7))
    assert feed.fault() is None
    time.sleep(0.15)
    assert "stopped" in feed.fault()


def test_description_limits_are_compared(model):
    urdf = source_urdf_path().read_text()
    limits = model.limits
    assert (
        limit_disagreements(urdf, RIGHT_ARM_JOINTS, limits.lower, limits.upper, limits.velocity)
        == []
    )
    wider = limits.upper.copy()
    wider[1] += 0.2
    problems = limit_disagreements(urdf, RIGHT_ARM_JOINTS, limits.lower, wider, limits.velocity)
    assert len(problems) == 1 and problems[0].startswith(
        "right_s1: upper limit 1.0470 on the robot"
    )
    missing = limit_disagreements(
        urdf, ("nope", *RIGHT_ARM_JOINTS[1:]), limits.lower, limits.upper, limits.velocity
    )
    assert missing == ["nope: not a limited joint in the robot description"]


# -- conformance, faults and start-up, per backend ------------------------------------------------

BACKENDS = {
    "baxter": ("baxter", None),
    "baxter-velocity-500Hz": ("baxter", {"mode": "VELOCITY", "rate_hz": 500}),
    "ros2_control": ("ros2_control", None),
}


@contextlib.contextmanager
def robot_and_driver(backend: str, config: dict | None, tmp_path, robot_args=()):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    driver_args = ["--backend", backend, *connect, "-v"]
    if config is not None:
        path = tmp_path / f"{backend}.json"
        path.write_text(json.dumps(config))
        driver_args += ["--config", str(path)]
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("robot_emulator.wire_robots", "--robot", backend, *robot_args, *connect),
        running("gpn_hil.drivers.daemon", *driver_args) as driver,
        open_session(connect=[endpoint]) as session,
    ):
        yield session, driver, endpoint


def _test_throw(model):
    with np.load(shipped.REPERTOIRE) as data:
        throw = ThrowRetimer(model).retime(data["policies"][5])
    return throw.trajectory, throw.release_time


@pytest.mark.parametrize("name", list(BACKENDS))
def test_backend_conforms(name, model, tmp_path):
    backend, config = BACKENDS[name]
    with robot_and_driver(backend, config, tmp_path) as (session, driver, _):
        report = check_driver(session, _test_throw(model), model)
    assert report.all_passed, f"\n{report}"
    assert report.result("status idle").detail == f"idle ({backend})"
    assert sum("refused" in line for line in driver.log) >= 10


class _Status:
    def __init__(self, session) -> None:
        self.latest = None
        self.results = []
        self._subscribers = [
            session.declare_subscriber(messages.DRIVER_STATUS_KEY, self._on_status),
            session.declare_subscriber(messages.EXECUTION_KEY, self._on_result),
        ]

    def _on_status(self, sample) -> None:
        self.latest = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus")

    def _on_result(self, sample) -> None:
        self.results.append(
            messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/ExecutionResult")
        )

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def _inject(session, fault: str) -> None:
    session.put(FAULTS_KEY, json.dumps({"joint_states": fault}).encode())


@pytest.mark.parametrize("backend", ["baxter", "ros2_control"])
def test_bad_joint_states_fault_the_driver_and_nothing_is_sent(backend, model, tmp_path):
    trajectory, release = _test_throw(model)
    command_key = (
        baxter_keys("right")["command"]
        if backend == "baxter"
        else "joint_trajectory_controller/joint_trajectory"
    )
    with robot_and_driver(backend, None, tmp_path) as (session, _, _):
        status = _Status(session)
        sent: list[float] = []
        commands = session.declare_subscriber(command_key, lambda s: sent.append(time.monotonic()))
        heartbeat = session.declare_publisher(messages.HEARTBEAT_KEY)
        try:
            assert wait_for(lambda: status.latest is not None and status.latest.state == "idle")
            for fault, reason in (
                ("silent", "joint states stopped"),
                ("nan", "NaN"),
                ("renamed", "unexpected joint names"),
            ):
                _inject(session, fault)
                assert wait_for(lambda: status.latest.state == "fault", 3.0), fault
                assert reason in status.latest.reason
                before = status.latest.rejected
                session.put(
                    messages.THROW_KEY, messages.encode(throw_command(1, trajectory, release))
                )
                assert wait_for(lambda b=before: status.latest.rejected > b, 3.0)
                assert "fault" in status.latest.reason
                _inject(session, "normal")
                assert wait_for(lambda: status.latest.state == "idle", 3.0), fault
            assert not sent  # no command ever went to the robot
            # Mid-throw: the states stop; the throw ends with the reason and nothing more is sent.
            session.put(messages.THROW_KEY, messages.encode(throw_command(2, trajectory, release)))
            start = time.monotonic()
            while time.monotonic() - start < 0.6:
                heartbeat.put(messages.encode(messages.header(time.time())))
                time.sleep(0.02)
            _inject(session, "silent")
            faulted = time.monotonic()
            while not status.results and time.monotonic() - faulted < 5.0:
                heartbeat.put(messages.encode(messages.header(time.time())))
                time.sleep(0.02)
            assert status.results and status.results[-1].outcome == "stopped"
            assert "robot fault" in status.results[-1].reason
            assert sent, "the throw was started"
            # Anything after the fault was already on its way (the driver's staleness timeout,
            # 0.1 s, plus one loop tick).
            assert max(sent) - faulted < 0.25, max(sent) - faulted
            time.sleep(0.5)
            late = [t for t in sent if t - faulted > 0.25]
            assert not late
            _inject(session, "normal")
            assert wait_for(lambda: status.latest.state == "idle", 3.0)
        finally:
            commands.undeclare()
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
                ],
                capture_output=True,
                text=True,
                timeout=60,
            )
        assert run.returncode == 1, run.stdout + run.stderr
        assert "cannot start the ros2_control driver" in run.stderr
        assert expected in run.stderr, run.stderr


def test_emulated_baxter_holds_when_commands_stop():
    """The emulation obeys Baxter's command timeout: no command for 0.2 s, the arm holds."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = baxter_keys("right")
    states: list[np.ndarray] = []
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("robot_emulator.wire_robots", "--robot", "baxter", "--connect", endpoint),
        open_session(connect=[endpoint]) as session,
    ):
        names = list(RIGHT_ARM_JOINTS)

        def on_state(sample) -> None:
            msg = ros1.decode(sample.payload.to_bytes(), ros1.JOINT_STATE)
            states.append(np.array([msg.position[list(msg.name).index(n)] for n in names]))

        subscriber = session.declare_subscriber(keys["states"], on_state)
        command = session.declare_publisher(keys["command"])
        assert wait_for(lambda: len(states) > 5)
        start = states[-1].copy()
        # Command s0 towards +0.4 rad at 0.8 rad/s for 0.3 s, as a driver would, then go silent.
        began = time.monotonic()
        while (t := time.monotonic() - began) < 0.3:
            target = start.copy()
            target[0] += 0.8 * t
            msg = ros1.message_type(ros1.JOINT_COMMAND)(
                mode=ros1.POSITION_MODE, command=target, names=names
            )
            command.put(ros1.encode(msg))
            time.sleep(0.01)
        time.sleep(0.5)  # past the 0.2 s timeout
        held = states[-1].copy()
        time.sleep(0.5)
        subscriber.undeclare()
        command.undeclare()
    assert held[0] - start[0] > 0.1  # it followed the commands
    assert np.abs(states[-1] - held).max() < 0.01  # and then held still


@pytest.mark.parametrize("backend", ["baxter", "ros2_control"])
def test_planner_driver_robot_tracker_landing(backend):
    """planner → driver → emulated robot on its wire → tracker → landing, retry until hit."""
    with local_stack(backend=backend) as endpoint, open_session(connect=[endpoint]) as session:
        operator = Operator(session)
        time.sleep(1.0)
        try:
            result, attempts = operator.throw((1.2, -1.0), 0.15, 5, seed=0)
        finally:
            operator.close()
    assert result.status == RequestStatus.HIT, (result, attempts)
    final = attempts[-1]
    assert final.outcome == AttemptOutcome.HIT and final.error_m <= 0.15
    assert final.observed is not None  # the tracker's landing, attributed to this throw


def test_shipped_driver_configs_load():
    from pathlib import Path

    from gpn_hil.drivers.configs import load_config

    deploy = Path(__file__).resolve().parents[2] / "deploy"
    assert load_config(BaxterConfig, deploy / "baxter.json") == BaxterConfig()
    ros2 = load_config(Ros2ControlConfig, deploy / "ros2_control.json")
    assert ros2.joint_names == RIGHT_ARM_JOINTS and ros2.description_topic == "/robot_description"


def test_home_cli_brings_a_stopped_arm_back(model, tmp_path):
    trajectory, release = _test_throw(model)
    with robot_and_driver("baxter", None, tmp_path) as (session, _, endpoint):
        status = _Status(session)
        states: list[np.ndarray] = []
        joint_states = session.declare_subscriber(
            messages.JOINT_STATES_KEY,
            lambda s: states.append(
                messages.decode(s.payload.to_bytes(), "sensor_msgs/msg/JointState").position
            ),
        )
        try:
            assert wait_for(lambda: status.latest is not None and status.latest.state == "idle")
            # No heartbeat: the watchdog stops the throw 0.25 s in, away from the start pose.
            session.put(messages.THROW_KEY, messages.encode(throw_command(3, trajectory, release)))
            assert wait_for(lambda: bool(status.results), 10.0)
            assert "watchdog" in status.results[-1].reason
            time.sleep(0.3)
            assert np.abs(states[-1] - model.start_pose).max() > 0.02
            run = subprocess.run(
                [sys.executable, "-m", "gpn_hil.cli", "home", "--connect", endpoint],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert run.returncode == 0, run.stdout + run.stderr
            assert "the arm is at the start pose" in run.stdout
            assert np.abs(states[-1] - model.start_pose).max() < 0.02
        finally:
            joint_states.undeclare()
            status.close()


def test_baxter_driver_refuses_a_robot_with_other_joint_names():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("robot_emulator.wire_robots", "--robot", "baxter", *connect),
        open_session(connect=[endpoint]) as session,
    ):
        time.sleep(0.5)
        _inject(session, "renamed")
        time.sleep(0.3)
        run = subprocess.run(
            [sys.executable, "-m", "gpn_hil.drivers.daemon", "--backend", "baxter", *connect],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert run.returncode == 1, run.stdout + run.stderr
    assert "cannot start the baxter driver" in run.stderr
    assert "missing ['right_s0']" in run.stderr and "unknown ['right_shoulder0']" in run.stderr
