"""The operator's side of the stack: ask for a throw and watch it happen, place obstacles.

    with open_session(connect=[endpoint]) as session:
        operator = Operator(session)
        operator.place_obstacles(ObstacleMap((wall,)))      # in the (emulated) world
        result = operator.throw([1.0, -0.8], tolerance=0.1, max_attempts=10, on_attempt=print)

`throw` publishes a version-1 request (`gpn_hil.hil.planner_daemon`), streams that request's
attempts to `on_attempt` as the planner reports them, and returns the planner's result, or a
result with status "error" if no planner answers within the timeout.
"""

from __future__ import annotations

import json
import queue
import time
import uuid
from collections.abc import Callable

import numpy as np

from gpn_hil.interface import messages
from gpn_hil.motion.obstacles import ObstacleMap


class Operator:
    """Throw requests and world changes over an open zenoh session."""

    def __init__(self, session) -> None:
        self.session = session
        self._events: queue.Queue = queue.Queue()
        self._subscribers = [
            session.declare_subscriber(
                messages.ATTEMPTS_KEY, lambda s: self._events.put(("attempt", s))
            ),
            session.declare_subscriber(
                messages.RESULTS_KEY, lambda s: self._events.put(("result", s))
            ),
        ]

    def place_obstacles(self, obstacles: ObstacleMap) -> None:
        """Set the world's obstacles (the emulator places them; the tracker's cameras see them)."""
        self.session.put(messages.OBSTACLES_KEY, json.dumps(obstacles.to_dict()).encode())

    def throw(
        self,
        target,
        tolerance: float = 0.1,
        max_attempts: int = 10,
        known_obstacles: ObstacleMap | None = None,
        adapt: bool = True,
        on_attempt: Callable[[dict], None] = lambda attempt: None,
        timeout_s: float = 600.0,
        seed: int | None = None,
    ) -> tuple[dict, list[dict]]:
        """Request a throw and follow it to the end: (result, attempts)."""
        request_id = uuid.uuid4().hex[:12]
        request = {
            "version": 1,
            "request_id": request_id,
            "target": np.asarray(target, float).tolist(),
            "tolerance": tolerance,
            "max_attempts": max_attempts,
            "obstacles": None if known_obstacles is None else known_obstacles.to_dict(),
            "adapt": adapt,
            "seed": seed,
        }
        self.session.put(messages.REQUESTS_KEY, json.dumps(request).encode())
        attempts: list[dict] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                kind, sample = self._events.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                data = json.loads(sample.payload.to_bytes())
            except ValueError:
                continue
            if data.get("request_id") != request_id:
                continue
            if kind == "attempt":
                attempts.append(data)
                on_attempt(data)
            else:
                result = data
                break
        else:
            return {
                "request_id": request_id,
                "status": "error",
                "reason": f"no result from a planner within {timeout_s:.0f} s (is gpn-hil-planner "
                "up?)",
            }, attempts
        # Attempts and results travel on different keys, so the result can overtake the last
        # attempts; collect those still on their way.
        late = time.monotonic() + 2.0
        while len(attempts) < result.get("attempts", 0) and time.monotonic() < late:
            try:
                kind, sample = self._events.get(timeout=0.1)
            except queue.Empty:
                continue
            data = json.loads(sample.payload.to_bytes())
            if kind == "attempt" and data.get("request_id") == request_id:
                attempts.append(data)
                on_attempt(data)
        attempts.sort(key=lambda a: a["number"])
        return result, attempts

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
