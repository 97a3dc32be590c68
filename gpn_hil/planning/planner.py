"""The planner: from a target to an executable, collision-checked throw, and the retry loop.

`CandidatePlanner.plan` is one attempt's choice (ask/tell style, no I/O):

1. sample n policies for the condition c from the generative model (GPN or flow);
2. beyond the paper, refine each onto the *target*, inside the joint range and clear of the
   known obstacles (`gpn_hil.planning.refine.CandidateRefiner`; `refine=False` skips this);
3. predict each landing with the forward model and order by distance to the *target* (refined
   candidates on it to within the refiner's tolerance: those the refiner's proxies find clear
   and in range first, the least changed first);
4. drop every candidate that already failed (no repeats), then, best first, retime with ruckig
   and check with python-fcl against the known obstacles, in batches, until one passes.

`RetryLoop` runs attempts until the ball lands within τ or the budget is spent. Beyond the paper,
it learns from what the tracker saw: after a miss with an observed landing ℓ, the next condition
is c + (target − ℓ), capped at `max_shift` per attempt. The model is asked for the throw that
would land where the last one should have; a model that is off by a steady amount in some
region is corrected within an attempt or two. `adapt=False` keeps c = target (the paper). A
refining planner puts every candidate onto the point it plans for, which would undo the shift,
so the loop then plans for c as well: the forward model aims where the world was seen to need.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gpn_hil.interface.requests import Attempt, AttemptOutcome
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.planning.refine import CandidateRefiner
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel

# What `RetryLoop.execute` returns: (throw id, outcome, observed landing or None, reason).
Execution = tuple[int, AttemptOutcome, np.ndarray | None, str]


def policy_key(policy: np.ndarray) -> bytes:
    """A candidate's identity, to never repeat one that failed."""
    return hashlib.sha1(np.round(np.asarray(policy, float), 9).tobytes()).digest()


@dataclass(frozen=True)
class Plan:
    """One attempt's choice.

    Attributes:
        throw: the retimed, collision-checked throw.
        predicted: (2,) its forward-model landing, m.
        condition: (2,) the condition it was sampled for.
        considered: candidates sampled; refused: how many failed retiming or the fcl check.
    """

    throw: RetimedThrow
    predicted: np.ndarray
    condition: np.ndarray
    considered: int
    refused: int


class CandidatePlanner:
    """Chooses one throw per attempt.

    Args:
        sampler: a `gpn_hil.learning.generative.base.PolicySampler`.
        model: the Baxter model.
        candidates: policies sampled per round.
        check_batch: candidates retimed and fcl-checked together.
        rounds: sampling rounds before giving up on a condition.
        refine: refine the sampled candidates (`CandidateRefiner`) before ordering them;
            False plans with the model's candidates as sampled.
    """

    def __init__(
        self,
        sampler,
        model: BaxterModel,
        candidates: int = 64,
        check_batch: int = 8,
        rounds: int = 3,
        refine: bool = True,
    ) -> None:
        self.sampler = sampler
        self.model = model
        self.candidates, self.check_batch, self.rounds = candidates, check_batch, rounds
        self.refiner = CandidateRefiner(model) if refine else None
        self.forward = ForwardModel(model)
        self.retimer = ThrowRetimer(model)
        self._checkers: dict[tuple, CollisionChecker] = {}

    def _checker(self, obstacles: tuple[BoxObstacle, ...]) -> CollisionChecker:
        key = tuple(obstacles)
        if key not in self._checkers:
            self._checkers = {key: CollisionChecker(self.model, obstacles)}
        return self._checkers[key]

    def plan(
        self,
        target: np.ndarray,
        condition: np.ndarray,
        obstacles: tuple[BoxObstacle, ...] = (),
        excluded: set[bytes] | None = None,
        rng: np.random.Generator | None = None,
    ) -> Plan | None:
        """The best new candidate for `target` sampled at `condition`, or None if no sampled
        candidate is executable and collision-free with the known `obstacles`.

        Args:
            target: (2,) where the ball should land by the forward model, m; refined
                candidates are moved onto it.
            condition: (2,) what the generative model is asked for, m.
            obstacles: the known boxes (fcl-checked; the refinement steers clear of them).
            excluded: keys (`policy_key`) of candidates that failed; the ones that fail here
                are added.
            rng: seeds the sampling.
        """
        excluded = excluded if excluded is not None else set()
        rng = rng or np.random.default_rng()
        checker = self._checker(tuple(obstacles))
        considered = refused = 0
        for _ in range(self.rounds):
            samples = self.sampler.sample(condition, self.candidates, seed=int(rng.integers(2**31)))
            policies = samples.policies[0]
            if self.refiner is None:
                predicted = self.forward.predict(policies, validate=False).landing
                error = np.linalg.norm(predicted - np.asarray(target), axis=1)
                error[~np.isfinite(error)] = np.inf
                ranking = np.argsort(error)
            else:
                refinement = self.refiner.refine(policies, target, obstacles)
                policies, predicted = refinement.policies, refinement.landing
                error = np.where(np.isfinite(refinement.error), refinement.error, np.inf)
                # Within the refiner's tolerance every candidate is on the target: try first
                # those the proxies find clear and in range, and of them the least changed.
                doubtful = (refinement.clearance < 0) | ~refinement.in_range
                ranking = np.lexsort(
                    (refinement.change, doubtful, np.maximum(error, self.refiner.tolerance))
                )
            order = [i for i in ranking if policy_key(policies[i]) not in excluded]
            considered += len(policies)
            for start in range(0, len(order), self.check_batch):
                batch = order[start : start + self.check_batch]
                throws = self.retimer.retime_many(policies[batch])
                executable = [
                    (i, t)
                    for i, t in zip(batch, throws, strict=True)
                    if isinstance(t, RetimedThrow)
                ]
                refused += len(batch) - len(executable)
                reports = checker.check_many([t for _, t in executable]) if executable else []
                for (index, throw), report in zip(executable, reports, strict=True):
                    if report.collision_free:
                        return Plan(
                            throw,
                            predicted[index],
                            np.asarray(condition, float),
                            considered,
                            refused,
                        )
                    refused += 1
                    excluded.add(policy_key(policies[index]))
        return None


@dataclass
class RetryLoop:
    """Attempts until a hit or the budget is spent.

    Args:
        planner: `CandidatePlanner`.
        execute: runs a plan on the robot and reports an `Execution`: (throw id, outcome,
            observed landing or None, reason); the outcome is MISS for any landing (a hit is
            decided here from τ), or a failure kind.
        target: (2,) m. tolerance: τ, m. max_attempts: budget.
        obstacles: the known obstacles. adapt: learn from observed misses.
        max_shift: the largest condition change per attempt, m.
    """

    planner: CandidatePlanner
    execute: Callable[[int, Plan], Execution]
    target: np.ndarray
    tolerance: float
    max_attempts: int
    obstacles: tuple[BoxObstacle, ...] = ()
    adapt: bool = True
    max_shift: float = 0.5
    seed: int | None = None
    attempts: list[Attempt] = field(default_factory=list)

    def run(self, report: Callable[[Attempt], None] = lambda attempt: None) -> bool:
        """True on a hit. `report` is called with every attempt as it finishes."""
        target = np.asarray(self.target, float)
        condition = target.copy()
        excluded: set[bytes] = set()
        rng = np.random.default_rng(self.seed)
        for number in range(1, self.max_attempts + 1):
            aim = condition if self.planner.refiner is not None else target
            plan = self.planner.plan(aim, condition, self.obstacles, excluded, rng)
            if plan is None:
                attempt = Attempt(
                    number,
                    0,
                    condition.tolist(),
                    None,
                    None,
                    None,
                    None,
                    AttemptOutcome.NO_CANDIDATE,
                    "no sampled candidate is executable and clear of the known obstacles",
                )
                self.attempts.append(attempt)
                report(attempt)
                return False
            excluded.add(policy_key(plan.throw.policy))
            throw_id, reported, observed, reason = self.execute(number, plan)
            outcome = AttemptOutcome(reported)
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
            report(attempt)
            if outcome == AttemptOutcome.HIT:
                return True
            if outcome == AttemptOutcome.DRIVER_LOST:
                return False
            if self.adapt and outcome == AttemptOutcome.MISS and observed is not None:
                shift = target - np.asarray(observed, float)
                norm = np.linalg.norm(shift)
                if norm > self.max_shift:
                    shift *= self.max_shift / norm
                condition = condition + shift
        return False
