"""Bringing the three daemons (and a router) up as local processes: `gpn-hil up`, the demo and
the end-to-end tests all start the stack this way.

Every daemon is `python -m <module>` connected to one zenoh router on a loopback endpoint; each
prints a line containing "ready" when it serves. Leaving the `running` block (or Ctrl-C) sends
SIGINT, which every daemon handles by closing its zenoh session and exiting 0.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from gpn_hil.drivers import BACKENDS


def free_port() -> int:
    """A TCP port free on loopback now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class DaemonError(RuntimeError):
    """A daemon that did not come up, or did not exit cleanly; the message has its output."""


@dataclass
class Daemon:
    """A daemon started by `running`.

    Attributes:
        process: its process (stdout and stderr together on one text pipe).
        log: its output lines so far, newline stripped.
    """

    process: subprocess.Popen[str]
    log: list[str] = field(default_factory=list)

    @property
    def returncode(self) -> int | None:
        """The process's exit status; None while it runs."""
        return self.process.returncode

    def kill(self) -> None:
        """SIGKILL the process."""
        self.process.kill()


@contextlib.contextmanager
def running(
    module: str, *args: str, ready: str = "ready", timeout: float = 60.0, echo: bool = False
) -> Iterator[Daemon]:
    """`python -m module args…` for the duration of the block.

    Yields the `Daemon`; its output lines so far are in `.log`. Raises `DaemonError` if it exits
    or does not print `ready` within `timeout`, or does not exit 0 on SIGINT at the end.
    """
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    process = subprocess.Popen(
        [sys.executable, "-m", module, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    daemon = Daemon(process)
    seen = threading.Event()

    def pump() -> None:
        assert process.stdout is not None  # stdout=PIPE
        for line in process.stdout:
            line = line.rstrip("\n")
            daemon.log.append(line)
            if echo and "build time" not in line:
                print(f"[{module}] {line}", flush=True)
            if ready in line:
                seen.set()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout
    while not seen.is_set():
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            reader.join(timeout=5)
            raise DaemonError(f"{module} did not come up:\n" + "\n".join(daemon.log))
        time.sleep(0.05)
    try:
        yield daemon
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired as exc:
                process.kill()
                process.wait()
                raise DaemonError(f"{module} ignored SIGINT:\n" + "\n".join(daemon.log)) from exc
        reader.join(timeout=5)
    if process.returncode not in (0, -signal.SIGINT):
        raise DaemonError(f"{module} exited {process.returncode}:\n" + "\n".join(daemon.log))


@contextlib.contextmanager
def local_stack(
    endpoint: str | None = None,
    fast: bool = False,
    model: str | None = None,
    echo: bool = False,
    backend: str = "emulator",
) -> Iterator[str]:
    """Router, arm driver, tracker and planner on one loopback endpoint.

    With a real-arm `backend` (one of `gpn_hil.drivers.BACKENDS` with a wire robot) the driver
    talks to the pybullet Baxter impersonating that robot on its wire protocol
    (`robot_emulator.wire_robots`), in real time. Yields the endpoint clients connect to.

    Raises:
        ValueError: an unknown backend.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    driver_args = [*connect, "-v", "--backend", backend, *(["--fast"] if fast else [])]
    planner_args = [*connect, "-v", *(["--model", model] if model else [])]
    with contextlib.ExitStack() as stack:
        stack.enter_context(running("gpn_hil.interface.router", "--listen", endpoint, echo=echo))
        if BACKENDS[backend].wire_robot:
            stack.enter_context(
                running("robot_emulator.wire_robots", "--robot", backend, *connect, echo=echo)
            )
        stack.enter_context(running("gpn_hil.drivers.daemon", *driver_args, echo=echo))
        stack.enter_context(running("tracking.daemon", *connect, "-v", echo=echo))
        stack.enter_context(running("gpn_hil.hil.planner_daemon", *planner_args, echo=echo))
        yield endpoint


def wait_for(condition: Callable[[], object], timeout: float = 20.0, every: float = 0.05) -> bool:
    """Poll `condition()` until it is true or `timeout` passes; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(every)
    return bool(condition())
