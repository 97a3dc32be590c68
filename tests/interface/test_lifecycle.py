"""What every daemon does at start and at its end: the heap it built is left out of later
collections; a SIGINT stops it whichever thread the kernel hands the signal to; a session that
will not close does not keep it from exiting."""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import sys
import time
import weakref
from pathlib import Path

import pytest

from gpn_hil.interface.lifecycle import freeze_startup_heap
from gpn_hil.orphans import SUPERVISOR_ENV, take_supervisor
from tests.processes import gone_within, killed_owner

# A process that closes a fake session whose close takes CLOSE_S, allowing TIMEOUT_S for it.
CLOSING = """
import time
from gpn_hil.interface.lifecycle import close_or_exit

class Session:
    def close(self):
        time.sleep({close_s})

close_or_exit(Session(), timeout_s={timeout_s}, code=0)
print("went on after the close")
"""


# A daemon's wait for its stop, with the one thing that decides which thread takes a SIGINT
# made certain: the main thread blocks it, so the kernel gives it to another thread (as it may
# give it to one of zenoh's), which runs only CPython's C-level handler.
WAITING = """
import signal, sys, threading
from gpn_hil.interface.lifecycle import stop_on_signals, wait_until_stopped

stop = stop_on_signals()
other = threading.Thread(target=threading.Event().wait, daemon=True)
other.start()  # it keeps SIGINT unblocked: a thread starts with its creator's mask
signal.pthread_sigmask(signal.SIG_BLOCK, {{signal.SIGINT}})
print("waiting", flush=True)
{wait}
print("stopped", flush=True)
"""


def waiting(wait: str) -> subprocess.Popen[str]:
    process = subprocess.Popen(
        [sys.executable, "-c", WAITING.format(wait=wait)], stdout=subprocess.PIPE, text=True
    )
    assert process.stdout is not None and process.stdout.readline() == "waiting\n"
    process.send_signal(signal.SIGINT)
    return process


def test_a_sigint_taken_by_another_thread_still_stops_the_wait() -> None:
    process = waiting("wait_until_stopped(stop)")
    out, _ = process.communicate(timeout=120)  # a hang guard: it stops in about 0.2 s
    assert process.returncode == 0 and out == "stopped\n", (process.returncode, out)


# Why the daemons poll: a plain `Event.wait()` in the same setup was not woken in many runs
# (python/cpython#85300), and a control test showed it, until one clean-clone CI run of stop 40
# saw it woken within 2 s: which thread takes the signal is the kernel's choice, so that
# control could not be made deterministic and is gone. The poll above stops either way.


class Node:
    """A reference cycle: only the cyclic collector frees it."""

    def __init__(self) -> None:
        self.me = self


def test_the_startup_heap_is_frozen_and_later_garbage_still_collected() -> None:
    before = Node()
    try:
        freeze_startup_heap()
        assert gc.get_freeze_count() > 0
        # What was alive at the freeze is never collected again, even once it is garbage...
        frozen = weakref.ref(before)
        del before
        gc.collect()
        assert frozen() is not None
        # ...and what is made after it still is.
        later = weakref.ref(Node())
        gc.collect()
        assert later() is None
    finally:
        gc.unfreeze()


def closing(close_s: float, timeout_s: float) -> subprocess.CompletedProcess[str]:
    script = CLOSING.format(close_s=close_s, timeout_s=timeout_s)
    return subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )


def test_a_session_that_will_not_close_ends_the_process_with_a_warning() -> None:
    # The close never ends within the test; the process ends at the timeout with status 0.
    done = closing(close_s=600, timeout_s=0.2)
    assert done.returncode == 0, done
    assert "did not close within 0.2 s" in done.stderr
    assert "went on" not in done.stdout


def test_a_session_that_closes_lets_the_process_go_on() -> None:
    done = closing(close_s=0, timeout_s=120)
    assert done.returncode == 0, done
    assert "went on after the close" in done.stdout and "did not close" not in done.stderr


# A daemon's stop-and-wait, reporting to a file.
STOPPING_DAEMON = """
from gpn_hil.interface.lifecycle import stop_on_signals, wait_until_stopped
stop = stop_on_signals()
print("waiting", flush=True)
wait_until_stopped(stop)
print("stopped", flush=True)
"""
# Its supervisor, which starts it as `gpn_hil.hil.stack.running` does (with the daemon's output
# in a file), prints its pid and waits to be killed.
SUPERVISING = """
import os, subprocess, sys, time
from gpn_hil.orphans import supervised_environment

with open({log!r}, "w") as log:
    child = subprocess.Popen(
        [sys.executable, "-c", {daemon!r}], stdout=log, env=supervised_environment(dict(os.environ))
    )
print(child.pid, flush=True)
time.sleep(600)
"""


def test_a_daemon_stops_when_its_supervisor_is_killed(tmp_path: Path) -> None:
    log = tmp_path / "daemon.log"
    script = SUPERVISING.format(log=str(log), daemon=STOPPING_DAEMON)
    supervisor = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert supervisor.stdout is not None
        daemon = int(supervisor.stdout.readline())
        deadline = time.monotonic() + 120  # a hang guard: the daemon starts in about a second
        while "waiting" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        supervisor.kill()  # SIGKILL: no handler, no cleanup, no SIGINT for the daemon
        supervisor.wait()
    assert gone_within(daemon, timeout_s=60), f"daemon {daemon} outlived its supervisor"
    # It stopped through its own stop event, as on SIGTERM, not by a signal or a crash.
    assert log.read_text() == "waiting\nstopped\n"


# The real router under `running`, whose supervisor is then killed before its SIGINT.
ROUTER_SUPERVISOR = """
import time
from gpn_hil.hil.stack import free_port, running

with running("gpn_hil.interface.router", "--listen", f"tcp/127.0.0.1:{free_port()}") as router:
    print(router.process.pid, flush=True)
    time.sleep(600)
"""


def test_a_daemon_the_stack_started_ends_with_its_supervisor() -> None:
    _, router = killed_owner(ROUTER_SUPERVISOR)
    assert gone_within(router, timeout_s=60), f"router {router} outlived its supervisor"


def test_a_bad_supervisor_variable_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(SUPERVISOR_ENV, "not-a-pid")
    with pytest.raises(ValueError, match="must be a process id, got 'not-a-pid'"):
        take_supervisor()


def test_the_supervisor_variable_is_taken_so_no_grandchild_inherits_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(SUPERVISOR_ENV, "4242")
    assert take_supervisor() == 4242
    assert SUPERVISOR_ENV not in os.environ
    assert take_supervisor() is None
