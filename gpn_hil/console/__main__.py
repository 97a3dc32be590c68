"""`python -m gpn_hil.console`: serve the operator console until Ctrl-C (see `main`)."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from gpn_hil.interface.bus import (
    EXIT_NO_STACK,
    NoStackError,
    add_endpoint_arguments,
    open_client_session,
)
from gpn_hil.interface.lifecycle import configure_logging, stop_on_signals, wait_until_stopped

# The console is a viewer: where it shares a machine with the planner and the arm driver, they
# come first (what a page open costs the stack: benchmarks/console_speed.py, docs/stack.md).
DEFAULT_NICE = 10
MAX_NICE = 19


def lower_priority(increment: int) -> None:
    """Add `increment` to the nice value of every thread of this process (at most 19; Linux).

    Linux keeps a nice value per thread, and `os.nice` changes only the caller's; the threads
    started later (zenoh's, viser's) inherit their creator's value, so all of them run lower.
    """
    if increment == 0:
        return
    for task in Path("/proc/self/task").iterdir():
        thread = int(task.name)
        # A thread may end between the listing and the call (zenoh's idle pool threads do).
        with contextlib.suppress(ProcessLookupError):
            current = os.getpriority(os.PRIO_PROCESS, thread)
            os.setpriority(os.PRIO_PROCESS, thread, min(MAX_NICE, current + increment))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpn-hil console",
        description=(
            "Serve the operator console: a web page with a live 3-D view of the robot (its "
            "joint states), the ball in flight (tracker frames), the world's obstacles and the "
            "planner's inferred ones, the target with its tolerance circle and every attempt's "
            "landing coloured by outcome; click the floor to set a target, then Throw; E-stop, "
            "Release and Home act on the arm driver. It speaks only the documented contract "
            "(docs/contract.md), so it works against a real arm too. Open the printed URL in a "
            "browser."
        ),
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to serve on (127.0.0.1). The page has no login of its own: served beyond "
        "this host, whoever reaches it throws and homes as this session's zenoh user",
    )
    parser.add_argument("--port", type=int, default=8080, help="port to serve on (8080)")
    parser.add_argument(
        "--view-rate", type=float, default=50.0, help="joint-state views drawn per second (50)"
    )
    parser.add_argument(
        "--nice",
        type=int,
        default=DEFAULT_NICE,
        help=f"how much lower than the shell's the console's CPU priority is, as nice(1) "
        f"counts: 0 to {MAX_NICE} ({DEFAULT_NICE}). The console is a viewer: on a machine it "
        "shares with the planner and the arm driver, they come first",
    )
    add_endpoint_arguments(parser, client=True)
    # SUPPRESS: as `gpn-hil console` this parser is a parent, and a default here would undo
    # the global `gpn-hil -v`.
    parser.add_argument(
        "-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="log at INFO"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return serve(args)


def serve(args: argparse.Namespace) -> int:
    """Run the console for parsed `build_parser` arguments until SIGINT or SIGTERM."""
    configure_logging(getattr(args, "verbose", False))
    if not 1 <= args.port <= 65535:
        print(f"error: --port must be 1…65535, got {args.port}", file=sys.stderr)
        return 2
    if not 0 <= args.nice <= MAX_NICE:
        print(f"error: --nice must be 0…{MAX_NICE}, got {args.nice}", file=sys.stderr)
        return 2
    lower_priority(args.nice)
    stop = stop_on_signals()
    from gpn_hil.console.app import Console

    try:
        session = open_client_session(args.connect, args.listen)
    except NoStackError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_NO_STACK
    with session:
        try:
            console = Console(session, args.host, args.port, args.view_rate)
        except (OSError, ValueError) as exc:  # the port is taken; a bad rate
            print(f"error: console not started: {exc}", file=sys.stderr)
            return 2
        with console:
            print(f"console ready at {console.url} (Ctrl-C stops it)", flush=True)
            wait_until_stopped(stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
