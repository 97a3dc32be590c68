"""Watching processes that are not this one's children (their reaper is init, not the test)."""

from __future__ import annotations

import time
from pathlib import Path


def is_running(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie waiting for its reaper."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    # "pid (name) state ...": the name may hold spaces and parentheses, the state follows the last.
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def gone_within(pid: int, timeout_s: float) -> bool:
    """Whether `pid` stops running within `timeout_s` (a hang guard, not a speed claim)."""
    deadline = time.monotonic() + timeout_s
    while is_running(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True
