"""The deployed router configuration, exercised: authentication, and an access control that
wildcards cannot side-step, with the file in deploy/ as shipped (only the port and user file
replaced).

Every test that shows a put refused also shows the same key's legitimate put arriving at the
same subscriber after it, so that "not received" cannot mean "not yet" (see `Inbox` and
`Flusher`), and the tests fail against a configuration that lets the put through
(the former deny-rule one did, for every wildcard form below).
"""

from __future__ import annotations

import itertools
import json
import threading
from pathlib import Path

import pytest
import zenoh

from gpn_hil.hil.planner_daemon import another_planner_is_live
from gpn_hil.hil.stack import free_port, running, wait_for, wait_until_matched
from gpn_hil.interface import messages
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.ros1 import baxter_keys

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
CONFIG = DEPLOY / "zenohd.json5"
USERS = {
    "planner": "p-secret",
    "driver": "d-secret",
    "tracker": "t-secret",
    "operator": "o-secret",
    "admin": "a-secret",
    "bridge": "b-secret",
}
TIMEOUT_S = 30.0
_tokens = itertools.count()


@pytest.fixture
def router(tmp_path: Path):
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ("--config", str(CONFIG), "--listen", endpoint, "--users", str(users))
    with running("gpn_hil.interface.router", *args):
        yield endpoint


@pytest.fixture
def sessions(router: str):
    opened = {user: open_session([router], user=user, password=USERS[user]) for user in USERS}
    try:
        yield opened
    finally:
        for session in opened.values():
            session.close()


class Inbox:
    """What one subscriber on one exact key receives, in order.

    The guarded message and its legitimate control travel to the same subscriber: zenoh-python
    runs each subscriber's callback on a thread of its own, so only one subscriber's messages
    keep their order of arrival (messages to different subscribers may be seen out of order).
    """

    def __init__(self, sessions: dict[str, zenoh.Session], user: str, key: str) -> None:
        self.user = user
        self.values: list[bytes] = []
        self._lock = threading.Lock()
        self._subscriber = sessions[user].declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.values.append(sample.payload.to_bytes())

    def received(self, *payloads: bytes) -> bool:
        """Whether every one of `payloads` arrives within TIMEOUT_S."""
        return wait_for(lambda: all(p in self.values for p in payloads), TIMEOUT_S)


class Flusher:
    """Tells when the router has handled everything a session put so far.

    The session puts a fresh token on robot/estop (every user may), and `flush` waits for the
    driver's subscriber of it to get the token. One session's messages reach the router in
    order on its one link, and the router forwards each to the receivers' links as it handles
    it, so anything the session put before that the router let through is then already queued
    to its receiver, ahead of whatever anyone puts from then on. (Not for the driver's own
    session: its puts reach its own subscribers without the router.)
    """

    def __init__(self, sessions: dict[str, zenoh.Session]) -> None:
        self.sessions = sessions
        self.estops = Inbox(sessions, "driver", messages.ESTOP_KEY)
        assert wait_until_matched(sessions["operator"], messages.ESTOP_KEY, TIMEOUT_S)

    def flush(self, user: str) -> None:
        assert user != "driver"
        token = f"flush {user} {next(_tokens)}".encode()
        self.sessions[user].put(
            messages.ESTOP_KEY, token, congestion_control=zenoh.CongestionControl.BLOCK
        )
        assert self.estops.received(token), self.estops.values

    def only_tokens_arrived(self) -> bool:
        """Whether robot/estop got nothing but tokens (a wildcard put reached no other key)."""
        return all(value.startswith(b"flush ") for value in self.estops.values)


def _refused(
    sessions: dict[str, zenoh.Session],
    receiver: str,
    key: str,
    forbidden: dict[str, tuple[str, ...]],
    entitled: tuple[str, ...],
) -> None:
    """Each user in `forbidden` puts on each of its key expressions (all of which include
    `key`), then each user in `entitled` puts on `key`: `receiver`, subscribed to exactly `key`,
    gets the entitled users' messages and nothing of the others'. (The receiver is never among
    the forbidden: its own puts reach its own subscriber without the router.)"""
    assert receiver not in forbidden
    inbox = Inbox(sessions, receiver, key)
    flusher = Flusher(sessions)
    # The router knows the receiver's subscriber before anything is put.
    assert wait_until_matched(sessions[entitled[0]], key, TIMEOUT_S)
    for user, expressions in forbidden.items():
        for expression in expressions:
            # Blocking: a put dropped on the way would pass for one the router refused.
            sessions[user].put(
                expression,
                f"{user} on {expression}".encode(),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        flusher.flush(user)
    assert flusher.only_tokens_arrived(), flusher.estops.values
    expected = [user.encode() for user in entitled]
    for user in entitled:
        sessions[user].put(key, user.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
    assert inbox.received(*expected), inbox.values
    got = [value for value in inbox.values if not value.startswith(b"flush ")]
    assert sorted(got) == sorted(expected)


def _others(*users: str) -> tuple[str, ...]:
    return tuple(user for user in USERS if user not in users)


@pytest.mark.stack
def test_only_the_planner_may_command_a_throw(sessions: dict[str, zenoh.Session]) -> None:
    wildcards = ("robot/*/throw", "robot/**", "**", "*/right_arm/throw", "robot/right_arm/*")
    wildcards += ("robot/right_arm/thr$*", "robot/right_$*/throw")
    forbidden = {user: (messages.THROW_KEY, *wildcards) for user in _others("planner", "driver")}
    _refused(sessions, "driver", messages.THROW_KEY, forbidden, ("planner",))


@pytest.mark.stack
def test_only_the_planner_may_send_heartbeats(sessions: dict[str, zenoh.Session]) -> None:
    wildcards = ("planner/*", "*/heartbeat", "planner/**", "**", "planner/heart$*")
    forbidden = {
        user: (messages.HEARTBEAT_KEY, *wildcards) for user in _others("planner", "driver")
    }
    _refused(sessions, "driver", messages.HEARTBEAT_KEY, forbidden, ("planner",))


@pytest.mark.stack
def test_only_the_planner_may_home_the_arm(sessions: dict[str, zenoh.Session]) -> None:
    wildcards = ("robot/*/home", "robot/**", "**", "robot/right_arm/*")
    forbidden = {user: (messages.HOME_KEY, *wildcards) for user in _others("planner", "driver")}
    _refused(sessions, "driver", messages.HOME_KEY, forbidden, ("planner",))


@pytest.mark.stack
def test_only_the_planner_and_admin_may_release_the_estop(
    sessions: dict[str, zenoh.Session],
) -> None:
    wildcards = ("robot/estop/*", "robot/**", "**", "*/estop/release")
    forbidden = {
        user: (messages.ESTOP_RELEASE_KEY, *wildcards)
        for user in _others("planner", "admin", "driver")
    }
    assert set(forbidden) == {"operator", "tracker", "bridge"}
    _refused(sessions, "driver", messages.ESTOP_RELEASE_KEY, forbidden, ("planner", "admin"))


@pytest.mark.stack
def test_every_user_may_engage_the_estop_but_not_by_wildcard(
    sessions: dict[str, zenoh.Session],
) -> None:
    wildcards = ("robot/*", "robot/**", "**", "*/estop")
    forbidden = {user: wildcards for user in _others("driver")}
    _refused(sessions, "driver", messages.ESTOP_KEY, forbidden, tuple(USERS))


@pytest.mark.stack
@pytest.mark.parametrize("key", [messages.REQUESTS_KEY, messages.CANCEL_KEY])
def test_only_the_operator_may_ask_the_planner(sessions: dict[str, zenoh.Session], key) -> None:
    wildcards = ("planner/*", "planner/**", "**", "*/" + key.split("/")[1])
    forbidden = {user: (key, *wildcards) for user in _others("operator", "planner", "driver")}
    _refused(sessions, "planner", key, forbidden, ("operator",))


@pytest.mark.stack
def test_only_the_operator_and_admin_may_clear_the_evidence(
    sessions: dict[str, zenoh.Session],
) -> None:
    key = messages.EVIDENCE_CLEAR_KEY
    wildcards = ("planner/*/clear", "planner/**", "**", "planner/evidence/*")
    forbidden = {
        user: (key, *wildcards) for user in _others("operator", "admin", "planner", "driver")
    }
    assert set(forbidden) == {"tracker", "bridge"}
    _refused(sessions, "planner", key, forbidden, ("operator", "admin"))


@pytest.mark.stack
def test_only_the_planner_may_publish_evidence(sessions: dict[str, zenoh.Session]) -> None:
    wildcards = ("planner/*", "planner/**", "**", "*/evidence")
    # Not the driver: the flush goes through its own e-stop subscriber (see `_refused`).
    forbidden = {
        user: (messages.EVIDENCE_KEY, *wildcards)
        for user in _others("planner", "operator", "driver")
    }
    _refused(sessions, "operator", messages.EVIDENCE_KEY, forbidden, ("planner",))


@pytest.mark.stack
def test_only_the_planner_may_show_its_presence(sessions: dict[str, zenoh.Session]) -> None:
    seen: list[tuple[zenoh.SampleKind, str]] = []
    watcher = (
        sessions["operator"]
        .liveliness()
        .declare_subscriber(
            messages.PLANNER_ALIVE_KEY,
            lambda s: seen.append((s.kind, str(s.key_expr))),
            history=True,
        )
    )
    flusher = Flusher(sessions)
    flusher.flush("operator")  # the router has the operator's liveliness subscriber
    # Declared and undeclared again: a token passed on would show as a PUT and a DELETE, before
    # the planner's own (one token per key is reported, so a forbidden one still alive would
    # hide the planner's).
    for user in _others("planner", "operator", "driver"):
        for expression in (messages.PLANNER_ALIVE_KEY, "planner/*", "**"):
            sessions[user].liveliness().declare_token(expression).undeclare()
        flusher.flush(user)
    token = sessions["planner"].liveliness().declare_token(messages.PLANNER_ALIVE_KEY)
    try:
        assert wait_for(lambda: bool(seen), TIMEOUT_S)
        assert seen == [(zenoh.SampleKind.PUT, messages.PLANNER_ALIVE_KEY)]
    finally:
        token.undeclare()
        watcher.undeclare()


@pytest.mark.stack
def test_only_the_planner_may_look_for_a_planner(
    router: str, sessions: dict[str, zenoh.Session]
) -> None:
    token = sessions["planner"].liveliness().declare_token(messages.PLANNER_ALIVE_KEY)
    try:
        # A second planner's session: the same user, as a planner started twice would be.
        second = open_session([router], user="planner", password=USERS["planner"])
        try:
            assert wait_for(lambda: another_planner_is_live(second), TIMEOUT_S)
        finally:
            second.close()
        for user in _others("planner"):
            assert not another_planner_is_live(sessions[user]), user
    finally:
        token.undeclare()


@pytest.mark.stack
def test_only_the_driver_may_command_a_real_robot(sessions: dict[str, zenoh.Session]) -> None:
    ros1 = baxter_keys("right")
    wildcards = {
        ros1["command"]: ("*/*/robot/limb/**", "*/*/robot/limb/right/*"),
        ros1["timeout"]: ("*/*/robot/limb/right/*", "**/joint_command_timeout"),
        ros1["speed_ratio"]: ("*/*/robot/limb/right/*", "**/set_speed_ratio"),
        ros1["gripper"]: ("*/*/robot/end_effector/**", "**/command"),
        "joint_trajectory_controller/joint_trajectory": ("joint_trajectory_controller/*", "*/*"),
        "gripper_controller/commands": ("gripper_controller/**", "*/commands"),
    }
    for key, expressions in wildcards.items():
        forbidden = {user: (key, *expressions, "**") for user in _others("driver", "bridge")}
        _refused(sessions, "bridge", key, forbidden, ("driver",))


@pytest.mark.stack
def test_the_operator_reads_the_status_streams(sessions: dict[str, zenoh.Session]) -> None:
    streams = {
        messages.DRIVER_STATUS_KEY: "driver",
        messages.JOINT_STATES_KEY: "driver",
        messages.FRAMES_KEY: "tracker",
        messages.TRACKER_STATUS_KEY: "tracker",
        messages.ATTEMPTS_KEY: "planner",
        messages.RESULTS_KEY: "planner",
        messages.EVIDENCE_KEY: "planner",
    }
    inboxes = {key: Inbox(sessions, "operator", key) for key in streams}
    # The console shows whoever's request and the world's obstacles as they change: what one
    # operator puts, another user reading the status streams sees (the admin here: a session
    # does not match its own subscriber across the router).
    shared = {messages.REQUESTS_KEY: "operator", messages.OBSTACLES_KEY: "operator"}
    inboxes |= {key: Inbox(sessions, "admin", key) for key in shared}
    for key, sender in (streams | shared).items():
        assert wait_until_matched(sessions[sender], key, TIMEOUT_S), key
        sessions[sender].put(key, sender.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
    for key, sender in (streams | shared).items():
        assert inboxes[key].received(sender.encode()), key


@pytest.mark.stack
def test_only_the_driver_may_query_the_robot_description(
    sessions: dict[str, zenoh.Session],
) -> None:
    asked: list[bytes] = []

    def on_query(query: zenoh.Query) -> None:
        asked.append(query.payload.to_bytes() if query.payload is not None else b"")
        query.reply("robot_description", b"<robot/>")

    flusher = Flusher(sessions)
    queryable = sessions["bridge"].declare_queryable("robot_description", on_query)
    try:
        for expression in ("robot_description", "robot_$*", "*", "**"):
            sessions["operator"].get(expression, payload=f"operator on {expression}".encode())
        flusher.flush("operator")
        # The driver's query goes out after the router handled the operator's ones, and the
        # bridge's queryable answers them in order.
        replies = list(sessions["driver"].get("robot_description", payload=b"driver"))
        assert [reply.ok.payload.to_bytes() for reply in replies if reply.ok] == [b"<robot/>"]
        assert asked == [b"driver"]
    finally:
        queryable.undeclare()


@pytest.mark.stack
def test_operators_ask_only_the_driver_for_the_world(sessions: dict[str, zenoh.Session]) -> None:
    def serve(user: str) -> zenoh.Queryable:
        return sessions[user].declare_queryable(
            messages.OBSTACLES_KEY,
            lambda query: query.reply(messages.OBSTACLES_KEY, user.encode()),
        )

    # The driver's answer and an impostor's: the router lets only the driver declare it.
    queryables = [serve("driver"), serve("tracker")]
    try:
        for user in ("operator", "admin"):
            replies = list(sessions[user].get(messages.OBSTACLES_KEY, timeout=TIMEOUT_S))
            assert [reply.ok.payload.to_bytes() for reply in replies if reply.ok] == [b"driver"]
        # The tracker may not ask: its get reaches no queryable but its own, in its session.
        replies = sessions["tracker"].get(messages.OBSTACLES_KEY, timeout=2.0)
        assert [reply.ok.payload.to_bytes() for reply in replies if reply.ok] == [b"tracker"]
    finally:
        for queryable in queryables:
            queryable.undeclare()


@pytest.mark.stack
def test_a_wrong_password_is_refused(router: str) -> None:
    with pytest.raises(zenoh.ZError):
        open_session([router], user="operator", password="guess").close()


@pytest.mark.stack
def test_a_session_without_credentials_is_refused(router: str) -> None:
    # The e-stop rule's subject is every session: that is every user only if all authenticate.
    with pytest.raises(zenoh.ZError):
        open_session([router]).close()


def test_every_user_of_the_config_is_in_the_example_dictionary() -> None:
    config = zenoh.Config.from_file(str(CONFIG))
    assert json.loads(config.get_json("access_control/default_permission")) == "deny"
    subjects = json.loads(config.get_json("access_control/subjects"))
    named = {name for subject in subjects for name in subject.get("usernames") or ()}
    example = (DEPLOY / "zenoh-users.example.txt").read_text().split()
    assert named == {line.split(":", 1)[0] for line in example} == set(USERS)
    rules = json.loads(config.get_json("access_control/rules"))
    keys = [key for rule in rules for key in rule["key_exprs"]]
    assert not [key for key in keys if "*" in key or "$" in key], "allow rules hold exact keys"


def test_service_units_run_the_console_scripts() -> None:
    for daemon, script in (
        ("driver", "gpn-hil-driver"),
        ("tracker", "gpn-hil-tracker"),
        ("planner", "gpn-hil-planner"),
    ):
        unit = (DEPLOY / "systemd" / f"gpn-hil-{daemon}.service").read_text()
        assert f"/opt/gpn-hil/.venv/bin/{script} --connect ${{GPN_HIL_ROUTER}}" in unit
        assert "KillSignal=SIGINT" in unit and f"/etc/gpn-hil/{daemon}.env" in unit
