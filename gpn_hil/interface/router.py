"""A zenoh router in a Python process: `python -m gpn_hil.interface.router`.

zenohd is not installable from this machine's package registries; a session opened in router
mode takes the same JSON5 configuration (listen endpoints, access control, authentication), so
`gpn-hil up` and the tests run this, and a lab may run zenohd with the same file instead.

    python -m gpn_hil.interface.router --listen tcp/127.0.0.1:7447 [--config deploy/zenohd.json5]
"""

from __future__ import annotations

import argparse
import json
import sys

import zenoh

from gpn_hil.interface.lifecycle import close_or_exit, stop_on_signals, wait_until_stopped


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run a zenoh router until Ctrl-C.")
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--config", help="zenoh JSON5 configuration file (as zenohd -c)")
    parser.add_argument(
        "--users", help="user:password dictionary file (overrides the config's dictionary_file)"
    )
    args = parser.parse_args(argv)
    config = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    config.insert_json5("mode", json.dumps("router"))
    config.insert_json5("scouting/multicast/enabled", "false")
    if args.listen:
        config.insert_json5("listen/endpoints", json.dumps(args.listen))
    if args.users:
        config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(args.users))
    # zenoh only logs a listen that fails and serves on: a second router on a taken port looked
    # up while the first one served. Fail instead, whichever endpoints the config names.
    config.insert_json5("listen/exit_on_failure", "true")
    stop = stop_on_signals()
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        print(f"error: the router cannot listen: {exc}", file=sys.stderr)
        return 2
    try:
        print(
            f"gpn-hil router on {', '.join(args.listen) or 'the configured endpoints'}: ready",
            flush=True,
        )
        wait_until_stopped(stop)
    finally:
        close_or_exit(session)
    return 0


if __name__ == "__main__":
    sys.exit(main())
