"""A real arm's joint states as its driver sees them, and whether they can be trusted."""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from gpn_hil.interface.messages import MAX_FUTURE_S, stamp_problem


class JointFeed:
    """The latest joint state of the arm's 7 joints, and the reason it cannot be used.

    The robot's wire callback calls `update` with every joint-state message; the driver reads
    `latest()` and asks `fault()` before every command. A fault is: no state yet; none for
    `timeout_s` (the robot stopped publishing); NaN or infinite values; an arm joint missing;
    a name outside `expected` (when given); a state stamped more than `timeout_s` before this
    host's clock (stale: as old as silence allows) or more than `max_future_s` after it, or
    before the last good one. The last good state is kept through a fault.

    The stamps are the robot's clock, so this needs the two clocks synchronised to well within
    `timeout_s` (NTP, as Rethink's set-up of a Baxter and its workstation asks). Why the age
    matters: a velocity loop of gain K closed on states τ old, ẋ = −K·x(t − τ), is unstable
    once Kτ > π/2 (0.31 s at the Baxter driver's `velocity_gain` of 5 /s).

    Args:
        arm_joints: the robot's names of the 7 arm joints, in the planner's order
            (`gpn_hil.robot.config.RIGHT_ARM_JOINTS` order).
        timeout_s: how long the states may be silent, and how old one may be.
        expected: every name the robot may report (None: any, as long as the arm's are there).
        max_future_s: how far ahead of this host's clock a stamp may be.
    """

    def __init__(
        self,
        arm_joints: tuple[str, ...],
        timeout_s: float,
        expected: tuple[str, ...] | None = None,
        max_future_s: float = MAX_FUTURE_S,
    ) -> None:
        self.arm_joints = tuple(arm_joints)
        self.timeout_s = timeout_s
        self.max_future_s = max_future_s
        self.expected = None if expected is None else frozenset(expected)
        self._lock = threading.Lock()
        self._state: tuple[float, np.ndarray, np.ndarray] | None = None
        self._received: float | None = None  # monotonic
        self._problem: str | None = None
        self.messages = 0

    def update(self, stamp: float, names, positions, velocities) -> None:
        """One joint-state message: its stamp (s), names and values (velocities may be empty)."""
        names = list(names)
        problem = None
        missing = [n for n in self.arm_joints if n not in names]
        unexpected = sorted(set(names) - self.expected) if self.expected is not None else []
        if missing or unexpected:
            problem = (
                f"unexpected joint names in the robot's joint states: missing {missing}, "
                f"unknown {unexpected}"
            )
        elif len(positions) != len(names) or (len(velocities) not in (0, len(names))):
            problem = (
                f"joint states with {len(names)} names, {len(positions)} positions and "
                f"{len(velocities)} velocities"
            )
        else:
            index = [names.index(n) for n in self.arm_joints]
            q = np.asarray(positions, float)[index]
            qd = np.asarray(velocities, float)[index] if len(velocities) else np.zeros(7)
            if not (np.isfinite(q).all() and np.isfinite(qd).all() and math.isfinite(stamp)):
                problem = "the robot reports NaN or infinite joint states"
        with self._lock:  # the stamp is judged against the last good state it would replace
            if problem is None:
                problem = self._stamp_problem(stamp)
            self.messages += 1
            self._received = time.monotonic()
            self._problem = problem
            if problem is None:
                self._state = (stamp, q, qd)

    def _stamp_problem(self, stamp: float) -> str | None:
        """Why a state stamped `stamp` cannot be used (the lock held), or None."""
        previous = None if self._state is None else self._state[0]
        problem = stamp_problem(stamp, time.time(), self.timeout_s, self.max_future_s)
        if problem is not None:
            return f"the robot's joint states are {problem}"
        if previous is not None and stamp < previous:
            return (
                f"the robot's joint states went back in time: stamped {previous - stamp:.3f} s "
                "before the last good one"
            )
        return None

    def fault(self) -> str | None:
        """Why the states cannot be used now, or None."""
        with self._lock:
            if self._received is None:
                return "no joint states from the robot yet"
            silent = time.monotonic() - self._received
            if silent > self.timeout_s:
                return f"the robot's joint states stopped: none for {silent:.2f} s"
            return self._problem

    def latest(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(stamp s, positions (7,), velocities (7,)) of the last good state (NaN before one)."""
        with self._lock:
            if self._state is None:
                return math.nan, np.full(7, np.nan), np.zeros(7)
            stamp, q, qd = self._state
            return stamp, q.copy(), qd.copy()

    def wait(self, timeout_s: float) -> str | None:
        """Wait up to `timeout_s` for a usable state; the fault if there is none by then."""
        deadline = time.monotonic() + timeout_s
        while True:
            fault = self.fault()
            if fault is None or time.monotonic() > deadline:
                return fault
            time.sleep(0.01)
