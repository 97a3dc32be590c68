"""`CandidatePlanner` and `RetryLoop` in-process: a stand-in sampler over the shipped repertoire,
a scripted robot, and the real forward model, ruckig retimer and python-fcl checker."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from dataclasses import asdict

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.learning.generative.base import Samples
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.planning.planner import (
    CandidatePlanner,
    Plan,
    RetryLoop,
    checking_batches,
    policy_key,
)
from gpn_hil.throw.sensitivity import speed_sensitivity

TARGET = np.array([1.0, -0.5])  # a densely covered part of the repertoire's landing area
TAU = 0.1


def off_target(dx: float, dy: float) -> np.ndarray:
    return TARGET + np.array([dx, dy])


# -- stand-ins -----------------------------------------------------------------------------------


class NearestSampler:
    """Behaves like a trained model: n policies drawn (by `seed`) among the `k` repertoire throws
    that landed nearest the condition. Records every call."""

    def __init__(self, policies: np.ndarray, landing: np.ndarray, k: int = 48) -> None:
        self.policies, self.landing, self.k = policies, landing, k
        self.calls: list[tuple[np.ndarray, int, int | None]] = []

    def sample(self, conditions, n: int, seed: int | None = None) -> Samples:
        condition = np.asarray(conditions, float).reshape(2)
        self.calls.append((condition.copy(), n, seed))
        nearest = np.argsort(np.linalg.norm(self.landing - condition, axis=1))[: self.k]
        chosen = np.random.default_rng(seed).choice(nearest, size=n, replace=False)
        return Samples(
            self.policies[chosen][None], self.landing[chosen][None], np.zeros(1, dtype=bool)
        )

    @property
    def conditions(self) -> list[np.ndarray]:
        return [condition for condition, _, _ in self.calls]


class FixedSampler:
    """Always the same policies, whatever the condition or seed. Its `landing` is deliberately
    wrong (all zeros): the planner must rank by its own forward model."""

    def __init__(self, policies: np.ndarray) -> None:
        self.policies = np.asarray(policies, float)

    def sample(self, conditions, n: int, seed: int | None = None) -> Samples:
        k = len(self.policies)
        return Samples(self.policies[None], np.zeros((1, k, 2)), np.zeros(1, dtype=bool))


Outcome = tuple[str, np.ndarray | None, str]


class ScriptedRobot:
    """An `execute` callable: attempt k gets the k-th scripted (outcome, observed, reason), or
    `then(plan)` once the script is spent. Records the plans it was sent."""

    def __init__(
        self, script: Iterable[Outcome] = (), then: Callable[[Plan], Outcome] | None = None
    ) -> None:
        self.script = list(script)
        self.then = then
        self.plans: list[Plan] = []

    def __call__(self, number: int, plan: Plan) -> tuple[int, str, np.ndarray | None, str]:
        self.plans.append(plan)
        if number <= len(self.script):
            outcome, observed, reason = self.script[number - 1]
        else:
            assert self.then is not None, f"attempt {number} was not expected"
            outcome, observed, reason = self.then(plan)
        return 100 + number, outcome, observed, reason


def lands_off_by(bias) -> Callable[[Plan], Outcome]:
    """A world where every throw lands `bias` from where the forward model predicts."""
    return lambda plan: ("miss", plan.predicted + np.asarray(bias, float), "")


def lands_at(point) -> Callable[[Plan], Outcome]:
    """A world where every throw lands at `point`, whatever was thrown."""
    return lambda plan: ("miss", np.asarray(point, float), "")


# -- fixtures ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def repertoire() -> tuple[np.ndarray, np.ndarray]:
    with np.load(shipped.REPERTOIRE) as data:
        return data["policies"], data["landing"]


@pytest.fixture
def sampler(repertoire) -> NearestSampler:
    return NearestSampler(*repertoire)


@pytest.fixture
def make_planner(model) -> Callable[..., CandidatePlanner]:
    # Without refinement or the body's order unless asked: most tests follow the sampled
    # policies exactly.
    def make(sampler, **settings) -> CandidatePlanner:
        settings = {
            "candidates": 8,
            "check_batch": 4,
            "rounds": 2,
            "refine": False,
            "body_order": False,
            **settings,
        }
        return CandidatePlanner(sampler, model, **settings)

    return make


@pytest.fixture
def make_loop(make_planner, sampler) -> Callable[..., RetryLoop]:
    def make(execute, planner: CandidatePlanner | None = None, **settings) -> RetryLoop:
        settings = {"target": TARGET, "tolerance": TAU, "max_attempts": 5, "seed": 0, **settings}
        return RetryLoop(planner or make_planner(sampler), execute, **settings)

    return make


@pytest.fixture(scope="module")
def spread(repertoire) -> np.ndarray:
    """Six repertoire policies landing in different places, the one nearest TARGET not first."""
    policies, landing = repertoire
    picks = [
        int(np.argmin(np.linalg.norm(landing - point, axis=1)))
        for point in ((0.0, -1.5), (1.5, 0.0), (1.05, -0.45), (0.5, -1.5), (1.3, -0.8), (0.9, 0.2))
    ]
    return policies[picks]


def _distance_order(forward, policies: np.ndarray, target: np.ndarray) -> np.ndarray:
    predicted = forward.predict(policies).landing
    return np.argsort(np.linalg.norm(predicted - target, axis=1))


def _flight_blocker(forward, policy: np.ndarray) -> BoxObstacle:
    """A box in the middle of `policy`'s predicted ball flight."""
    prediction = forward.predict(policy[None])
    middle = forward.ball_waypoints(prediction)[0, 16]
    return BoxObstacle("blocker", tuple(middle), (0.15, 0.15, 0.15))


# -- CandidatePlanner ----------------------------------------------------------------------------


def test_plan_takes_the_candidate_predicted_nearest_the_target(
    make_planner, spread, forward
) -> None:
    order = _distance_order(forward, spread, TARGET)
    assert order[0] != 0  # the sampler's order is not the answer
    planner = make_planner(FixedSampler(spread))
    condition = off_target(0.2, 0.2)
    plan = planner.plan(TARGET, condition, rng=np.random.default_rng(0))
    assert plan is not None
    np.testing.assert_array_equal(plan.throw.policy, spread[order[0]])
    np.testing.assert_allclose(plan.predicted, forward.predict(spread[order[0]]).landing[0])
    np.testing.assert_array_equal(plan.condition, condition)
    assert (plan.considered, plan.refused) == (len(spread), 0)


@pytest.mark.parametrize(
    "count, largest, sizes",
    [(20, 8, [1, 2, 4, 8, 5]), (3, 8, [1, 2]), (5, 1, [1] * 5), (0, 8, []), (4, 0, [1] * 4)],
)
def test_checking_batches_grow_from_one_and_cover_the_order_once(count, largest, sizes) -> None:
    order = list(range(100, 100 + count))
    batches = list(checking_batches(order, largest))
    assert [len(batch) for batch in batches] == sizes
    assert [i for batch in batches for i in batch] == order


def test_the_rest_are_reordered_only_once_the_first_has_failed() -> None:
    calls: list[list[int]] = []

    def backwards(rest: list[int]) -> list[int]:
        calls.append(rest)
        return rest[::-1]

    batches = checking_batches(list(range(8)), 4, backwards)
    assert next(batches) == [0] and calls == []  # a caller that stops here pays nothing
    assert list(batches) == [[7, 6], [5, 4, 3, 2], [1]] and calls == [list(range(1, 8))]
    assert list(checking_batches([5], 4, backwards)) == [[5]] and len(calls) == 1


# (target, request seed) pairs where the shipped GPN's best refined candidate fails the checks:
# beside and behind the pedestal, the slowest first attempts of benchmarks/hil_latency.py
# (its targets 17, 30, 32, 33 and 48, seeded as its requests).
BEST_FAILS = (
    ((-0.3036376658738245, -0.5176028605186235), 17),
    ((0.04926978937412177, -0.5788158625670741), 30),
    ((-0.5698205203735003, 0.19857367764134587), 32),
    ((0.8114456815253941, -0.45630689520098455), 33),
    ((0.18019293099255804, -0.6558329230266289), 48),
)


def test_after_a_failed_best_candidate_the_body_proxy_saves_checks(model) -> None:
    from gpn_hil.hil.planner_daemon import load_live_sampler

    sampler = load_live_sampler(str(shipped.PLANNER_MODEL))
    refused: dict[bool, list[int]] = {}
    chosen: dict[bool, list[bytes]] = {}
    for body_order in (False, True):
        planner = CandidatePlanner(sampler, model, body_order=body_order)
        robot = ScriptedRobot(then=lands_off_by((0.0, 0.0)))
        for target, seed in BEST_FAILS:
            RetryLoop(planner, robot, np.array(target), 0.1, 1, seed=seed).run()
        refused[body_order] = [plan.refused for plan in robot.plans]
        chosen[body_order] = [policy_key(plan.throw.policy) for plan in robot.plans]
    # The best candidate fails either way (it is checked before any reordering)...
    assert all(r >= 1 for r in refused[False]) and all(r >= 1 for r in refused[True])
    # ...and then fewer fail before one passes: measured 7 refusals without the order, 5 with
    # it (the target behind the pedestal 3 against 1), and here the same throws are chosen
    # (a snapshot of the shipped checkpoint): the two candidates the proxy moved back are the
    # two refused without it.
    assert sum(refused[True]) < sum(refused[False]), refused
    assert chosen[True] == chosen[False]


def test_plan_checks_lazily_in_rank_order(make_planner, spread, forward) -> None:
    """The best candidate is retimed and fcl-checked alone; only after it is refused do the
    next two go together."""
    order = _distance_order(forward, spread, TARGET)
    planner = make_planner(FixedSampler(spread), check_batch=8)
    retimed: list[int] = []
    retime_many = planner.retimer.retime_many

    def counting(policies):
        retimed.append(len(policies))
        return retime_many(policies)

    planner.retimer.retime_many = counting  # type: ignore[method-assign]
    plan = planner.plan(TARGET, TARGET, rng=np.random.default_rng(0))
    assert plan is not None and retimed == [1]
    retimed.clear()
    blocker = _flight_blocker(forward, spread[order[0]])
    plan = planner.plan(TARGET, TARGET, (blocker,), rng=np.random.default_rng(0))
    assert plan is not None and plan.refused == 1 and retimed == [1, 2]
    np.testing.assert_array_equal(plan.throw.policy, spread[order[1]])


def test_plan_skips_excluded_candidates(make_planner, spread, forward) -> None:
    order = _distance_order(forward, spread, TARGET)
    planner = make_planner(FixedSampler(spread))
    excluded = {policy_key(spread[order[0]]), policy_key(spread[order[1]])}
    plan = planner.plan(TARGET, TARGET, excluded=excluded, rng=np.random.default_rng(0))
    assert plan is not None
    np.testing.assert_array_equal(plan.throw.policy, spread[order[2]])


def test_plan_refuses_a_candidate_that_collides_with_a_known_obstacle(
    make_planner, spread, forward
) -> None:
    order = _distance_order(forward, spread, TARGET)
    best, second = spread[order[0]], spread[order[1]]
    blocker = _flight_blocker(forward, best)
    planner = make_planner(FixedSampler(spread))
    clear = planner.plan(TARGET, TARGET, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(clear.throw.policy, best)

    excluded: set[bytes] = set()
    plan = planner.plan(TARGET, TARGET, (blocker,), excluded, np.random.default_rng(0))
    assert plan is not None
    np.testing.assert_array_equal(plan.throw.policy, second)
    assert plan.refused == 1
    assert excluded == {policy_key(best)}  # a colliding candidate is not checked again


def test_plan_is_none_when_no_candidate_is_clear_of_the_obstacles(make_planner, spread, forward):
    best = spread[_distance_order(forward, spread, TARGET)[0]]
    planner = make_planner(FixedSampler(best[None]), rounds=3)
    plan = planner.plan(TARGET, TARGET, (_flight_blocker(forward, best),), None, None)
    assert plan is None


def test_plan_samples_at_the_condition_with_seeds_from_the_rng(make_planner, sampler) -> None:
    planner = make_planner(sampler, candidates=6)
    condition = np.array([0.8, -0.4])
    first = planner.plan(TARGET, condition, rng=np.random.default_rng(7))
    again = planner.plan(TARGET, condition, rng=np.random.default_rng(7))
    (c1, n1, seed1), (_, n2, seed2) = sampler.calls
    np.testing.assert_array_equal(c1, condition)
    assert n1 == n2 == 6 and seed1 == seed2
    np.testing.assert_array_equal(first.throw.policy, again.throw.policy)


def test_refinement_is_on_by_default(model, sampler) -> None:
    assert CandidatePlanner(sampler, model).refiner is not None
    assert CandidatePlanner(sampler, model, refine=False).refiner is None


def test_a_refining_planner_puts_the_candidate_on_the_target(make_planner, spread, forward):
    nearest = spread[_distance_order(forward, spread, TARGET)[0]]
    unrefined = np.linalg.norm(forward.predict(nearest).landing[0] - TARGET)
    assert unrefined > 0.03
    plan = make_planner(FixedSampler(spread), refine=True).plan(
        TARGET, TARGET, rng=np.random.default_rng(0)
    )
    assert plan is not None
    np.testing.assert_allclose(forward.predict(plan.throw.policy).landing[0], plan.predicted)
    assert np.linalg.norm(plan.predicted - TARGET) < 0.01
    assert not any(np.array_equal(plan.throw.policy, p) for p in spread)


def test_a_robust_planner_sends_the_least_speed_sensitive_candidate_on_the_target(
    make_planner, repertoire, forward
) -> None:
    policies, landing = repertoire
    nearest = policies[np.argsort(np.linalg.norm(landing - TARGET, axis=1))[:24]]
    planners = {
        robust: make_planner(FixedSampler(nearest), refine=True, robust=robust, candidates=24)
        for robust in (False, True)
    }
    plans = {
        robust: p.plan(TARGET, TARGET, rng=np.random.default_rng(0))
        for robust, p in planners.items()
    }
    assert all(plan is not None and plan.refused == 0 for plan in plans.values())
    # The candidates the ranking orders: refined onto the target, clear and in range.
    refiner = planners[True].refiner
    refinement = refiner.refine(nearest, TARGET, ())
    on_target = (
        (np.linalg.norm(refinement.landing - TARGET, axis=1) <= refiner.tolerance)
        & (refinement.clearance >= 0)
        & refinement.in_range
    )
    sensitivity = speed_sensitivity(forward, refinement.policies[on_target])
    assert on_target.sum() >= 10
    sent = {
        robust: speed_sensitivity(forward, plan.throw.policy)[0] for robust, plan in plans.items()
    }
    assert sent[True] == pytest.approx(sensitivity.min(), rel=1e-9)
    # The default sends the least changed instead, here a more sensitive one.
    least_changed = refinement.policies[on_target][np.argmin(refinement.change[on_target])]
    np.testing.assert_allclose(plans[False].throw.policy, least_changed)
    assert sent[False] > 1.2 * sent[True]
    for plan in plans.values():
        assert np.linalg.norm(plan.predicted - TARGET) <= refiner.tolerance


def test_robust_needs_refinement(model, sampler) -> None:
    with pytest.raises(ValueError, match="needs refine=True"):
        CandidatePlanner(sampler, model, refine=False, robust=True)


def test_with_refinement_misses_shift_the_aim_until_a_hit(make_loop, make_planner, sampler):
    # A refining planner lands every candidate where it aims by the forward model, so a world
    # off by a steady amount is corrected only if the aim follows the condition.
    bias = np.array([0.25, 0.1])
    loop = make_loop(ScriptedRobot(then=lands_off_by(bias)), make_planner(sampler, refine=True))
    assert loop.run() is True
    first, second = loop.attempts[:2]
    assert first.outcome == "miss" and loop.attempts[-1].outcome == "hit"
    assert len(loop.attempts) <= 3
    np.testing.assert_allclose(first.predicted, TARGET, atol=0.01)
    np.testing.assert_allclose(second.predicted, second.condition, atol=0.01)
    np.testing.assert_allclose(second.condition, TARGET - bias, atol=0.01)


def test_at_the_pedestal_the_loop_plans_beside_it_and_never_shifts_into_it(
    make_loop, make_planner, sampler
):
    # A grid target on the line of the pedestal's back face, in a world that lands every throw
    # 2 cm farther out and 5 cm to the side. The loop plans for the touchdown point 6.6 cm
    # behind the face, and a shift from there stays out of the pedestal. Shifted from the
    # target instead (measured before, the shipped flow model, τ = 5 cm), the condition went
    # 8.6 cm deeper every miss (x −0.50, −0.41, −0.33), and the third attempt was aimed across
    # the pedestal's side face, at (−0.33, −0.48), and missed by 28 cm.
    target = np.array([-0.49959373, -0.19647203])
    planner = make_planner(sampler, refine=True)
    aim = planner.touchdown_points.aim
    goal = aim(target)
    assert np.linalg.norm(goal - target) == pytest.approx(0.066, abs=1e-3)
    loop = make_loop(
        ScriptedRobot(then=lands_off_by((-0.02, 0.05))),
        planner,
        target=target,
        tolerance=0.05,
        max_attempts=4,
    )
    assert loop.run() is False
    conditions = np.array([a.condition for a in loop.attempts])
    np.testing.assert_array_equal(conditions[0], goal)
    # The side step is corrected; the step outward is not: the refiner aims no closer to the
    # face than its 3 cm clearance beyond touching (a limit of the planner, not of the ball).
    np.testing.assert_allclose(conditions[1:], [goal + np.array([0.0, -0.05])] * 3, atol=0.01)
    for condition in conditions:
        np.testing.assert_array_equal(aim(condition), condition)  # where a ball touches down
    errors = np.array([a.error_m for a in loop.attempts])
    np.testing.assert_allclose(errors[0], np.hypot(0.066 + 0.02, 0.05), atol=0.01)
    np.testing.assert_allclose(errors[1:], 0.086, atol=0.01)


# -- RetryLoop -----------------------------------------------------------------------------------


def test_a_hit_on_the_first_attempt(make_loop) -> None:
    robot = ScriptedRobot(then=lands_off_by((0.0, 0.0)))
    reported = []
    loop = make_loop(robot)
    assert loop.run(reported.append) is True
    (attempt,) = loop.attempts
    assert reported == loop.attempts
    assert attempt.outcome == "hit" and attempt.number == 1 and attempt.throw_id == 101
    plan = robot.plans[0]
    assert attempt.policy == plan.throw.policy.tolist()
    assert attempt.predicted == attempt.observed == plan.predicted.tolist()
    assert attempt.error_m == pytest.approx(np.linalg.norm(plan.predicted - TARGET))
    assert attempt.error_m <= TAU
    assert attempt.condition == TARGET.tolist()
    json.dumps(asdict(attempt))  # plain lists and numbers, ready for planner/attempts


def test_misses_shift_the_condition_until_a_hit(make_loop, sampler) -> None:
    bias = np.array([0.25, 0.1])  # the model is off by a steady amount here
    loop = make_loop(ScriptedRobot(then=lands_off_by(bias)))
    assert loop.run() is True
    outcomes = [a.outcome for a in loop.attempts]
    assert outcomes[0] == "miss" and outcomes[-1] == "hit" and len(outcomes) <= 3, outcomes
    first, second = loop.attempts[:2]
    # after a miss the next condition is c + (target − observed)
    expected = np.add(first.condition, TARGET - np.asarray(first.observed))
    np.testing.assert_allclose(second.condition, expected)
    np.testing.assert_allclose(second.condition, TARGET - bias, atol=0.1)
    np.testing.assert_allclose(sampler.calls[-1][0], loop.attempts[-1].condition)
    assert first.error_m > TAU >= loop.attempts[-1].error_m


def test_without_adapt_the_condition_stays_the_target(make_loop, sampler) -> None:
    loop = make_loop(ScriptedRobot(then=lands_off_by((0.25, 0.1))), adapt=False, max_attempts=4)
    assert loop.run() is False
    assert [a.outcome for a in loop.attempts] == ["miss"] * 4
    assert all(a.condition == TARGET.tolist() for a in loop.attempts)
    assert all(np.array_equal(c, TARGET) for c in sampler.conditions)


@pytest.mark.parametrize(
    ("offset", "step"),
    # Away from the robot: the other diagonal walks to (0.4, 0.3), where no ball touches down
    # clear of the pedestal, and the loop keeps its condition out at (0.48, 0.3).
    [((2.0, 0.0), (-0.5, 0.0)), ((-1.2, 1.6), (0.3, -0.4))],
    ids=["along-x", "diagonal"],
)
def test_the_condition_shift_is_capped_at_max_shift(make_loop, offset, step) -> None:
    loop = make_loop(
        ScriptedRobot(then=lands_at(off_target(*offset))), max_attempts=3, max_shift=0.5
    )
    assert loop.run() is False
    conditions = np.array([a.condition for a in loop.attempts])
    np.testing.assert_allclose(np.diff(conditions, axis=0), [step, step], atol=1e-12)
    np.testing.assert_allclose(conditions[0], TARGET)


def test_failed_policies_are_never_repeated_and_running_out_is_no_candidate(
    make_planner, make_loop, spread, forward
) -> None:
    pool = spread[:3]
    robot = ScriptedRobot(then=lands_at(off_target(1.0, 0.0)))
    loop = make_loop(robot, make_planner(FixedSampler(pool)), max_attempts=6)
    assert loop.run() is False
    outcomes = [a.outcome for a in loop.attempts]
    assert outcomes == ["miss", "miss", "miss", "no candidate"]
    thrown = np.array([a.policy for a in loop.attempts[:3]])
    # each pool policy once, best predicted first
    np.testing.assert_array_equal(thrown, pool[_distance_order(forward, pool, TARGET)])
    last = loop.attempts[-1]
    assert last.policy is None and last.throw_id == 0 and "no sampled candidate" in last.reason
    assert len(robot.plans) == 3


def test_known_obstacle_blocking_everything_means_no_candidate(
    make_planner, make_loop, spread, forward
) -> None:
    best = spread[_distance_order(forward, spread, TARGET)[0]]
    robot = ScriptedRobot()
    loop = make_loop(
        robot,
        make_planner(FixedSampler(best[None])),
        obstacles=(_flight_blocker(forward, best),),
    )
    assert loop.run() is False
    assert [a.outcome for a in loop.attempts] == ["no candidate"]
    assert robot.plans == []  # nothing was thrown


def test_collisions_and_blocked_balls_are_recorded_and_retried(make_loop) -> None:
    robot = ScriptedRobot(
        [
            ("robot collision", None, "right_w1 touched obstacle/crate"),
            ("ball blocked", off_target(0.05, 0.0), "stopped at 0.90 m height"),
        ],
        then=lands_at(off_target(0.02, 0.0)),
    )
    loop = make_loop(robot)
    assert loop.run() is True
    collision, blocked, hit = loop.attempts
    assert (collision.outcome, collision.reason) == (
        "robot collision",
        "right_w1 touched obstacle/crate",
    )
    assert collision.observed is None and collision.error_m is None
    # A ball blocked within τ of the target is no hit: only a landing counts.
    assert blocked.outcome == "ball blocked" and blocked.error_m == pytest.approx(0.05)
    assert blocked.reason == "stopped at 0.90 m height"
    assert hit.outcome == "hit" and hit.error_m == pytest.approx(0.02)
    # failures other than misses do not move the condition
    assert all(a.condition == TARGET.tolist() for a in loop.attempts)
    assert len({tuple(a.policy) for a in loop.attempts}) == 3


def test_a_lost_driver_ends_the_loop(make_loop) -> None:
    robot = ScriptedRobot(
        [("miss", off_target(0.5, 0.0), ""), ("driver not responding", None, "no status for 1 s")]
    )
    loop = make_loop(robot, max_attempts=5)
    assert loop.run() is False
    assert [a.outcome for a in loop.attempts] == ["miss", "driver not responding"]
    assert loop.attempts[-1].reason == "no status for 1 s"
    assert len(robot.plans) == 2


def test_the_budget_ends_the_loop(make_loop) -> None:
    loop = make_loop(ScriptedRobot(then=lands_at(off_target(0.0, 0.3))), max_attempts=3)
    assert loop.run() is False
    assert [a.number for a in loop.attempts] == [1, 2, 3]
    assert {a.outcome for a in loop.attempts} == {"miss"}


def test_the_seed_makes_the_loop_repeatable(make_loop, make_planner, repertoire) -> None:
    def run(seed: int) -> tuple[list[dict], list]:
        sampler = NearestSampler(*repertoire)
        loop = make_loop(
            ScriptedRobot(then=lands_off_by((0.3, 0.0))),
            make_planner(sampler),
            tolerance=0.01,
            max_attempts=3,
            seed=seed,
        )
        loop.run()
        return [asdict(a) for a in loop.attempts], [seed for _, _, seed in sampler.calls]

    attempts, seeds = run(3)
    assert run(3) == (attempts, seeds)
    other_attempts, other_seeds = run(4)
    assert other_seeds != seeds
    assert [a["policy"] for a in other_attempts] != [a["policy"] for a in attempts]
