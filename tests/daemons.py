"""Bringing real daemons up as subprocesses on loopback zenoh, for the end-to-end tests."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextlib.contextmanager
def running(module: str, *args: str, ready: str = "ready", timeout: float = 60.0) -> Iterator:
    """`python -m module args…` until the block ends (then SIGINT, as Ctrl-C would).

    Yields the Popen; its output so far is in `.log` (a list of lines). Fails if the daemon
    exits or does not print `ready` within `timeout`, or does not exit 0 on SIGINT.
    """
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    process = subprocess.Popen(
        [sys.executable, "-m", module, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    process.log = []
    seen = threading.Event()

    def pump() -> None:
        for line in process.stdout:
            process.log.append(line.rstrip("\n"))
            if ready in line:
                seen.set()

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout
    while not seen.is_set():
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            reader.join(timeout=5)
            raise AssertionError(f"{module} did not come up:\n" + "\n".join(process.log))
        time.sleep(0.05)
    try:
        yield process
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired as exc:
                process.kill()
                process.wait()
                raise AssertionError(
                    f"{module} ignored SIGINT:\n" + "\n".join(process.log)
                ) from exc
        reader.join(timeout=5)
    assert process.returncode == 0, f"{module} exited {process.returncode}:\n" + "\n".join(
        process.log
    )


def wait_for(condition, timeout: float = 20.0, every: float = 0.05) -> bool:
    """Poll `condition()` until it is true or `timeout` passes; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(every)
    return bool(condition())
