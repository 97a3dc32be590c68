"""The deployed router configuration, exercised: authentication and "only the planner may
command the arm", with the file in deploy/ as shipped (only the port and user file replaced)."""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh

from gpn_hil.hil.stack import free_port, running, wait_for, wait_until_matched
from gpn_hil.interface import messages
from gpn_hil.interface.bus import open_session

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
USERS = {
    "planner": "p-secret",
    "driver": "d-secret",
    "tracker": "t-secret",
    "operator": "o-secret",
    "bridge": "b-secret",
}


@pytest.fixture
def router(tmp_path: Path):
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = str(DEPLOY / "zenohd.json5")
    args = ("--config", config, "--listen", endpoint, "--users", str(users))
    with running("gpn_hil.interface.router", *args):
        yield endpoint


def _subscribe(session, keys) -> dict[str, list[bytes]]:
    """What `session` receives on each of `keys`, in order.

    One subscriber for all of them: zenoh-python runs each subscriber's callback on a thread of
    its own, so only one subscriber sees messages on different keys in their order of arrival.
    """
    received: dict[str, list[bytes]] = {key: [] for key in keys}

    def on_sample(sample) -> None:
        values = received.get(str(sample.key_expr))
        if values is not None:
            values.append(sample.payload.to_bytes())

    session.declare_subscriber("**", on_sample)
    return received


# A refused put leaves no trace, so "not received" is only asserted once it cannot be "not yet":
# every sender puts a control message on an open key after the guarded ones, and the test waits
# for each control message. One sender's puts travel the same links in order, and one
# subscriber takes them all, so a guarded put that the router let through would have arrived
# before that sender's control message.


@pytest.mark.stack
def test_only_the_planner_may_command_the_arm(router: str) -> None:
    sessions = {user: open_session([router], user=user, password=USERS[user]) for user in USERS}
    try:
        senders = ("operator", "tracker", "planner")
        # robot/status doubles as the control key (open to everyone).
        received = _subscribe(sessions["driver"], (messages.THROW_KEY, messages.DRIVER_STATUS_KEY))
        for user in senders:
            assert wait_until_matched(sessions[user], messages.DRIVER_STATUS_KEY, 30), user
        for user in senders:
            sessions[user].put(messages.THROW_KEY, user.encode())
            sessions[user].put(messages.DRIVER_STATUS_KEY, user.encode())
        assert wait_for(lambda: len(received[messages.DRIVER_STATUS_KEY]) == 3, 30), received
        assert received[messages.THROW_KEY] == [b"planner"]
        assert sorted(received[messages.DRIVER_STATUS_KEY]) == [b"operator", b"planner", b"tracker"]
    finally:
        for session in sessions.values():
            session.close()


@pytest.mark.stack
def test_only_the_driver_may_command_a_real_robot(router: str) -> None:
    from gpn_hil.interface.ros1 import baxter_keys

    keys = (baxter_keys("right")["command"], baxter_keys("right")["gripper"])
    keys += ("joint_trajectory_controller/joint_trajectory", "gripper_controller/commands")
    sessions = {user: open_session([router], user=user, password=USERS[user]) for user in USERS}
    try:
        senders = ("operator", "tracker", "planner", "driver")
        control = messages.DRIVER_STATUS_KEY  # open to everyone
        received = _subscribe(sessions["bridge"], (*keys, control))
        for user in senders:
            assert wait_until_matched(sessions[user], control, 30), user
        for user in senders:
            for key in keys:
                sessions[user].put(key, user.encode())
            sessions[user].put(control, user.encode())
        assert wait_for(lambda: len(received[control]) == len(senders), 30), received
        assert sorted(received.pop(control)) == sorted(u.encode() for u in senders)
        assert all(values == [b"driver"] for values in received.values()), received
    finally:
        for session in sessions.values():
            session.close()


@pytest.mark.stack
def test_a_wrong_password_is_refused(router: str) -> None:
    with pytest.raises(zenoh.ZError):
        open_session([router], user="operator", password="guess").close()


def test_service_units_run_the_console_scripts() -> None:
    for daemon, script in (
        ("driver", "gpn-hil-driver"),
        ("tracker", "gpn-hil-tracker"),
        ("planner", "gpn-hil-planner"),
    ):
        unit = (DEPLOY / "systemd" / f"gpn-hil-{daemon}.service").read_text()
        assert f"/opt/gpn-hil/.venv/bin/{script} --connect ${{GPN_HIL_ROUTER}}" in unit
        assert "KillSignal=SIGINT" in unit and f"/etc/gpn-hil/{daemon}.env" in unit
