"""What every daemon and long-running command does at start and on Ctrl-C, in one place."""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading
import time
from typing import Protocol

from gpn_hil.orphans import silence_output, take_supervisor, watch_parent

# How long a daemon that was asked to stop waits for zenoh to close its session.
CLOSE_TIMEOUT_S = 5.0


def configure_logging(verbose: bool) -> None:
    """INFO with -v, else WARNING; one format for every process of the stack."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so a daemon can close its zenoh session and exit 0
    (with eclipse-zenoh 1.10 an interpreter that exits with a session open hangs).

    A daemon started by a supervisor (`gpn_hil.hil.stack.running`) also sets it when the
    supervisor is gone (`gpn_hil.orphans`): a killed `gpn-hil up` or experiment leaves no
    daemon behind, and a driver so stopped stops its arm.
    """
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    supervisor = take_supervisor()
    if supervisor is not None:

        def supervisor_gone() -> None:
            silence_output()  # its pipe to the supervisor has no reader now
            stop.set()

        watch_parent(supervisor, supervisor_gone)
    return stop


# How often a process waiting to be stopped wakes to run a signal's handler.
STOP_POLL_S = 0.2


def wait_until_stopped(stop: threading.Event, timeout_s: float | None = None) -> bool:
    """Block until `stop` is set or `timeout_s` has passed (None: no limit); whether it was set.

    In short waits, not one: CPython runs a signal's Python handler on the main thread only,
    and a signal the kernel hands to another of the process's threads (zenoh's runtime starts
    a dozen) does not wake a main thread asleep in one lock wait (python/cpython#85300). A
    router asleep in `stop.wait()` was seen still running 20 s after its SIGINT on a loaded CI
    machine.
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        left = STOP_POLL_S if deadline is None else min(STOP_POLL_S, deadline - time.monotonic())
        if stop.wait(max(left, 0.0)):
            return True
        if deadline is not None and time.monotonic() >= deadline:
            return False


def freeze_startup_heap() -> None:
    """Collect once, then leave everything alive out of later collections (`gc.freeze`): call
    it when a daemon is ready to serve.

    What a daemon imports and builds at start (torch, numba, pybullet, the robot model) lives as
    long as the process, yet every full collection walked it: about 0.26 million objects in the
    planner, 100 ms each time (80 ms before numba). That set its request → first trajectory
    p99: one request in 60 took 120-170 ms where the rest took under 65, and none did once
    frozen (`python benchmarks/hil_latency.py --latencies-only`). Objects made later are
    collected as before.
    """
    gc.collect()
    gc.freeze()


class Closable(Protocol):
    def close(self) -> object: ...


def close_or_exit(session: Closable, timeout_s: float = CLOSE_TIMEOUT_S, code: int = 0) -> None:
    """Close `session`; if it has not closed within `timeout_s`, say so on stderr and end the
    process at once with exit status `code`.

    zenoh's close can block: for about 10 s, then a ZError, on a link losing packets
    (eclipse-zenoh/zenoh#2675), and for good in a router in zenoh's own CI (#1267). One CI run
    here saw the router, asked to stop with SIGINT, still running 20 s later. A daemon asked to
    stop must stop, and an interpreter that exits with a session open hangs (eclipse-zenoh
    1.10), so the process ends with `os._exit`.
    """
    closer = threading.Thread(target=session.close, name="zenoh-close", daemon=True)
    closer.start()
    closer.join(timeout_s)
    if closer.is_alive():
        print(
            f"warning: the zenoh session did not close within {timeout_s:g} s; exiting without it",
            file=sys.stderr,
            flush=True,
        )
        sys.stdout.flush()
        os._exit(code)
