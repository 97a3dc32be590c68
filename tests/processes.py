"""Watching processes that are not this one's children (their reaper is init, not the test)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path


def _status(pid: int) -> list[str] | None:
    """The fields of /proc/`pid`/stat after the name (state, parent pid, ...); None if gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return None
    # "pid (name) state ppid ...": the name may hold spaces and parentheses.
    return stat.rsplit(")", 1)[1].split()


def is_running(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie waiting for its reaper."""
    fields = _status(pid)
    return fields is not None and fields[0] != "Z"


def parent_of(pid: int) -> int | None:
    """Process `pid`'s parent pid; None if it is gone."""
    fields = _status(pid)
    return None if fields is None else int(fields[1])


def gone_within(pid: int, timeout_s: float) -> bool:
    """Whether `pid` stops running within `timeout_s` (a hang guard, not a speed claim)."""
    deadline = time.monotonic() + timeout_s
    while is_running(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def reparented_within(pid: int, parent: int, timeout_s: float) -> bool:
    """Whether `pid` runs with a parent other than `parent` within `timeout_s` (a hang guard)."""
    deadline = time.monotonic() + timeout_s
    while parent_of(pid) == parent:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return is_running(pid)


def killed_owner(script: str) -> tuple[int, int]:
    """Run `python -c script`, which prints the pid of a process it started and waits; SIGKILL
    it once that process runs (no handler, no cleanup: as a killed `gpn-hil experiment`), and
    return the script's pid and the printed one."""
    owner = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert owner.stdout is not None
        child = int(owner.stdout.readline())
        assert is_running(child)
    finally:
        owner.kill()
        owner.wait()
    return owner.pid, child
