"""The deployed router configuration, exercised: authentication and "only the planner may
command the arm", with the file in deploy/ as shipped (only the port and user file replaced)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import zenoh

from gpn_hil.hil.stack import free_port, running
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


@pytest.mark.stack
def test_only_the_planner_may_command_the_arm(router: str) -> None:
    sessions = {user: open_session([router], user=user, password=USERS[user]) for user in USERS}
    try:
        received: dict[str, list[bytes]] = {messages.THROW_KEY: [], messages.DRIVER_STATUS_KEY: []}
        for key, values in received.items():
            sessions["driver"].declare_subscriber(
                key, lambda s, values=values: values.append(s.payload.to_bytes())
            )
        time.sleep(0.5)
        for user in ("operator", "tracker", "planner"):
            sessions[user].put(messages.THROW_KEY, user.encode())
            sessions[user].put(messages.DRIVER_STATUS_KEY, user.encode())
        time.sleep(0.5)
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
        received: dict[str, list[bytes]] = {key: [] for key in keys}
        for key, values in received.items():
            sessions["bridge"].declare_subscriber(
                key, lambda s, values=values: values.append(s.payload.to_bytes())
            )
        time.sleep(0.5)
        for user in ("operator", "tracker", "planner", "driver"):
            for key in keys:
                sessions[user].put(key, user.encode())
        time.sleep(0.5)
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
