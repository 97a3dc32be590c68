"""Opening zenoh sessions the same way in every daemon, CLI and test.

By default a session is a zenoh peer that finds others by multicast scouting (one machine or one
lab network). `connect`/`listen` endpoints (e.g. tcp/192.168.1.10:7447 for a zenohd router, or
tcp/127.0.0.1:7448 on loopback) switch scouting off, so that tests and multi-host deployments
only talk to whom they name; a session that only connects is a client of what it connects to.
Sessions must be closed explicitly (`with open_session(...)`): eclipse-zenoh 1.10 hangs at
interpreter exit while a session is open.

On a deployed lab network the router authenticates every session by user name and password
(`deploy/zenohd.json5`); a daemon takes its credentials from the environment variables
GPN_HIL_ZENOH_USER and GPN_HIL_ZENOH_PASSWORD (the service units set them from a file only
root can read), or from the `user`/`password` arguments.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Callable

import zenoh

from gpn_hil.interface import messages

DAEMON_LEASE_S = 2.0
"""The link lease the daemons announce, s (zenoh's default: 10 s). What a daemon announces is
what its router waits before it drops the daemon's silent link, and with it the daemon's
liveliness token (`messages.PLANNER_ALIVE_KEY`): a planner behind a cut link (a TCP proxy that
stops forwarding, `tests/interface/test_bus.py`) was gone for its clients after 1.5 s with this
lease and after 9.0 s with the default. zenoh sends keep-alives four times per lease."""


def session_config(
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    user: str | None = None,
    password: str | None = None,
    lease_s: float | None = None,
) -> zenoh.Config:
    """A zenoh config: a client when it only connects, else a peer; only the given endpoints
    (no scouting) if any are given; user/password authentication when credentials are given or
    set in the environment; the link lease it announces, when given (e.g. `DAEMON_LEASE_S`)."""
    config = zenoh.Config()
    # A session that only connects (to a router, or to a daemon that listens) is a client: all
    # its traffic then goes through what it connects to, so the router's access control and
    # authentication cannot be bypassed by peer-to-peer links.
    config.insert_json5("mode", json.dumps("client" if connect and not listen else "peer"))
    if connect or listen:
        config.insert_json5("scouting/multicast/enabled", "false")
    # Only what is given: an explicitly empty listen list leaves a peer that a router cannot
    # route to (seen with eclipse-zenoh 1.10: puts through the router never arrive).
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    user = user or os.environ.get("GPN_HIL_ZENOH_USER")
    password = password or os.environ.get("GPN_HIL_ZENOH_PASSWORD")
    if user and password:
        config.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": user, "password": password})
        )
    if lease_s is not None:
        if not lease_s > 0:
            raise ValueError(f"lease_s must be > 0, got {lease_s}")
        config.insert_json5("transport/link/tx/lease", json.dumps(round(lease_s * 1000)))
    return config


def open_session(
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    user: str | None = None,
    password: str | None = None,
    lease_s: float | None = None,
) -> zenoh.Session:
    """An open zenoh session (a context manager; close it); see `session_config`."""
    return zenoh.open(session_config(connect, listen, user, password, lease_s))


def endpoint_in_use(endpoint: str) -> bool:
    """Whether something on this host already listens on a tcp/HOST:PORT `endpoint` (other
    protocols: False, not checked). zenoh only logs a listen that fails and opens the session
    anyway, so a second router on a taken port looked up while the first one served."""
    protocol, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if protocol != "tcp" or not port.isdigit():
        return False
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
        # SO_REUSEADDR: connections of a stack that just stopped (TIME_WAIT) do not count.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host.strip("[]"), int(port)))
        except OSError:
            return True
    return False


def _qos(key: str, options: dict) -> dict:
    """`options` with the key's delivery policy filled in where the caller left it open."""
    if key in messages.EVENT_KEYS:
        options.setdefault("congestion_control", zenoh.CongestionControl.BLOCK)
    if key == messages.ESTOP_KEY:  # ahead of throws and frames in every queue, unbatched
        options.setdefault("priority", zenoh.Priority.REAL_TIME)
        options.setdefault("express", True)
    return options


def declare_publisher(session: zenoh.Session, key: str, **options) -> zenoh.Publisher:
    """A publisher on `key` that blocks instead of dropping when `key` is an event key
    (`messages.EVENT_KEYS`: commands, answers, events), and drops stale samples otherwise; the
    e-stop also goes at real-time priority, express."""
    return session.declare_publisher(key, **_qos(key, options))


def put(session: zenoh.Session, key: str, payload: bytes, **options) -> None:
    """One put on `key` with `declare_publisher`'s policy for it. A plain `session.put` drops
    under congestion whatever the key: a throw put that way on a loaded machine can vanish in
    the router, and no refusal and no result ever say so."""
    session.put(key, payload, **_qos(key, options))


def declare_exact_subscriber(
    session: zenoh.Session,
    key: str,
    callback: Callable[[zenoh.Sample], None],
    refuse: Callable[[str], None],
) -> zenoh.Subscriber:
    """A subscriber on `key` that passes on only samples put on exactly `key`.

    A put on a wildcard expression that overlaps `key` (`robot/*/throw`, `robot/**`, `**`)
    reaches a subscriber on `key` with the wildcard as its key expression, and zenoh's access
    control only blocks what a rule's key contains, so such puts can pass a deny rule. Daemons
    take commands through this as the second line of defence: those are handed to `refuse`
    with the reason, and change nothing.
    """

    def receive(sample: zenoh.Sample) -> None:
        if str(sample.key_expr) != key:
            refuse(f"message on {sample.key_expr} ignored: only {key} itself is accepted")
            return
        callback(sample)

    return session.declare_subscriber(key, receive)


# The router `gpn-hil up` starts, and where the client commands connect unless told otherwise.
LOCAL_ROUTER = "tcp/127.0.0.1:7447"


def add_endpoint_arguments(parser, client: bool = False) -> None:
    """--connect/--listen options of every daemon and client command. A client command
    (`client=True`) connects to `LOCAL_ROUTER` when given neither; a daemon then uses multicast
    scouting."""
    default = f"the local router {LOCAL_ROUTER}" if client else "multicast scouting"
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable; default: "
        f"{default})",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7448 (repeatable)",
    )


class NoStackError(ConnectionError):
    """Nothing answers on the endpoints a client command was given."""


# The exit status of a client command that finds no stack there (`NoStackError`).
EXIT_NO_STACK = 3


def open_client_session(connect: list[str], listen: list[str]) -> zenoh.Session:
    """A client command's session: to `connect` (default `LOCAL_ROUTER` when neither list is
    given).

    Raises:
        NoStackError: nothing listens there, with what to do about it.
    """
    if not connect and not listen:
        connect = [LOCAL_ROUTER]
    try:
        return open_session(connect, listen)
    except zenoh.ZError as exc:
        where = ", ".join(connect or listen)
        raise NoStackError(f"no stack at {where}: is `gpn-hil up` running?") from exc
