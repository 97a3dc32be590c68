"""The operator's side of the stack: ask for a throw and watch it happen, place obstacles.

    with open_session(connect=[endpoint]) as session:
        operator = Operator(session)
        operator.place_obstacles(ObstacleMap((wall,)))      # in the (emulated) world
        result = operator.throw([1.0, -0.8], tolerance=0.1, max_attempts=10, on_attempt=print)

`throw` publishes a `ThrowRequest` (`gpn_hil.interface.requests`), streams that request's
`Attempt`s to `on_attempt` as the planner reports them, and its obstacle evidence
(`EvidenceReport`: the regions the planner inferred from failures) to `on_evidence`, and returns
the planner's `RequestResult`, or one with status "error" if no planner answers within the
timeout; `evidence` then holds the request's last evidence report. `clear_evidence` empties the
regions a planner kept across requests (`keep_evidence=True`).

Neither sends into the void: `throw` first waits until a planner's request subscriber matches
(an "error" result saying so if none does within `ready_timeout_s`), and `place_obstacles` until
a subscriber of obstacle maps does, then until the arm driver holds the map (`ConnectionError`
if none matches, or the driver refuses or does not confirm it); `world` asks the driver what
its world holds. No pause is needed after opening
the session. A planner that goes away mid-request (its liveliness token planner/alive dropped:
the process ended, or its link to the router) ends the wait at once with an "error" result
saying so. Ctrl-C while `throw` waits cancels the request (planner/cancel) and returns the
planner's "cancelled" result; a second Ctrl-C stops waiting for it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable

import numpy as np

from gpn_hil.hil.stack import wait_for, wait_until_matched
from gpn_hil.interface import messages
from gpn_hil.interface.bus import declare_publisher
from gpn_hil.interface.requests import (
    Attempt,
    AttemptReport,
    CancelRequest,
    ClearEvidence,
    EvidenceReport,
    RequestError,
    RequestResult,
    RequestStatus,
    ThrowRequest,
)
from gpn_hil.motion.obstacles import ObstacleMap, ObstacleMapError

logger = logging.getLogger(__name__)
# After Ctrl-C, how long to wait for the planner's "cancelled": a throw in flight ends within the
# driver's watchdog window, then the tracker's verdict on it is not waited for.
CANCEL_WAIT_S = 15.0
# After the last attempt, how long to wait for the evidence that stands after it: the planner
# puts it before that attempt's report, so it has been sent; this covers callback scheduling
# and bounds the wait on a planner that sends none.
EVIDENCE_WAIT_S = 2.0


class Operator:
    """Throw requests and world changes over an open zenoh session.

    Args:
        session: an open zenoh session.
        ready_timeout_s: how long `throw` waits for a planner, and `place_obstacles` for a
            subscriber of obstacle maps, to be there at all.
    """

    def __init__(self, session, ready_timeout_s: float = 60.0) -> None:
        self.session = session
        self.ready_timeout_s = ready_timeout_s
        self._requests = declare_publisher(session, messages.REQUESTS_KEY)
        self._cancel = declare_publisher(session, messages.CANCEL_KEY)
        self._obstacles = declare_publisher(session, messages.OBSTACLES_KEY)
        self._clear = declare_publisher(session, messages.EVIDENCE_CLEAR_KEY)
        self.evidence: EvidenceReport | None = None
        self._events: queue.Queue = queue.Queue()
        self._planners_lock = threading.Lock()
        self._planners = 0  # planner liveliness tokens alive now
        self._presence = session.liveliness().declare_subscriber(
            messages.PLANNER_ALIVE_KEY, self._on_presence, history=True
        )
        self._waiting = 0  # calls of `throw` and `clear_evidence` reading `_events` now
        self._subscribers = [
            session.declare_subscriber(messages.ATTEMPTS_KEY, self._keep("attempt")),
            session.declare_subscriber(messages.RESULTS_KEY, self._keep("result")),
            session.declare_subscriber(messages.EVIDENCE_KEY, self._keep("evidence")),
        ]

    def _keep(self, kind: str) -> Callable:
        """A subscriber callback that queues its samples while someone waits for them (an idle
        operator, e.g. the console's, keeps nothing of other clients' requests)."""

        def keep(sample) -> None:
            with self._planners_lock:
                waiting = self._waiting > 0
            if waiting:
                self._events.put((kind, sample))

        return keep

    @contextlib.contextmanager
    def _reading(self):
        with self._planners_lock:
            self._waiting += 1
        try:
            yield
        finally:
            with self._planners_lock:
                self._waiting -= 1

    def _on_presence(self, sample) -> None:
        import zenoh

        with self._planners_lock:
            self._planners += 1 if sample.kind == zenoh.SampleKind.PUT else -1

    @property
    def planners(self) -> int:
        """How many planners hold their liveliness token now."""
        with self._planners_lock:
            return self._planners

    def cancel(self, request_id: str) -> None:
        """Ask the planner to stop serving `request_id` (its result then says "cancelled")."""
        self._cancel.put(CancelRequest(request_id).encode())

    def clear_evidence(self, timeout_s: float | None = None) -> bool:
        """Empty the obstacle evidence the planner kept across requests; True once it says it
        has (a request it is serving finishes first), False if no planner listens or answers
        within `timeout_s` (default `ready_timeout_s`)."""
        with self._reading():  # the replies are queued while this waits
            timeout_s = self.ready_timeout_s if timeout_s is None else timeout_s
            deadline = time.monotonic() + timeout_s
            if not wait_until_matched(self._clear, timeout=timeout_s):
                return False
            self._clear.put(ClearEvidence().encode())
            while time.monotonic() < deadline:
                message = self._next("", timeout=0.2)
                if isinstance(message, EvidenceReport) and not message.regions:
                    return True
            return False

    def place_obstacles(self, obstacles: ObstacleMap) -> None:
        """Set the world's obstacles (the emulator places them; the tracker's cameras see them),
        and return once the arm driver has placed them: its answer to a get on world/obstacles
        is this map.

        Raises:
            ConnectionError: nothing subscribes to obstacle maps within `ready_timeout_s`; the
                driver refused the map (a real arm, a box on the robot's base: its reason is in
                the message); or it did not confirm the map within `ready_timeout_s`.
        """
        if not wait_until_matched(self._obstacles, timeout=self.ready_timeout_s):
            raise ConnectionError(
                f"nothing subscribes to {messages.OBSTACLES_KEY} after "
                f"{self.ready_timeout_s:.0f} s (are gpn-hil-driver and gpn-hil-tracker up?)"
            )
        statuses: list = []  # the driver's, from before the put on: a refusal shows there

        def keep(sample) -> None:
            with contextlib.suppress(messages.MessageError):
                statuses.append(
                    messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus")
                )

        subscriber = self.session.declare_subscriber(messages.DRIVER_STATUS_KEY, keep)
        try:
            if not wait_for(lambda: statuses, self.ready_timeout_s):
                raise ConnectionError(f"no arm driver status on {messages.DRIVER_STATUS_KEY}")
            rejected, before = statuses[-1].rejected, statuses[-1].reason
            self._obstacles.put(json.dumps(obstacles.to_dict()).encode())

            def refusal() -> str | None:
                """The driver's reason for refusing this map, once its status shows one: a new
                refusal (count up) with a new reason about an obstacle map."""
                late = [
                    s
                    for s in statuses
                    if s.rejected > rejected and s.reason != before and "obstacle map" in s.reason
                ]
                return late[0].reason if late else None

            placed = wait_for(
                lambda: refusal() is not None or self.world() == obstacles,
                self.ready_timeout_s,
                every=0.1,
            )
        finally:
            subscriber.undeclare()
        if placed and self.world() == obstacles:
            return
        reason = refusal()
        if reason is not None:
            raise ConnectionError(f"the arm driver refused the obstacle map: {reason}")
        if not placed:
            raise ConnectionError(
                f"the arm driver did not confirm the obstacle map within "
                f"{self.ready_timeout_s:.0f} s"
            )

    def world(self) -> ObstacleMap | None:
        """The obstacles the arm driver has placed in its world (a get on world/obstacles);
        None if no driver answers (or its answer is not a map)."""
        for reply in self.session.get(messages.OBSTACLES_KEY, timeout=2.0):
            if reply.ok is None:
                continue
            try:
                return ObstacleMap.decode(reply.ok.payload.to_bytes(), messages.OBSTACLES_KEY)
            except ObstacleMapError as exc:
                logger.warning("dropped a world map: %s", exc)
        return None

    def throw(
        self,
        target: tuple[float, float] | list[float] | np.ndarray,
        tolerance: float = 0.1,
        max_attempts: int = 10,
        known_obstacles: ObstacleMap | None = None,
        adapt: bool = True,
        on_attempt: Callable[[Attempt], None] = lambda attempt: None,
        timeout_s: float = 600.0,
        seed: int | None = None,
        keep_evidence: bool = False,
        on_evidence: Callable[[EvidenceReport], None] = lambda evidence: None,
        on_sent: Callable[[ThrowRequest], None] = lambda request: None,
    ) -> tuple[RequestResult, list[Attempt]]:
        """Request a throw and follow it to the end: (result, attempts in order). The request's
        last `EvidenceReport` is in `self.evidence` afterwards (None if the planner sent none).
        `on_sent` gets the request once it is sent (its `request_id` is what `cancel` takes).

        Raises:
            RequestError: the request is outside the schema (`ThrowRequest.checked`), before
                anything is sent.
        """
        with self._reading():  # the replies are queued while this waits
            x, y = np.asarray(target, float)
            request = ThrowRequest(
                uuid.uuid4().hex[:12],
                (float(x), float(y)),
                tolerance,
                max_attempts,
                known_obstacles,
                adapt,
                seed,
                keep_evidence,
            ).checked()
            deadline = time.monotonic() + timeout_s
            attempts: list[Attempt] = []
            self.evidence = None

            def evidence(report: EvidenceReport) -> None:
                if self.evidence is None or report.attempt >= self.evidence.attempt:
                    self.evidence = report
                on_evidence(report)

            if not wait_until_matched(self._requests, timeout=min(self.ready_timeout_s, timeout_s)):
                reason = (
                    f"no planner subscribes to {messages.REQUESTS_KEY} after "
                    f"{min(self.ready_timeout_s, timeout_s):.0f} s (is gpn-hil-planner up?)"
                )
                return RequestResult(
                    request.request_id, RequestStatus.ERROR, reason=reason
                ), attempts
            self._requests.put(request.encode())
            on_sent(request)
            result: RequestResult | None = None
            seen_planner = self.planners > 0

            def follow(timeout: float) -> RequestResult | None:
                """Hand the next message on to its callback; the result, when it is the result."""
                message = self._next(request.request_id, timeout)
                if isinstance(message, Attempt):
                    attempts.append(message)
                    on_attempt(message)
                elif isinstance(message, EvidenceReport):
                    evidence(message)
                elif message is not None:
                    return message
                return None

            try:
                while result is None and time.monotonic() < deadline:
                    result = follow(0.2)
                    seen_planner = seen_planner or self.planners > 0
                    if result is None and seen_planner and self.planners == 0:
                        reason = (
                            "the planner went away mid-request (its liveliness token "
                            f"{messages.PLANNER_ALIVE_KEY} is gone: stopped, or cut off)"
                        )
                        result = RequestResult(
                            request.request_id, RequestStatus.ERROR, reason=reason
                        )
            except KeyboardInterrupt:
                logger.warning("Ctrl-C: cancelling request %s", request.request_id)
                self.cancel(request.request_id)
                deadline = time.monotonic() + CANCEL_WAIT_S
                while result is None and time.monotonic() < deadline:
                    result = follow(0.2)
                if result is None:
                    reason = f"cancelled; the planner did not confirm within {CANCEL_WAIT_S:.0f} s"
                    result = RequestResult(
                        request.request_id, RequestStatus.CANCELLED, reason=reason
                    )
            if result is None:
                reason = (
                    f"no result from a planner within {timeout_s:.0f} s (is gpn-hil-planner up?)"
                )
                return RequestResult(
                    request.request_id, RequestStatus.ERROR, reason=reason
                ), attempts
            # The planner puts each attempt before the result, and they arrive in that order, but
            # on two keys: their callbacks run on separate threads (zenoh-python's default), so the
            # result can overtake the last attempts here. Those have arrived; collect them (the
            # time is a hang guard, in case one was lost). The same for the evidence after the
            # last attempt, sent before it, for a shorter while.
            late = time.monotonic() + 30.0
            evidence_late = time.monotonic() + EVIDENCE_WAIT_S

            made = result.attempts

            def waiting() -> bool:
                if len(attempts) < made:
                    return time.monotonic() < late
                behind = self.evidence is None or self.evidence.attempt < made
                return made > 0 and behind and time.monotonic() < evidence_late

            while waiting():
                follow(0.1)  # a second result for this id cannot come: the planner sends one
            attempts.sort(key=lambda a: a.number)
            return result, attempts

    def _next(
        self, request_id: str, timeout: float
    ) -> Attempt | RequestResult | EvidenceReport | None:
        """The next message for `request_id`, or None (nothing within `timeout`, another
        request's, or undecodable: logged and dropped)."""
        try:
            kind, sample = self._events.get(timeout=timeout)
        except queue.Empty:
            return None
        payload = sample.payload.to_bytes()
        try:
            if kind == "attempt":
                report = AttemptReport.decode(payload)
                return report.attempt if report.request_id == request_id else None
            if kind == "evidence":
                found = EvidenceReport.decode(payload)
                return found if found.request_id == request_id else None
            result = RequestResult.decode(payload)
        except RequestError as exc:
            logger.warning("dropped a planner message: %s", exc)
            return None
        return result if result.request_id == request_id else None

    def close(self) -> None:
        for entity in (
            *self._subscribers,
            self._presence,
            self._requests,
            self._cancel,
            self._obstacles,
            self._clear,
        ):
            entity.undeclare()
