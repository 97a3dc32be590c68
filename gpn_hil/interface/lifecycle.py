"""What every daemon and long-running command does at start and on Ctrl-C, in one place."""

from __future__ import annotations

import logging
import signal
import threading


def configure_logging(verbose: bool) -> None:
    """INFO with -v, else WARNING; one format for every process of the stack."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so a daemon can close its zenoh session and exit 0
    (with eclipse-zenoh 1.10 an interpreter that exits with a session open hangs)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop
