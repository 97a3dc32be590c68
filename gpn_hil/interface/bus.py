"""Opening zenoh sessions the same way in every daemon, CLI and test.

By default a session is a zenoh peer that finds others by multicast scouting (one machine or one
lab network). `connect`/`listen` endpoints (e.g. tcp/192.168.1.10:7447 for a zenohd router, or
tcp/127.0.0.1:7448 on loopback) switch scouting off, so that tests and multi-host deployments
only talk to whom they name. Sessions must be closed explicitly (`with open_session(...)`):
eclipse-zenoh 1.10 hangs at interpreter exit while a session is open.
"""

from __future__ import annotations

import json

import zenoh


def session_config(
    connect: list[str] | None = None, listen: list[str] | None = None
) -> zenoh.Config:
    """A zenoh config: peer mode; only the given endpoints (no scouting) if any are given."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    if connect or listen:
        config.insert_json5("scouting/multicast/enabled", "false")
    # Only what is given: an explicitly empty listen list leaves a peer that a router cannot
    # route to (seen with eclipse-zenoh 1.10: puts through the router never arrive).
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return config


def open_session(
    connect: list[str] | None = None, listen: list[str] | None = None
) -> zenoh.Session:
    """An open zenoh session (a context manager; close it)."""
    return zenoh.open(session_config(connect, listen))


def add_endpoint_arguments(parser) -> None:
    """--connect/--listen options of every daemon and client command."""
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable; default: "
        "multicast scouting)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7448 (repeatable)",
    )
