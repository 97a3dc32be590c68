"""The planner daemon, `gpn-hil-planner`: throw requests in, attempts and results out.

It answers JSON requests on planner/requests (schema below) with the retry-until-hit loop of
`gpn_hil.planning.planner`: each attempt is sampled, filtered, retimed and sent to the arm driver
as a ThrowCommand on robot/right_arm/throw, kept alive by a 20 Hz heartbeat, and judged by the
tracker's final landing event for that throw. Every attempt goes out on planner/attempts as it
finishes, and one result per request on planner/results.

Request (version 1):

    {"version": 1, "request_id": "any string", "target": [x, y], "tolerance": 0.1,
     "max_attempts": 10, "obstacles": <obstacle map or null>, "adapt": true, "seed": null}

"obstacles" are the obstacles the planner knows (its fcl check avoids them); "seed" makes the
sampling repeatable.

A malformed request, or one for a target outside the model's landing area, gets a result with
"status": "error" and the reason; the daemon goes on. A driver that stops answering mid-throw
ends the request with "driver not responding" (no waiting forever); the next request tries
again.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import math
import queue
import sys
import threading
import time

import numpy as np

from gpn_hil.interface import messages
from gpn_hil.interface.arm_client import ArmClient
from gpn_hil.interface.bus import add_endpoint_arguments, open_session
from gpn_hil.interface.lifecycle import configure_logging, stop_on_signals

logger = logging.getLogger("gpn_hil.planning.planner")
REQUEST_VERSION = 1
# Trajectories go to the driver sampled every 5 ms (the release instant an exact sample); the
# driver interpolates to its control rate. Against 1 ms samples this moves the emulator's
# landing by 0.07 mm median, 0.18 mm max (20 repertoire throws), and cuts the message from
# 190 kB to 44 kB and its encoding from 10 ms to 2 ms.
COMMAND_PERIOD = 0.005


class RequestError(ValueError):
    """A request that cannot be served; the message says why."""


def parse_request(payload: bytes) -> dict:
    """A validated request dict (target as an array, obstacles as boxes).

    Raises:
        RequestError: not JSON, wrong version, or a field that is missing or out of range.
    """
    from gpn_hil.motion.obstacles import ObstacleMap, ObstacleMapError

    try:
        data = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise RequestError(f"not JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise RequestError("a request is a JSON object")
    if data.get("version") != REQUEST_VERSION:
        raise RequestError(f"unsupported request version {data.get('version')!r} (expected 1)")
    request_id = str(data.get("request_id", ""))
    try:
        target = np.asarray(data["target"], dtype=float)
        tolerance = float(data.get("tolerance", 0.1))
        max_attempts = int(data.get("max_attempts", 10))
        seed = None if data.get("seed") is None else int(data["seed"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RequestError(f"request {request_id!r}: bad or missing field ({exc})") from exc
    if target.shape != (2,) or not np.isfinite(target).all():
        raise RequestError(f"request {request_id!r}: target must be two finite numbers [x, y]")
    if not (0 < tolerance <= 5 and math.isfinite(tolerance)):
        raise RequestError(f"request {request_id!r}: tolerance must be in (0, 5] m")
    if not 1 <= max_attempts <= 100:
        raise RequestError(f"request {request_id!r}: max_attempts must be 1…100")
    boxes = ()
    if data.get("obstacles") is not None:
        try:
            boxes = tuple(ObstacleMap.from_dict(data["obstacles"], "request").obstacles)
        except (ValueError, ObstacleMapError) as exc:
            raise RequestError(f"request {request_id!r}: {exc}") from exc
    return {
        "request_id": request_id,
        "target": target,
        "tolerance": tolerance,
        "max_attempts": max_attempts,
        "obstacles": boxes,
        "adapt": bool(data.get("adapt", True)),
        "seed": seed,
    }


class PlannerDaemon:
    """The planner's bus side around `CandidatePlanner` and `RetryLoop`.

    Args:
        session: an open zenoh session.
        sampler: the generative model's sampler.
        candidates: policies sampled per round.
        landing_timeout_s: how long after the throw's end to wait for the tracker.
    """

    def __init__(
        self, session, sampler, candidates: int = 64, landing_timeout_s: float = 3.0
    ) -> None:
        from gpn_hil.planning.planner import CandidatePlanner
        from gpn_hil.robot.baxter import BaxterModel

        self.session = session
        self.sampler = sampler
        self.planner = CandidatePlanner(sampler, BaxterModel(), candidates=candidates)
        self.landing_timeout_s = landing_timeout_s
        self.inbox: queue.Queue = queue.Queue()
        self._lock = threading.Condition()
        self._landings: dict[int, object] = {}
        self._throw_id = int(time.time() * 10) % 2**30
        self.arm = ArmClient(session)
        self._attempts = session.declare_publisher(messages.ATTEMPTS_KEY)
        self._results = session.declare_publisher(messages.RESULTS_KEY)
        self._subscribers = [
            session.declare_subscriber(messages.REQUESTS_KEY, lambda s: self.inbox.put(s)),
            session.declare_subscriber(messages.LANDING_KEY, self._on_landing),
        ]

    # -- what the others say ------------------------------------------------------------------

    def _on_landing(self, sample) -> None:
        from gpn_hil.interface.landing import landing_from_msg

        try:
            msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/LandingEvent")
            event = landing_from_msg(msg)
        except messages.MessageError as exc:
            logger.warning("ignored landing event: %s", exc)
            return
        if event.final:
            with self._lock:
                self._landings[event.throw_id] = event
                self._lock.notify_all()

    # -- one attempt on the robot -------------------------------------------------------------

    def execute(self, number: int, plan) -> tuple[int, str, np.ndarray | None, str]:
        """Send a plan through the arm client and judge it (see `RetryLoop.execute`)."""
        from gpn_hil.interface.arm import COLLISION, STOPPED
        from gpn_hil.interface.arm_client import CommandRefusedError, DriverLostError
        from gpn_hil.interface.landing import BLOCKED as EVENT_BLOCKED
        from gpn_hil.interface.landing import LANDED
        from gpn_hil.planning.planner import (
            BLOCKED,
            DRIVER_LOST,
            MISS,
            NOT_OBSERVED,
            REFUSED,
            ROBOT_COLLISION,
        )
        from gpn_hil.planning.planner import STOPPED as ATTEMPT_STOPPED

        self._throw_id += 1
        throw_id = self._throw_id
        sent = dataclasses.replace(plan.throw, period=COMMAND_PERIOD)
        try:
            execution = self.arm.run(throw_id, sent.trajectory, sent.release_time)
        except DriverLostError as exc:
            return throw_id, DRIVER_LOST, None, str(exc)
        except CommandRefusedError as exc:
            return throw_id, REFUSED, None, str(exc)
        if execution.outcome == COLLISION:
            return throw_id, ROBOT_COLLISION, None, execution.reason
        if execution.outcome == STOPPED:
            return throw_id, ATTEMPT_STOPPED, None, execution.reason
        with self._lock:
            self._lock.wait_for(lambda: throw_id in self._landings, timeout=self.landing_timeout_s)
            event = self._landings.pop(throw_id, None)
        if event is None:
            return throw_id, NOT_OBSERVED, None, "no landing event from the tracker"
        if event.outcome == EVENT_BLOCKED:
            return throw_id, BLOCKED, event.point, f"stopped at {event.height:.2f} m height"
        if event.outcome == LANDED:
            return throw_id, MISS, event.point, ""
        return throw_id, NOT_OBSERVED, event.point, "the tracker lost the ball"

    # -- requests ------------------------------------------------------------------------------

    def _publish(self, publisher, data: dict) -> None:
        publisher.put(json.dumps({"version": REQUEST_VERSION, **data}).encode())

    def handle(self, payload: bytes) -> None:
        """Serve one request to its end."""
        from gpn_hil.planning.planner import RetryLoop

        try:
            request = parse_request(payload)
            conditions = request["target"][None]
            if self.sampler.is_extrapolation(conditions)[0]:
                raise RequestError(
                    f"request {request['request_id']!r}: target {request['target'].tolist()} "
                    "is outside the area the model was trained on (nothing there to sample)"
                )
        except RequestError as exc:
            logger.warning("%s", exc)
            request_id = ""
            with contextlib.suppress(ValueError, AttributeError, UnicodeDecodeError):
                request_id = str(json.loads(payload).get("request_id", ""))
            self._publish(
                self._results, {"request_id": request_id, "status": "error", "reason": str(exc)}
            )
            return
        loop = RetryLoop(
            self.planner,
            self.execute,
            request["target"],
            request["tolerance"],
            request["max_attempts"],
            request["obstacles"],
            request["adapt"],
            seed=request["seed"],
        )

        def report(attempt) -> None:
            logger.info("attempt %d: %s %s", attempt.number, attempt.outcome, attempt.reason)
            self._publish(
                self._attempts, {"request_id": request["request_id"], **attempt.to_dict()}
            )

        hit = loop.run(report)
        last = loop.attempts[-1] if loop.attempts else None
        self._publish(
            self._results,
            {
                "request_id": request["request_id"],
                "status": "hit" if hit else "miss",
                "attempts": len(loop.attempts),
                "hit_attempt": last.number if hit else None,
                "reason": ""
                if hit or last is None
                else f"{last.outcome}: {last.reason}".rstrip(": "),
            },
        )

    def poll(self, timeout: float = 0.1) -> None:
        try:
            sample = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return
        self.handle(sample.payload.to_bytes())


def build_parser() -> argparse.ArgumentParser:
    from gpn_hil import shipped

    parser = argparse.ArgumentParser(
        prog="gpn-hil-planner",
        description=(
            "Answer throw requests (planner/requests): sample the generative model, filter by "
            "predicted landing and python-fcl collision checks, retime with ruckig, send to the "
            "arm driver and retry with new samples until the tracker sees a hit."
        ),
    )
    parser.add_argument(
        "--model",
        default=str(shipped.FLOW),
        help="generative model checkpoint (default: the shipped flow model; the paper's GPN is "
        "gpn_hil/data/gpn.pt)",
    )
    parser.add_argument("--candidates", type=int, default=64, help="samples per round (64)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every attempt")
    add_endpoint_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `gpn-hil-planner`."""
    from gpn_hil.learning.generative.base import CheckpointError, load_sampler

    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    try:
        sampler = load_sampler(args.model)
    except CheckpointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with open_session(args.connect, args.listen) as session:
        daemon = PlannerDaemon(session, sampler, args.candidates)
        print(f"gpn-hil-planner ({sampler.meta['model']}): ready", flush=True)
        while not stop.is_set():
            try:
                daemon.poll()
            except Exception:  # a bug must not take the planner down mid-session
                logger.exception("internal error; the planner goes on")
    return 0


if __name__ == "__main__":
    sys.exit(main())
