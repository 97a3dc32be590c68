"""The planner: from a target to an executable, collision-checked throw, and the retry loop.

`CandidatePlanner.plan` is one attempt's choice (ask/tell style, no I/O):

1. sample n policies for the condition c from the generative model (GPN or flow);
2. beyond the paper, refine each onto the *target*, inside the joint range and clear of the
   known obstacles (`gpn_hil.planning.refine.CandidateRefiner`; `refine=False` skips this);
3. predict each landing with the forward model and order by distance to the *target* (refined
   candidates on it to within the refiner's tolerance: those the refiner's proxies find clear
   and in range first, the least changed first, or with `robust` the least moved by joint
   speeds off at release);
4. drop every candidate that already failed (no repeats) and, given obstacle evidence
   (`gpn_hil.planning.evidence`), every one whose predicted flight passes through an inferred
   region; then, best first, retime with ruckig and check with python-fcl against the known
   obstacles and the inferred regions, in batches, until one passes (refined: once the best
   has failed, the rest of each rank clear of the robot's own body by the refiner's proxy
   first).

`RetryLoop` runs attempts until the ball lands within τ or the budget is spent. Beyond the paper,
it learns from what the tracker saw: after a miss with an observed landing ℓ, the next condition
is c + (target − ℓ), capped at `max_shift` per attempt (at a target where no ball touches down
clear of the pedestal, "target" is the point beside it that the refiner aims at, and c stays
where a ball can touch down: `RetryLoop.run`). The model is asked for the throw that would land
where the last one should have; a model that is off by a steady amount in some region is
corrected within an attempt or two. `adapt=False` keeps c = target (the paper), or the point
beside it. A refining planner puts every candidate onto the point it plans for, which would
undo the shift, so the loop then plans for c as well: the forward model aims where the world
was seen to need.

Beyond that, a session can learn across requests (`LandingCorrection`, passed to every loop of
the session like `Evidence`): it keeps every landed throw's (predicted, observed) landing and,
from the first attempt of a request on, plans for c = target − r̂(target), r̂ the
distance-weighted mean of the session's residuals (observed − predicted) near the target. The
systematic part of a reality gap (gain and calibration errors, drag, the mean release delay) is
then corrected before the first throw of a later request, and the random part is averaged out
instead of chased. An empty correction changes nothing.

Beyond the paper too, it learns from failures: a ball blocked in the air or a robot collision
becomes an inferred obstacle region (`Evidence`) that every later attempt's candidates are kept
out of, for the rest of the request (or longer: pass the same `Evidence` to the next loop). The
known obstacles stay as they were given; the regions are kept apart. `infer=False` learns
nothing from failures (the paper, and the loop before issue #16).
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial
from typing import NamedTuple

import numpy as np

from gpn_hil.interface.requests import Attempt, AttemptOutcome
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.planning.evidence import Evidence
from gpn_hil.planning.refine import CandidateRefiner
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.sensitivity import speed_sensitivity
from gpn_hil.throw.touchdown import TouchdownPoints

logger = logging.getLogger(__name__)

# What `RetryLoop.execute` returns: (throw id, outcome, observed landing or None, reason).
Execution = tuple[int, AttemptOutcome, np.ndarray | None, str]
# The checkers kept for obstacle sets seen lately (known alone, known with the regions, ...):
# building one takes ~5 ms, and a request without evidence must not pay it after one with.
_CHECKERS = 4


class ExecutionDetail(NamedTuple):
    """An `Execution` with what the tracker reported of a blocked ball (what `execute` may
    return instead, so the inferred region is sized from the tracker's own numbers).

    Attributes:
        throw_id, outcome, observed, reason: as in `Execution`.
        height: z where the flight ended, m, or None (then read from the reason, "stopped at
            0.93 m height"). uncertainty_m: the 1-σ horizontal uncertainty of `observed`, or
            None (`evidence.DEFAULT_SIGMA_M`).
    """

    throw_id: int
    outcome: AttemptOutcome
    observed: np.ndarray | None
    reason: str
    height: float | None = None
    uncertainty_m: float | None = None


def checking_batches(
    order: list[int],
    largest: int,
    reorder: Callable[[list[int]], list[int]] | None = None,
) -> Iterator[list[int]]:
    """`order` in batches of 1, 2, 4, ... up to `largest`: lazily, in rank order (or, after
    the first batch, `reorder`'s).

    Retiming and checking a candidate costs about 3 ms (the "ruckig + fcl" of
    benchmarks/hil_latency.py's planning line) and the first candidate usually passes, so it
    goes alone; a run of refusals still gets the larger batches' saving per throw. Once the
    first has failed (not before: a caller that stops at a pass never pays for it), the rest
    are put in `reorder(rest)`'s order, when given.
    """
    start, size = 0, 1
    while start < len(order):
        yield order[start : start + size]
        start += size
        size = min(2 * size, max(1, largest))
        if reorder is not None and start == 1 and len(order) > 1:
            order = order[:1] + reorder(order[1:])


def policy_key(policy: np.ndarray) -> bytes:
    """A candidate's identity, to never repeat one that failed."""
    return hashlib.sha1(np.round(np.asarray(policy, float), 9).tobytes()).digest()


@dataclass(frozen=True)
class PlanTimes:
    """Where one `CandidatePlanner.plan` call spent its time, s (wall clock, all rounds).

    Attributes:
        sampling: drawing the candidates from the model. refining: `CandidateRefiner`, and a
            robust planner's sensitivities.
        checking: ruckig retiming and python-fcl checks, and the body proxy's order of the
            rest once a best candidate failed.
    """

    sampling: float = 0.0
    refining: float = 0.0
    checking: float = 0.0


@dataclass(frozen=True)
class Plan:
    """One attempt's choice.

    Attributes:
        throw: the retimed, collision-checked throw.
        predicted: (2,) its forward-model landing, m.
        condition: (2,) the condition it was sampled for.
        considered: candidates sampled; refused: how many failed retiming or the fcl check.
        screened: how many the inferred regions kept out: their sampled flight passes through
            one (dropped, or refined out of it), or python-fcl found them touching one (those
            are among `refused` too).
        times: where the planning time went.
    """

    throw: RetimedThrow
    predicted: np.ndarray
    condition: np.ndarray
    considered: int
    refused: int
    screened: int = 0
    times: PlanTimes = PlanTimes()


class CandidatePlanner:
    """Chooses one throw per attempt.

    Args:
        sampler: a `gpn_hil.learning.generative.base.PolicySampler`.
        model: the Baxter model.
        candidates: policies sampled per round.
        check_batch: the most candidates retimed and fcl-checked together; the first batches
            are smaller (`checking_batches`), since the best candidate usually passes.
        rounds: sampling rounds before giving up on a condition.
        refine: refine the sampled candidates (`CandidateRefiner`) before ordering them;
            False plans with the model's candidates as sampled.
        body_order: refining, once the best candidate has failed the checks, try first those
            of the rest that the refiner's body proxy finds clear of the torso and pedestal,
            within each rank of their distance from the target (unrefined candidates' distinct
            distances leave no ranks to order within).
        robust: refining, of the candidates on the target try first those whose landing moves
            least when the joints are off their commanded speeds at release
            (`gpn_hil.throw.sensitivity`), instead of the least changed by the refiner: for an
            arm that infers its joint velocities from position commands. It costs diversity:
            the least sensitive throws to a target look alike (`docs/real_arms.md`).

    Attributes:
        touchdown_points: where a ball can touch down clear of the robot's pedestal (the
            refiner's, when it refines): `RetryLoop` aims there, and the planner daemon refuses
            a request whose target is farther than τ from its touchdown point.
    """

    def __init__(
        self,
        sampler,
        model: BaxterModel,
        candidates: int = 64,
        check_batch: int = 8,
        rounds: int = 3,
        refine: bool = True,
        body_order: bool = True,
        robust: bool = False,
    ) -> None:
        if robust and not refine:
            raise ValueError(
                "robust orders the refined candidates on the target; it needs refine=True"
            )
        self.robust = robust
        self.sampler = sampler
        self.model = model
        self.candidates, self.check_batch, self.rounds = candidates, check_batch, rounds
        # Without the robot's own body (python-fcl checks it on every candidate anyway): with
        # it, request → first trajectory took 81 / 172 ms (p50 / p99) against 63 / 119 ms
        # without (benchmarks/hil_latency.py --requests 100, one session), while the flow
        # model's refined candidates were 89.6 % fcl-free against 83.2 %.
        self.refiner = CandidateRefiner(model, avoid_body=False) if refine else None
        # The body's proxy, for ordering only: once a request's best candidate has failed the
        # checks, the rest are tried clear of the torso and pedestal first. Where the model's
        # throws meet the body (the GPN's near the pedestal), the first candidate that passed
        # was up to seven checks in (batches of 1, 2 and 4), about 3 ms each: request → first
        # trajectory p99 45 ms against flow's 30 (benchmarks/hil_latency.py, one run each).
        # One evaluation for 64 costs 2.5-3 ms.
        self._body_proxy = (
            CandidateRefiner(model, avoid_body=True) if refine and body_order else None
        )
        self.touchdown_points = (
            self.refiner.touchdown_points if self.refiner is not None else TouchdownPoints(model)
        )
        self.forward = ForwardModel(model)
        self.retimer = ThrowRetimer(model)
        self._checkers: OrderedDict[tuple, CollisionChecker] = OrderedDict()

    def _checker(self, obstacles: tuple[BoxObstacle, ...]) -> CollisionChecker:
        key = tuple(obstacles)
        if key not in self._checkers:
            self._checkers[key] = CollisionChecker(self.model, obstacles)
            while len(self._checkers) > _CHECKERS:
                self._checkers.popitem(last=False)
        self._checkers.move_to_end(key)
        return self._checkers[key]

    def plan(
        self,
        target: np.ndarray,
        condition: np.ndarray,
        obstacles: tuple[BoxObstacle, ...] = (),
        excluded: set[bytes] | None = None,
        rng: np.random.Generator | None = None,
        evidence: Evidence | None = None,
    ) -> Plan | None:
        """The best new candidate for `target` sampled at `condition`, or None if no sampled
        candidate is executable and collision-free with the known `obstacles` and the
        `evidence`'s inferred regions.

        Args:
            target: (2,) where the ball should land by the forward model, m; refined
                candidates are moved onto it, or onto the nearest point beside it where a ball
                can touch down clear of the robot's pedestal (`TouchdownPoints.aim`).
            condition: (2,) what the generative model is asked for, m.
            obstacles: the known boxes (fcl-checked; the refinement steers clear of them).
            excluded: keys (`policy_key`) of candidates that failed; the ones that fail here
                are added.
            rng: seeds the sampling.
            evidence: inferred regions: candidates whose predicted flight passes through one
                are dropped before retiming (`Evidence.screen`), and the refiner and python-fcl
                get them with the known boxes; each region counts what it excluded. None or
                empty: nothing more is done than without.
        """
        excluded = excluded if excluded is not None else set()
        rng = rng or np.random.default_rng()
        inferred = evidence.obstacles if evidence is not None else ()
        avoid = tuple(obstacles) + inferred
        checker = self._checker(avoid)
        considered = refused = screened = 0
        sampling = refining = checking = 0.0
        for _ in range(self.rounds):
            started = time.perf_counter()
            samples = self.sampler.sample(condition, self.candidates, seed=int(rng.integers(2**31)))
            policies = samples.policies[0]
            sampling += time.perf_counter() - started
            release: tuple[np.ndarray, np.ndarray] | None = None
            crossing = np.zeros(len(policies), dtype=bool)  # kept out before refinement
            reorder: Callable[[list[int]], list[int]] | None = None
            if self.refiner is None:
                prediction = self.forward.predict(policies, validate=False)
                predicted = prediction.landing
                release = prediction.release_position, prediction.release_velocity
                error = np.linalg.norm(predicted - np.asarray(target), axis=1)
                error[~np.isfinite(error)] = np.inf
                ranking = np.argsort(error)
            else:
                if evidence is not None and inferred:
                    # The sampled candidates the regions keep out, counted before the refiner
                    # moves them (out of the regions, given them as obstacles).
                    crossing = ~evidence.screen(*self.forward.release_state(policies))
                    screened += int(crossing.sum())
                started = time.perf_counter()
                refinement = self.refiner.refine(policies, target, avoid)
                policies, predicted = refinement.policies, refinement.landing
                # Least changed (the model's own throws, as diverse as it samples them), or,
                # robust, least moved by joint speeds off at release.
                tiebreak = (
                    np.nan_to_num(speed_sensitivity(self.forward, policies), nan=np.inf)
                    if self.robust
                    else refinement.change
                )
                refining += time.perf_counter() - started
                beside = float(np.linalg.norm(refinement.touchdown - target))
                if beside > 1e-3:
                    logger.info(
                        "no ball touches down at (%.2f, %.2f) clear of the pedestal: aiming "
                        "%.1f cm beside it, at (%.2f, %.2f)",
                        *target,
                        100 * beside,
                        *refinement.touchdown,
                    )
                # Off the refiner's touchdown point: the target, or the nearest point beside it
                # where a ball can touch down clear of the robot's own body.
                off = np.linalg.norm(predicted - refinement.touchdown, axis=1)
                error = np.where(np.isfinite(off), off, np.inf)
                # Within the refiner's tolerance every candidate is on that point: try first
                # those the proxies find clear and in range, and of them the least changed (or
                # least sensitive).
                doubtful = (refinement.clearance < 0) | ~refinement.in_range
                rank = np.maximum(error, self.refiner.tolerance)
                ranking = np.lexsort((tiebreak, doubtful, rank))
                if self._body_proxy is not None:
                    reorder = partial(self._body_clear_first, policies, rank)
            clear = np.ones(len(policies), dtype=bool)
            if evidence is not None and inferred:
                if release is None:
                    release = self.forward.release_state(policies)
                # Refined: those kept out before refinement are counted already.
                clear = evidence.screen(*release, charge=~crossing)
                screened += int((~clear & ~crossing).sum())
            order = [i for i in ranking if clear[i] and policy_key(policies[i]) not in excluded]
            considered += len(policies)
            # Timed from batch to batch: a batch's wait includes the reordering before it.
            started = time.perf_counter()
            for batch in checking_batches(order, self.check_batch, reorder):
                throws = self.retimer.retime_many(policies[batch])
                executable = [
                    (i, t)
                    for i, t in zip(batch, throws, strict=True)
                    if isinstance(t, RetimedThrow)
                ]
                refused += len(batch) - len(executable)
                reports = checker.check_many([t for _, t in executable]) if executable else []
                checking += time.perf_counter() - started
                for (index, throw), report in zip(executable, reports, strict=True):
                    if report.collision_free:
                        return Plan(
                            throw,
                            predicted[index],
                            np.asarray(condition, float),
                            considered,
                            refused,
                            screened,
                            PlanTimes(sampling, refining, checking),
                        )
                    refused += 1
                    excluded.add(policy_key(policies[index]))
                    first = report.first
                    if evidence is not None and first is not None:
                        screened += evidence.charge(first.first) or evidence.charge(first.second)
                started = time.perf_counter()
        return None

    def _body_clear_first(
        self, policies: np.ndarray, rank: np.ndarray, rest: list[int]
    ) -> list[int]:
        """`rest` (indices into the (N, 15) `policies`, in rank order), those the body proxy
        finds clear of the robot's torso and pedestal first within each value of `rank` (N,),
        the ranking's main key; otherwise in the order given. A clearance that is not a number
        counts as touching."""
        assert self._body_proxy is not None  # the planner orders by it only then
        clearance = self._body_proxy.body_clearance(policies[rest])
        touching = dict(zip(rest, ~(clearance >= 0), strict=True))
        return sorted(rest, key=lambda i: (rank[i], touching[i]))

    def warm_up(self, target: np.ndarray) -> None:
        """Plan once for `target` and forget it, and run the body proxy: a fresh process's
        first plan pays one-off costs (torch's first calls, the fcl checker without obstacles,
        the proxy's compiled kernels), which the first request would otherwise pay."""
        plan = self.plan(target, target, rng=np.random.default_rng(0))
        if self._body_proxy is not None and plan is not None:
            self._body_proxy.body_clearance(plan.throw.policy)


@dataclass
class LandingCorrection:
    """A session's landed throws, to plan later attempts where the world was seen to need.

    Each landed throw (a miss or a hit with an observed landing) adds its forward-model
    prediction p and its observed landing ℓ. `offset(t)` is the residual expected for a throw
    planned onto t: Σ w·(ℓ − p) / (prior_weight + Σ w), w = exp(−|p − t|² / 2 length_scale²).
    Near observations dominate; with only far ones (or none) it shrinks towards zero. O(#throws)
    numpy work, nothing else.

    Attributes:
        length_scale: m, how far a residual is believed. prior_weight: how many throws' worth
            of "no residual" the mean starts from.
    """

    length_scale: float = 0.3
    prior_weight: float = 0.05
    predicted: list[np.ndarray] = field(default_factory=list)
    observed: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.predicted)

    def add(self, predicted: np.ndarray, observed: np.ndarray) -> None:
        """One landed throw: its forward-model landing and where it was seen to land."""
        p, o = np.asarray(predicted, float).reshape(2), np.asarray(observed, float).reshape(2)
        if np.isfinite(p).all() and np.isfinite(o).all():
            self.predicted.append(p)
            self.observed.append(o)

    def offset(self, target: np.ndarray) -> np.ndarray:
        """(2,) m: the expected observed − predicted landing of a throw planned onto `target`."""
        if not self.predicted:
            return np.zeros(2)
        predicted = np.asarray(self.predicted)
        residual = np.asarray(self.observed) - predicted
        distance2 = np.sum((predicted - np.asarray(target, float)) ** 2, axis=1)
        weight = np.exp(-distance2 / (2.0 * self.length_scale**2))
        return (weight @ residual) / (self.prior_weight + weight.sum())


@dataclass
class RetryLoop:
    """Attempts until a hit or the budget is spent.

    Args:
        planner: `CandidatePlanner`.
        execute: runs a plan on the robot and reports an `Execution`: (throw id, outcome,
            observed landing or None, reason), or an `ExecutionDetail`; the outcome is MISS
            for any landing (a hit is decided here from τ), or a failure kind. For BALL_BLOCKED
            `observed` is where the ball stopped and the reason "stopped at <z> m height".
        target: (2,) m. tolerance: τ, m. max_attempts: budget.
        obstacles: the known obstacles. adapt: learn from observed misses.
        max_shift: the largest condition change per attempt, m.
        cancelled: asked before each attempt and after each throw; True ends the loop there
            (the operator cancelled the request).
        infer: learn obstacle regions from blocked balls and robot collisions and keep later
            candidates out of them (`gpn_hil.planning.evidence`).
        evidence: where the regions are kept: None starts an empty `Evidence` in `run`; pass
            one to start from what earlier loops inferred (it is added to). After `run` it
            holds this loop's regions.
        request_id: names the request in the regions' provenance.
        correction: the session's `LandingCorrection` (with `adapt`): every landed throw is
            added to it, and every attempt plans for target − its offset (capped at
            `max_shift`) instead of shifting by the last miss alone; the refiner, or without
            one the ranking, aims there too. None: the plain shift. An empty one plans the
            first attempt exactly as without.
    """

    planner: CandidatePlanner
    execute: Callable[[int, Plan], Execution | ExecutionDetail]
    target: np.ndarray
    tolerance: float
    max_attempts: int
    obstacles: tuple[BoxObstacle, ...] = ()
    adapt: bool = True
    max_shift: float = 0.5
    seed: int | None = None
    cancelled: Callable[[], bool] = lambda: False
    infer: bool = True
    evidence: Evidence | None = None
    request_id: str = ""
    correction: LandingCorrection | None = None
    attempts: list[Attempt] = field(default_factory=list)

    def _corrected(self, target: np.ndarray) -> np.ndarray:
        assert self.correction is not None
        offset = self.correction.offset(target)
        norm = np.linalg.norm(offset)
        if norm > self.max_shift:
            offset = offset * (self.max_shift / norm)
        return target - offset

    def run(self, report: Callable[[Attempt], None] = lambda attempt: None) -> bool:
        """True on a hit. `report` is called with every attempt as it finishes (after the
        evidence has learnt from it).

        The loop plans for the target's touchdown point (`CandidatePlanner.touchdown_points`):
        the target, or where no ball touches down there clear of the pedestal, the nearest
        point beside it where one does. Misses shift the condition by how far they landed
        from that point, and a shifted condition is kept where a ball can touch down. (Shifted
        by the miss from the target, a pedestal target's condition went 8.6 cm deeper into the
        pedestal every miss while the aim pushed it back out, until the third attempt was
        aimed across its side face and missed by 28 cm.) The error and τ are the target's.
        """
        target = np.asarray(self.target, float)
        aim_at = self.planner.touchdown_points.aim
        goal = aim_at(target)
        condition = goal.copy()
        correction = self.correction if self.adapt else None
        if correction is not None and len(correction):
            condition = aim_at(self._corrected(goal))
        excluded: set[bytes] = set()
        rng = np.random.default_rng(self.seed)
        if self.evidence is None:
            self.evidence = Evidence(self.planner.model)
        evidence = self.evidence if self.infer else None
        for number in range(1, self.max_attempts + 1):
            if self.cancelled():
                return False
            refined = self.planner.refiner is not None
            aim = condition if refined or correction is not None else goal
            plan = self.planner.plan(aim, condition, self.obstacles, excluded, rng, evidence)
            if plan is None:
                inferred = len(evidence) if evidence is not None else 0
                attempt = Attempt(
                    number,
                    0,
                    condition.tolist(),
                    None,
                    None,
                    None,
                    None,
                    AttemptOutcome.NO_CANDIDATE,
                    "no sampled candidate is executable and clear of the known obstacles"
                    + (f" and the {inferred} inferred region(s)" if inferred else ""),
                )
                self.attempts.append(attempt)
                report(attempt)
                return False
            excluded.add(policy_key(plan.throw.policy))
            result = self.execute(number, plan)
            detail = result if isinstance(result, ExecutionDetail) else ExecutionDetail(*result)
            throw_id, observed, reason = detail.throw_id, detail.observed, detail.reason
            outcome = AttemptOutcome(detail.outcome)
            error = None if observed is None else float(np.linalg.norm(observed - target))
            if outcome == AttemptOutcome.MISS and error is not None and error <= self.tolerance:
                outcome = AttemptOutcome.HIT
            attempt = Attempt(
                number,
                throw_id,
                condition.tolist(),
                plan.throw.policy.tolist(),
                plan.predicted.tolist(),
                None if observed is None else np.asarray(observed, float).tolist(),
                error,
                outcome,
                reason,
            )
            self.attempts.append(attempt)
            if evidence is not None:
                evidence.learn(
                    number,
                    throw_id,
                    outcome,
                    plan.throw,
                    observed,
                    reason,
                    detail.height,
                    detail.uncertainty_m,
                    self.request_id,
                )
            landed = outcome in (AttemptOutcome.MISS, AttemptOutcome.HIT)
            if correction is not None and landed and observed is not None:
                correction.add(plan.predicted, observed)
            report(attempt)
            if outcome == AttemptOutcome.HIT:
                return True
            if outcome == AttemptOutcome.DRIVER_LOST or self.cancelled():
                return False
            if correction is not None and outcome == AttemptOutcome.MISS and observed is not None:
                condition = aim_at(self._corrected(goal))
            elif self.adapt and outcome == AttemptOutcome.MISS and observed is not None:
                shift = goal - np.asarray(observed, float)
                norm = np.linalg.norm(shift)
                if norm > self.max_shift:
                    shift *= self.max_shift / norm
                condition = aim_at(condition + shift)
        return False
