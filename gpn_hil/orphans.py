"""Child processes that end with the process that started them.

A process stopped by SIGKILL, or by a SIGTERM it has no handler for (`gpn-hil experiment all`
killed to restart it), runs no cleanup: the worker processes and daemons it started are
reparented and run on. Two emulator workers of a killed experiment were seen here at 8 % CPU
each, 70 minutes later, sharing the machine with the next run. So every child this project
starts watches its parent:

- a compute worker (`gpn_hil.compute.local`'s, which the benchmarks use too) exits at once,
  through `exit_with_parent` as its pool initializer;
- a daemon started by `gpn_hil.hil.stack.running` (the router, planner, driver, tracker,
  console under `gpn-hil up`, the demo, the experiments) is told its supervisor's pid in
  `SUPERVISOR_ENV`, and `gpn_hil.interface.lifecycle.stop_on_signals` stops it as on SIGTERM
  when that process is gone: the driver stops the arm, every session is closed.

Polling `os.getppid()` (Linux's PR_SET_PDEATHSIG would fire when the *thread* that started
the child ends, and is not portable): a child whose parent is gone has been reparented, so its
parent pid changes.
"""

from __future__ import annotations

import os
import stat
import threading
import time
from collections.abc import Callable
from typing import Any

# The environment variable that tells a daemon which process supervises it.
SUPERVISOR_ENV = "GPN_HIL_SUPERVISOR_PID"
# How often a child looks at its parent pid: how long it may take to notice its parent gone.
PARENT_POLL_S = 0.5


def watch_parent(parent_pid: int, on_gone: Callable[[], object]) -> None:
    """Call `on_gone()` once, on a daemon thread, when this process's parent is no longer
    `parent_pid` (at once if it already is not)."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        on_gone()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def silence_output() -> None:
    """Point this process's stdout and stderr at /dev/null where they are pipes (to a parent
    that is gone, every write would raise BrokenPipeError, and a daemon stopping, its warning
    that zenoh would not close say, must not fail on a print); files and terminals are kept."""
    sink = os.open(os.devnull, os.O_WRONLY)
    for stream in (1, 2):
        if stat.S_ISFIFO(os.fstat(stream).st_mode):
            os.dup2(sink, stream)
    os.close(sink)


def exit_with_parent(
    parent_pid: int,
    setup: Callable[..., object] | None = None,
    setup_args: tuple[Any, ...] = (),
) -> None:
    """A pool initializer: arrange for this worker to exit (status 1) once `parent_pid` is
    gone, then run `setup(*setup_args)`. Pass the pool's owner as `parent_pid` (`os.getpid()`
    where the pool is made): read in the worker, a parent that died first would look like its
    adopter."""
    watch_parent(parent_pid, lambda: os._exit(1))
    if setup is not None:
        setup(*setup_args)


def supervised_environment(environment: dict[str, str]) -> dict[str, str]:
    """`environment` for a daemon this process supervises: it stops when this process is gone."""
    return {**environment, SUPERVISOR_ENV: str(os.getpid())}


def take_supervisor() -> int | None:
    """The supervisor's pid this process was started with, removed from its environment so that
    processes it starts in turn do not inherit it (their parent is this one); None if there is
    none.

    Raises:
        ValueError: the variable is set but not a pid.
    """
    value = os.environ.pop(SUPERVISOR_ENV, None)
    if value is None:
        return None
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"{SUPERVISOR_ENV} must be a process id, got {value!r}")
    return int(value)
