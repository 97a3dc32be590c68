"""Which of this benchmark's processes use the cores: their CPU time, read from /proc (Linux),
and their CPU priority.

A stack started by `local_stack` runs each daemon as a child of the benchmark (`python -m
MODULE`); a browser runs as chromedriver's descendants. `CpuMeter` takes every descendant of
this process, labels it by the child it runs under (the child's module, or its program's name),
and says how much CPU time each label used between `start()` and `used()`, this process's own
(the timing client) included. `renice` sets a process tree's nice value, every thread. Used by
console_speed.py and wild_throws.py.
"""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path

PROC = Path("/proc")
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
# The label of this process's own CPU time (its threads: the timing client's session, ...).
OWN = "benchmark (this process)"


def _stat_fields(pid: int) -> list[str]:
    """The fields of /proc/PID/stat after the parenthesised command (state is the first)."""
    return (PROC / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()


def parents() -> dict[int, int]:
    """pid → parent pid of every process now running (those that end meanwhile left out)."""
    found = {}
    for entry in PROC.iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                found[int(entry.name)] = int(_stat_fields(int(entry.name))[1])
    return found


def descendants(root: int, tree: dict[int, int] | None = None) -> set[int]:
    """`root` and every process below it (`tree`: pid → parent, default `parents()`)."""
    tree = parents() if tree is None else tree
    found, grown = {root}, True
    while grown:
        below = {pid for pid, parent in tree.items() if parent in found} - found
        found |= below
        grown = bool(below)
    return found


def module_of(pid: int) -> str | None:
    """MODULE of a process started as `python -m MODULE …`, else None (or gone)."""
    try:
        argv = (PROC / str(pid) / "cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    if b"-m" not in argv[:-1]:
        return None
    return argv[argv.index(b"-m") + 1].decode(errors="replace")


def program_of(pid: int) -> str:
    """The file name of what `pid` runs ("chromedriver"); "?" once it is gone (or a zombie,
    whose command line is empty)."""
    try:
        program = (PROC / str(pid) / "cmdline").read_bytes().split(b"\0")[0]
    except OSError:
        return "?"
    return Path(program.decode(errors="replace")).name or "?"


def cpu_seconds(pid: int) -> float:
    """User + system CPU time the process `pid` has used, s (NaN once it is gone)."""
    try:
        fields = _stat_fields(pid)
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def labelled_descendants() -> dict[int, str]:
    """pid → label of every process below this one: the module (or program) of the child of
    this process it runs under."""
    tree = parents()
    labels = {}
    for child in (pid for pid, parent in tree.items() if parent == os.getpid()):
        label = module_of(child) or program_of(child)
        for pid in descendants(child, tree):
            labels[pid] = label
    return labels


def own_cpu_seconds() -> float:
    """User + system CPU time of this process (all its threads), s."""
    times = os.times()
    return times.user + times.system


class CpuMeter:
    """CPU time per label (`labelled_descendants`, plus `OWN`) between `start()` and `used()`.

    A process that starts in between counts from 0; one that ends in between is left out
    (its time is lost), so measure over a window in which the stack runs throughout.
    """

    def __init__(self) -> None:
        self._before: dict[int, float] = {}
        self._own = 0.0

    def start(self) -> None:
        self._before = {pid: cpu_seconds(pid) for pid in labelled_descendants()}
        self._own = own_cpu_seconds()

    def used(self) -> dict[str, float]:
        """label → CPU seconds since `start()`."""
        totals: dict[str, float] = {OWN: own_cpu_seconds() - self._own}
        for pid, label in labelled_descendants().items():
            now = cpu_seconds(pid)
            if not math.isnan(now):  # still running
                totals[label] = totals.get(label, 0.0) + now - self._before.get(pid, 0.0)
        return totals


def renice(root: int, nice: int) -> None:
    """Set the nice value of `root` and every process below it, each of their threads (Linux
    keeps one per thread; threads started later inherit their creator's). A negative value
    needs root or CAP_SYS_NICE: PermissionError otherwise. Lowering the priority skips what
    this user may not change (a helper running as another user)."""
    for pid in descendants(root):
        for task in (PROC / str(pid) / "task").glob("*"):
            try:
                os.setpriority(os.PRIO_PROCESS, int(task.name), nice)
            except (ProcessLookupError, FileNotFoundError, ValueError):
                continue  # ended meanwhile
            except PermissionError:
                if nice < 0:
                    raise
