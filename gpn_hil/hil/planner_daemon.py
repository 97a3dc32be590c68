"""The planner daemon, `gpn-hil-planner`: throw requests in, attempts and results out.

It answers JSON requests on planner/requests (schema below) with the retry-until-hit loop of
`gpn_hil.planning.planner`: each attempt is sampled, filtered, retimed and sent to the arm driver
as a ThrowCommand on robot/right_arm/throw, kept alive by a 20 Hz heartbeat, and judged by the
tracker's first final landing event for that throw. Every attempt goes out on planner/attempts as it
finishes, and one result per request on planner/results.

Request (version 1):

    {"version": 1, "request_id": "any string", "target": [x, y], "tolerance": 0.1,
     "max_attempts": 10, "obstacles": <obstacle map or null>, "adapt": true, "seed": null,
     "keep_evidence": false}

The messages, their fields, types and ranges are `gpn_hil.interface.requests` (`ThrowRequest`,
`AttemptReport`, `RequestResult`); "obstacles" are the obstacles the planner knows (its fcl
check avoids them); "seed" makes the sampling repeatable.

Every blocked ball and robot collision becomes an inferred obstacle region
(`gpn_hil.planning.evidence`) that the request's later candidates are kept out of. Before each
attempt's report the regions as they stand go out on planner/evidence (`EvidenceReport`: an
obstacle map of the regions, what each was inferred from and how many candidates it excluded).
They are the request's own unless it says "keep_evidence": then it starts from, and adds to,
the regions earlier such requests left in this daemon, until a `ClearEvidence` on
planner/evidence/clear empties them (answered with an empty report, request_id ""). A clear that
comes while a request is served takes effect after it.

A malformed request, one for a target outside the model's landing area, or one whose τ the
planner's aim cannot meet (a target at the pedestal, where it aims beside it: `RetryLoop.run`),
gets a result with "status": "error" and the reason; the daemon goes on. A driver that stops
answering mid-throw ends the request with "driver not responding" (no waiting forever); the
next request tries again. Every request gets exactly one result, even when the planner fails
inside ("error", "internal error: ...").

A `CancelRequest` on planner/cancel ends its request: no further attempt, and a throw in flight
loses its heartbeat, so the driver's watchdog holds the arm within 0.25 s; the result says
"cancelled". While it runs the daemon holds the liveliness token planner/alive, which clients
watch to notice a planner that went away.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import logging
import queue
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import zenoh

from gpn_hil.hil.arm_commands import ArmCommands
from gpn_hil.interface import messages
from gpn_hil.interface.arm import ExecutionOutcome, starts_away_from_the_arm
from gpn_hil.interface.arm_client import ArmClient, CommandRefusedError, DriverLostError
from gpn_hil.interface.bus import (
    DAEMON_LEASE_S,
    add_endpoint_arguments,
    declare_exact_subscriber,
    declare_publisher,
    open_session,
)
from gpn_hil.interface.landing import LandingEvent, LandingOutcome, landing_from_msg
from gpn_hil.interface.lifecycle import configure_logging, freeze_startup_heap, stop_on_signals
from gpn_hil.interface.requests import (
    Attempt,
    AttemptOutcome,
    AttemptReport,
    CancelRequest,
    ClearEvidence,
    RequestError,
    RequestResult,
    RequestStatus,
    ThrowRequest,
    request_id_of,
)
from gpn_hil.planning.evidence import Evidence
from gpn_hil.planning.planner import CandidatePlanner, ExecutionDetail, Plan, RetryLoop
from gpn_hil.robot.baxter import BaxterModel

if TYPE_CHECKING:
    import zenoh

    from gpn_hil.learning.generative.base import PolicySampler
    from gpn_hil.motion.retiming import RetimedThrow

logger = logging.getLogger(__name__)
# Trajectories go to the driver sampled every 5 ms (the release instant an exact sample); the
# driver interpolates to its control rate. Against 1 ms samples this moves the emulator's
# landing by 0.07 mm median, 0.18 mm max (20 repertoire throws), and cuts the message from
# 190 kB to 44 kB and its encoding from 10 ms to 2 ms.
COMMAND_PERIOD = 0.005
# A flow model's integration steps per sample in the live planner, against the shipped
# checkpoint's 16: sampling 64 candidates takes a quarter of the time (python
# benchmarks/refine_speed.py prints both), which issue #15's request latency needs. Refined,
# the candidates are as good: retimed, fcl-free and on target 86.0 % and 87.2 % of them at
# seeds 0 and 1 against 86.0 % and 86.4 % at 16 steps, diversity 0.282 m against 0.275 m
# (python benchmarks/gpn_feasibility.py --refine --sample-steps 4 --seed S). Behind the demo's
# unknown wall a hit took a mean 1.75 attempts over 60 seeds against 1.57 at 16 steps, median
# 1 and at most 4 either way (python benchmarks/unknown_wall.py --seeds 60 --planners refined
# [--sample-steps 16]): a difference within the noise of 60 seeds (about 0.15 attempts), but
# the one cost seen.
LIVE_FLOW_STEPS = 4


class PlannerDaemon:
    """The planner's bus side around `CandidatePlanner` and `RetryLoop`.

    Args:
        session: an open zenoh session.
        sampler: the generative model's sampler.
        candidates: policies sampled per round.
        landing_timeout_s: how long after the throw's end to wait for the tracker's final
            landing event. It only bounds the wait when the tracker never reports (an event
            that comes ends it at once), so it is generous: on a busy 2-core host the
            emulated cameras took longer than 3 s to finish a throw.
        refine: refine the sampled candidates onto the target and clear of the known obstacles
            (`CandidatePlanner`'s `refine`).
        home_when_away: where the driver refuses a throw because the arm stands away from the
            start pose (a throw stopped by the watchdog or an e-stop leaves a real arm where it
            stopped; a drive home may end short), home the arm (`ArmCommands.home`, the
            driver's own jerk-limited move, which only an idle driver makes) and send the throw
            once more; the attempt's reason says so. After a homing the driver ran to its end
            without the arm arriving (`ArmCommandOutcome.ended_short`), the planner homes the
            arm no more (an arm that does not follow its moves is not moved again and again)
            until a throw is accepted, i.e. until the operator has brought it back (`gpn-hil
            home`): the attempts are refused as the driver refuses them, with that homing's
            message. A homing refused, stopped by the e-stop or unanswered is tried again by
            the next attempt that needs it. False: the attempt is refused, and every later one too
            until the operator homes the arm.
        home_timeout_s: how long that homing may take.
        robust: of the refined candidates on the target, send first the one whose landing
            moves least when the joints are off their commanded speeds at release
            (`CandidatePlanner`'s `robust`): for an arm in POSITION mode.
    """

    def __init__(
        self,
        session: zenoh.Session,
        sampler: PolicySampler,
        candidates: int = 64,
        landing_timeout_s: float = 10.0,
        refine: bool = True,
        home_when_away: bool = True,
        home_timeout_s: float = 60.0,
        robust: bool = False,
    ) -> None:
        self.session = session
        self.sampler = sampler
        self.planner = CandidatePlanner(
            sampler, BaxterModel(), candidates=candidates, refine=refine, robust=robust
        )
        self.landing_timeout_s = landing_timeout_s
        self.inbox: queue.Queue = queue.Queue()
        self._lock = threading.Condition()
        # The first final landing event of the throw in flight (`_throw_id`, bumped under
        # `_lock` before the throw is sent), until it is judged (`_judged_throw`); the landing
        # callback reads both from zenoh's thread.
        self._landings: dict[int, LandingEvent] = {}
        self._judged_throw: int | None = None
        self._throw_id = int(time.time() * 10) % 2**30
        self.arm = ArmClient(session)
        self.home_timeout_s = home_timeout_s
        self._arm_commands = ArmCommands(session) if home_when_away else None
        self._homing_failure = ""  # why the last homing failed, until a throw is accepted
        self._attempts = declare_publisher(session, messages.ATTEMPTS_KEY)
        self._results = declare_publisher(session, messages.RESULTS_KEY)
        self._evidence = declare_publisher(session, messages.EVIDENCE_KEY)
        # The regions requests with keep_evidence share; only the serving thread touches them.
        self.kept = Evidence(self.planner.model)
        # Ids cancelled before or while they are served (bounded: old ones are forgotten).
        self._cancelled: collections.deque[str] = collections.deque(maxlen=1000)
        self._serving = ""
        self._abort = threading.Event()
        self._subscribers = [
            declare_exact_subscriber(
                session, messages.REQUESTS_KEY, lambda s: self.inbox.put(s), self._ignore
            ),
            declare_exact_subscriber(session, messages.CANCEL_KEY, self._on_cancel, self._ignore),
            # Into the request queue: a clear never changes regions a request is using.
            declare_exact_subscriber(
                session, messages.EVIDENCE_CLEAR_KEY, lambda s: self.inbox.put(s), self._ignore
            ),
            declare_exact_subscriber(session, messages.LANDING_KEY, self._on_landing, self._ignore),
        ]
        self._alive = session.liveliness().declare_token(messages.PLANNER_ALIVE_KEY)

    def warm_up(self) -> None:
        """Plan once for a target in the model's area, and forget it: a fresh process's first
        plan pays one-off costs (torch's first calls, the fcl checker without obstacles), and
        without this the operator's first request paid them: 41–48 ms where the next took
        15–20 (the first entries of `python benchmarks/hil_latency.py --latencies-only`
        before this existed)."""
        self.planner.warm_up(self.sampler.area.central_point())

    # -- what the others say ------------------------------------------------------------------

    @staticmethod
    def _ignore(reason: str) -> None:
        logger.warning("%s", reason)

    def _on_cancel(self, sample: zenoh.Sample) -> None:
        try:
            cancel = CancelRequest.decode(sample.payload.to_bytes())
        except RequestError as exc:
            logger.warning("ignored cancel: %s", exc)
            return
        with self._lock:
            self._cancelled.append(cancel.request_id)
            if cancel.request_id == self._serving:
                self._abort.set()
        logger.warning("cancel for request %r", cancel.request_id)

    def is_cancelled(self, request_id: str) -> bool:
        """Whether a cancel for `request_id` has arrived that no serving of it has ended with
        yet (a cancel is for one serving of its id)."""
        with self._lock:
            return request_id in self._cancelled

    def _on_landing(self, sample: zenoh.Sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/LandingEvent")
            event = landing_from_msg(msg)
        except messages.MessageError as exc:
            logger.warning("ignored landing event: %s", exc)
            return
        if not event.final:
            return
        with self._lock:
            # The first final event of the throw in flight is its outcome. A later one is the
            # tracker seeing the ball again after it landed (rolling on, taken for a flight:
            # 2.5-3.3 m away through the Baxter wire, where the arm's own end came 2.2-3.3 s
            # after the landing), and one for an earlier throw comes too late to be judged.
            in_flight = event.throw_id == self._throw_id
            if (
                not in_flight
                or event.throw_id in self._landings
                or event.throw_id == self._judged_throw
            ):
                logger.info(
                    "ignored a final landing event for throw %d (%s): %s",
                    event.throw_id,
                    event.outcome,
                    "its first final event is in" if in_flight else "not the throw in flight",
                )
                return
            self._landings[event.throw_id] = event
            self._lock.notify_all()

    # -- one attempt on the robot -------------------------------------------------------------

    def execute(self, number: int, plan: Plan) -> ExecutionDetail:
        """Send a plan through the arm client and judge it (see `RetryLoop.execute`)."""
        with self._lock:
            self._throw_id += 1
            throw_id = self._throw_id
        times = plan.times
        logger.info(
            "attempt %d planned: sampling %.1f ms, refining %.1f ms, checking %.1f ms "
            "(%d candidates refused)",
            number,
            1e3 * times.sampling,
            1e3 * times.refining,
            1e3 * times.checking,
            plan.refused,
        )
        sent = dataclasses.replace(plan.throw, period=COMMAND_PERIOD)
        if self._abort.is_set():  # cancelled while this attempt was being planned
            reason = "cancelled by the operator before the throw was sent"
            return ExecutionDetail(0, AttemptOutcome.STOPPED, None, reason)
        try:
            throw_id, execution, homed = self._run(throw_id, sent)
        except DriverLostError as exc:
            return ExecutionDetail(throw_id, AttemptOutcome.DRIVER_LOST, None, str(exc))
        except CommandRefusedError as exc:
            if self._abort.is_set():  # cancelled while the arm was homed
                reason = f"cancelled by the operator ({exc})"
                return ExecutionDetail(throw_id, AttemptOutcome.STOPPED, None, reason)
            return ExecutionDetail(throw_id, AttemptOutcome.REFUSED, None, str(exc))
        detail = self._judged(throw_id, execution)
        if homed:
            # After the reason, which the evidence searches for a link, a time or a height.
            reason = f"{detail.reason}; {homed}" if detail.reason else homed
            detail = detail._replace(reason=reason)
        return detail

    def _run(self, throw_id: int, sent: RetimedThrow) -> tuple[int, Any, str]:
        """Run `sent` on the arm as `throw_id`. Where the driver refuses it because the arm
        stands away from the start pose, home the arm and send it once more, as a new throw.

        Returns:
            the throw id that ran, its execution, and what was done first ("" or "homed the
            arm first (<the refusal>)").

        Raises:
            DriverLostError, CommandRefusedError: as `ArmClient.run`; the latter also when the
            homing fails (with its message) or the resent throw is refused.
        """
        try:
            execution = self.arm.run(
                throw_id, sent.trajectory, sent.release_time, abort=self._abort
            )
            self._homing_failure = ""  # the arm was where the throw starts
            return throw_id, execution, ""
        except CommandRefusedError as exc:
            refusal = str(exc)
            if (
                self._arm_commands is None
                or not starts_away_from_the_arm(refusal)
                or self._abort.is_set()
            ):
                raise
            if self._homing_failure:
                raise CommandRefusedError(
                    f"{refusal}; not homing the arm again, the last homing failed "
                    f"({self._homing_failure}): home it with gpn-hil home once it is checked"
                ) from exc
        logger.warning("%s: homing the arm, then sending the throw again", refusal)
        homing = self._arm_commands.home(self.home_timeout_s)
        if not homing.confirmed:
            if homing.ended_short:  # the arm did not follow: do not move it again unchecked
                self._homing_failure = homing.message
            raise CommandRefusedError(f"{refusal}; homing the arm failed: {homing.message}")
        with self._lock:
            self._throw_id += 1
            throw_id = self._throw_id
        execution = self.arm.run(throw_id, sent.trajectory, sent.release_time, abort=self._abort)
        self._homing_failure = ""
        return throw_id, execution, f"homed the arm first ({refusal})"

    def _judged(self, throw_id: int, execution: Any) -> ExecutionDetail:
        """The attempt's outcome from the driver's execution and the tracker's landing event."""
        if execution.outcome == ExecutionOutcome.COLLISION:
            # The reason is the driver's ("robot-obstacle: robot/<link> touched ... at <t> s"):
            # the evidence reads the link and time from it, and checks both.
            return ExecutionDetail(throw_id, AttemptOutcome.ROBOT_COLLISION, None, execution.reason)
        if execution.outcome == ExecutionOutcome.STOPPED:
            reason = execution.reason
            if self._abort.is_set():
                reason = f"cancelled by the operator ({reason})"
            return ExecutionDetail(throw_id, AttemptOutcome.STOPPED, None, reason)
        with self._lock:
            self._lock.wait_for(lambda: throw_id in self._landings, timeout=self.landing_timeout_s)
            event = self._landings.pop(throw_id, None)
            self._judged_throw = throw_id
        if event is None:
            return ExecutionDetail(
                throw_id, AttemptOutcome.NOT_OBSERVED, None, "no landing event from the tracker"
            )
        if event.outcome == LandingOutcome.BLOCKED:
            # Height and uncertainty as the tracker sent them: the evidence refuses ones that
            # are not finite or out of range (the message decoder checks only the point).
            height = event.height
            shown = f"{height:.2f}" if height is not None and np.isfinite(height) else "?"
            return ExecutionDetail(
                throw_id,
                AttemptOutcome.BALL_BLOCKED,
                event.point,
                f"stopped at {shown} m height",
                height,
                event.uncertainty_m,
            )
        if event.outcome == LandingOutcome.LANDED:
            return ExecutionDetail(throw_id, AttemptOutcome.MISS, event.point, "")
        return ExecutionDetail(
            throw_id, AttemptOutcome.NOT_OBSERVED, event.point, "the tracker lost the ball"
        )

    # -- requests ------------------------------------------------------------------------------

    def handle(self, payload: bytes) -> None:
        """Serve one request to its end; every request gets exactly one result."""
        try:
            request = ThrowRequest.decode(payload)
            target = np.asarray(request.target)
            if self.sampler.is_extrapolation(target[None])[0]:
                raise RequestError(
                    f"request {request.request_id!r}: target {list(request.target)} is outside "
                    "the area the model was trained on (nothing there to sample); it covers "
                    + self.sampler.area.describe(target)
                )
            points = self.planner.touchdown_points
            aim = points.aim(target)
            beside = float(np.linalg.norm(aim - target))
            if beside > request.tolerance:
                # Every attempt would land there and miss: the loop plans for that point.
                raise RequestError(
                    f"request {request.request_id!r}: the planner aims no throw within τ = "
                    f"{request.tolerance:g} m of {list(request.target)}: a ball touching down "
                    f"there touches the robot's pedestal, so it aims at "
                    f"({aim[0]:.3f}, {aim[1]:.3f}), {points.clearance * 100:g} cm clear of the "
                    f"pedestal and {beside * 100:.1f} cm from the target (ask for τ ≥ "
                    f"{beside:.3f} m)"
                )
        except Exception as exc:  # RequestError, or a bug: either way the request is answered
            if not isinstance(exc, RequestError):
                logger.exception("internal error reading a request")
                exc = RequestError(f"internal error reading the request: {exc}")
            logger.warning("%s", exc)
            refusal = RequestResult(request_id_of(payload), RequestStatus.ERROR, reason=str(exc))
            self._results.put(refusal.encode())
            return
        with self._lock:
            self._serving = request.request_id
            self._abort.clear()
        try:
            result = self.serve(request)
        except Exception as exc:  # a bug must not leave an operator waiting for an answer
            logger.exception("request %r: internal error", request.request_id)
            result = RequestResult(
                request.request_id, RequestStatus.ERROR, reason=f"internal error: {exc}"
            )
        finally:
            with self._lock:
                self._serving = ""
                # A cancel is for one serving of its id: a later request that reuses the id
                # is not cancelled by it.
                while request.request_id in self._cancelled:
                    self._cancelled.remove(request.request_id)
        self._results.put(result.encode())

    def serve(self, request: ThrowRequest) -> RequestResult:
        """Run the retry loop for a decoded request; its result."""
        evidence = self.kept if request.keep_evidence else Evidence(self.planner.model)
        loop = RetryLoop(
            self.planner,
            self.execute,
            np.asarray(request.target),
            request.tolerance,
            request.max_attempts,
            () if request.obstacles is None else tuple(request.obstacles.obstacles),
            request.adapt,
            seed=request.seed,
            cancelled=lambda: self.is_cancelled(request.request_id),
            evidence=evidence,
            request_id=request.request_id,
        )
        if len(evidence) or evidence.notes:
            self._evidence.put(
                evidence.report(request.request_id, 0, request.keep_evidence).encode()
            )

        def report(attempt: Attempt) -> None:
            logger.info("attempt %d: %s %s", attempt.number, attempt.outcome, attempt.reason)
            # Before the attempt: an operator that has the last attempt has had the evidence.
            found = evidence.report(request.request_id, attempt.number, request.keep_evidence)
            self._evidence.put(found.encode())
            self._attempts.put(AttemptReport(request.request_id, attempt).encode())

        hit = loop.run(report)
        last = loop.attempts[-1] if loop.attempts else None
        if not hit and self.is_cancelled(request.request_id):
            return RequestResult(
                request.request_id,
                RequestStatus.CANCELLED,
                len(loop.attempts),
                reason="cancelled by the operator",
            )
        return RequestResult(
            request.request_id,
            RequestStatus.HIT if hit else RequestStatus.MISS,
            len(loop.attempts),
            last.number if hit and last is not None else None,
            "" if hit or last is None else f"{last.outcome}: {last.reason}".rstrip(": "),
        )

    def clear_evidence(self, payload: bytes) -> None:
        """Empty the kept regions for a valid `ClearEvidence`, and say so on planner/evidence."""
        try:
            ClearEvidence.decode(payload)
        except RequestError as exc:
            logger.warning("ignored evidence clear: %s", exc)
            return
        logger.warning("kept obstacle evidence cleared (%d regions)", len(self.kept))
        self.kept.clear()
        self._evidence.put(self.kept.report("", 0, kept=True).encode())

    def poll(self, timeout: float = 0.1) -> None:
        try:
            sample = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return
        if str(sample.key_expr) == messages.EVIDENCE_CLEAR_KEY:
            self.clear_evidence(sample.payload.to_bytes())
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
        default=str(shipped.PLANNER_MODEL),
        help="generative model checkpoint (default: gpn_hil/data/gpn_feasible.pt, the "
        "experiments' GPN, trained through the landing projection and kept feasible: the best "
        "measured; the flow model is gpn_hil/data/flow.pt, the paper's GPN gpn_hil/data/gpn.pt)",
    )
    parser.add_argument("--candidates", type=int, default=64, help="samples per round (64)")
    parser.add_argument(
        "--sample-steps",
        type=int,
        default=None,
        help=f"a flow model's integration steps per sample (default {LIVE_FLOW_STEPS}: refined, as "
        "good as the checkpoint's 16 in a quarter of the time; not for other models)",
    )
    parser.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="refine the sampled candidates onto the target and clear of the known obstacles "
        "(gpn_hil.planning.refine; ruckig and python-fcl still check every one); --no-refine "
        "sends the model's candidates as sampled (default: refine)",
    )
    parser.add_argument(
        "--home-when-away",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="where the driver refuses a throw because the arm stands away from the start pose "
        "(a throw stopped by the watchdog or an e-stop), home the arm and send the throw once "
        "more, saying so in the attempt (the home move runs to its end; only the e-stop stops "
        "it); --no-home-when-away refuses the attempt and leaves homing to the operator "
        "(gpn-hil home) (default: home)",
    )
    parser.add_argument(
        "--robust",
        action="store_true",
        help="of the refined candidates on the target, send first the throw whose landing moves "
        "least when the joints are off their commanded speeds at release, instead of the one the "
        "refiner changed least: for an arm that infers its joint velocities from position "
        "commands (Baxter in POSITION mode); the throws to one target then look more alike "
        "(docs/real_arms.md has both measured); needs --refine",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every attempt")
    add_endpoint_arguments(parser)
    return parser


def load_live_sampler(path: str, sample_steps: int | None = None) -> PolicySampler:
    """The planner's sampler for the checkpoint at `path`: a flow model integrates
    `sample_steps` steps per sample (None: `LIVE_FLOW_STEPS`), any other takes none.

    Raises:
        CheckpointError: see `load_checkpoint`.
        ValueError: `sample_steps` for a model that is not a flow, or below 1.
    """
    from gpn_hil.learning.generative import load_sampler
    from gpn_hil.learning.generative.flow import FlowSampler

    sampler = load_sampler(path, sample_steps=sample_steps)
    if sample_steps is None and isinstance(sampler, FlowSampler):
        sampler.sample_steps = LIVE_FLOW_STEPS
    return sampler


def another_planner_is_live(session: zenoh.Session) -> bool:
    """Whether another planner's liveliness token (`messages.PLANNER_ALIVE_KEY`) is live where
    `session` is connected: a liveliness query, answered from what the router knows. Two
    planners starting at the same instant can both miss each other."""
    replies = session.liveliness().get(messages.PLANNER_ALIVE_KEY, timeout=2.0)
    return any(reply.ok is not None for reply in replies)


def main(argv: list[str] | None = None) -> int:
    """Entry point of `gpn-hil-planner`."""
    from gpn_hil.learning.generative.base import CheckpointError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.robust and not args.refine:
        parser.error("--robust orders the refined candidates; it cannot go with --no-refine")
    configure_logging(args.verbose)
    # First: it takes the supervisor's variable from the environment before torch's threads
    # could read it.
    stop = stop_on_signals()
    # One thread: a request samples 64 policies, too few to gain from more, and on busy cores
    # torch's spinning worker threads took 50 ms (GPN) to 1.5 s (flow) against 0.9 ms on one.
    torch.set_num_threads(1)
    try:
        sampler = load_live_sampler(args.model, args.sample_steps)
    except (CheckpointError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    with open_session(args.connect, args.listen, lease_s=DAEMON_LEASE_S) as session:
        if another_planner_is_live(session):
            print(
                f"error: another planner serves this stack (its {messages.PLANNER_ALIVE_KEY} "
                "token is live): two would both answer every request; stop it first",
                file=sys.stderr,
            )
            return 2
        daemon = PlannerDaemon(
            session,
            sampler,
            args.candidates,
            refine=args.refine,
            home_when_away=args.home_when_away,
            robust=args.robust,
        )
        daemon.warm_up()
        freeze_startup_heap()
        ordering = ", robust" if args.robust else ""
        print(f"gpn-hil-planner ({sampler.meta['model']}{ordering}): ready", flush=True)
        while not stop.is_set():
            try:
                daemon.poll()
            except Exception:  # a bug must not take the planner down mid-session
                logger.exception("internal error; the planner goes on")
    return 0


if __name__ == "__main__":
    sys.exit(main())
