"""Obstacle evidence (`gpn_hil.planning.evidence`) in-process: regions inferred from blocked balls
and robot collisions, the screen that keeps later candidates out of them, the retry loop against
a hidden wall (a fake world that blocks every predicted flight touching it), and the evidence's
wire form."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.cli.demo import WALL
from gpn_hil.interface.requests import (
    AttemptOutcome,
    ClearEvidence,
    EvidenceReport,
    InferredRegion,
    RequestError,
    ThrowRequest,
)
from gpn_hil.learning.generative.base import Samples
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.retiming import ThrowRetimer
from gpn_hil.planning.evidence import PREFIX, Evidence, Region
from gpn_hil.planning.planner import CandidatePlanner, ExecutionDetail, Plan, RetryLoop

BEHIND_THE_WALL = np.array([1.2, -1.0])  # the demo's: the wall stands between it and the robot
TAU = 0.1
SEEDS = range(12)


# -- stand-ins -----------------------------------------------------------------------------------


class NearestSampler:
    """n policies drawn (by `seed`) among the `k` repertoire throws that landed nearest the
    condition: a model that knows nothing of walls."""

    def __init__(self, policies: np.ndarray, landing: np.ndarray, k: int = 96) -> None:
        self.policies, self.landing, self.k = policies, landing, k

    def sample(self, conditions, n: int, seed: int | None = None) -> Samples:
        condition = np.asarray(conditions, float).reshape(2)
        nearest = np.argsort(np.linalg.norm(self.landing - condition, axis=1))[: self.k]
        chosen = np.random.default_rng(seed).choice(nearest, size=n, replace=False)
        return Samples(
            self.policies[chosen][None], self.landing[chosen][None], np.zeros(1, dtype=bool)
        )


def flight(forward, policy: np.ndarray, period: float = 0.001) -> np.ndarray:
    """(T, 3) the drag-free ball centre from release until it is one radius above the floor."""
    position, velocity = forward.release_state(np.asarray(policy)[None])
    t = np.arange(0.0, 5.0, period)
    path = position[0] + velocity[0] * t[:, None]
    path[:, 2] -= 0.5 * forward.model.config.gravity * t**2
    return path[path[:, 2] >= forward.model.ball_radius]


def first_touch(path: np.ndarray, box: BoxObstacle, radius: float) -> np.ndarray | None:
    """Where a ball of `radius` following `path` first touches `box`, or None."""
    gap = np.maximum(np.abs((path - box.center) @ box.rotation()) - box.half_extents, 0.0)
    touch = np.einsum("tj,tj->t", gap, gap) <= radius**2
    return path[touch.argmax()] if touch.any() else None


class HiddenWall:
    """An `execute` callable: a world with a wall nobody told the planner of. A throw whose
    predicted flight touches it is reported "ball blocked" where the ball met it (x, y and the
    height, as the tracker reports it); any other lands where the forward model predicts.
    Records the plans it was sent."""

    def __init__(self, forward, wall: BoxObstacle = WALL) -> None:
        self.forward, self.wall = forward, wall
        self.plans: list[Plan] = []

    def __call__(self, number: int, plan: Plan) -> tuple[int, str, np.ndarray, str]:
        self.plans.append(plan)
        path = flight(self.forward, plan.throw.policy)
        stop = first_touch(path, self.wall, self.forward.model.ball_radius)
        if stop is not None:
            return 100 + number, "ball blocked", stop[:2], f"stopped at {stop[2]:.2f} m height"
        return 100 + number, "miss", plan.predicted, ""


# -- fixtures ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def repertoire() -> tuple[np.ndarray, np.ndarray]:
    with np.load(shipped.REPERTOIRE) as data:
        finite = np.isfinite(data["landing"]).all(axis=1)
        return data["policies"][finite], data["landing"][finite]


@pytest.fixture(scope="module")
def planner(model, repertoire) -> CandidatePlanner:
    return CandidatePlanner(
        NearestSampler(*repertoire), model, candidates=32, check_batch=8, rounds=2, refine=False
    )


@pytest.fixture(scope="module")
def blocked_throw(model, forward, repertoire):
    """(retimed throw, where its ball meets WALL) for a repertoire throw at BEHIND_THE_WALL."""
    policies, landing = repertoire
    retimer = ThrowRetimer(model)
    for i in np.argsort(np.linalg.norm(landing - BEHIND_THE_WALL, axis=1)):
        stop = first_touch(flight(forward, policies[i]), WALL, model.ball_radius)
        throw = retimer.retime(policies[i]) if stop is not None else None
        if throw is not None:
            return throw, stop
    raise AssertionError("no repertoire throw near the target meets the wall")


def _run(planner, forward, seed: int, infer: bool, evidence: Evidence | None = None):
    world = HiddenWall(forward)
    loop = RetryLoop(
        planner, world, BEHIND_THE_WALL, TAU, 10, seed=seed, infer=infer, evidence=evidence
    )
    return loop.run(), loop, world


# -- regions from failures -----------------------------------------------------------------------


def test_a_blocked_ball_gives_a_region_on_the_floor_around_the_stop(model, blocked_throw) -> None:
    throw, stop = blocked_throw
    evidence = Evidence(model)
    region = evidence.learn(
        1, 7, AttemptOutcome.BALL_BLOCKED, throw, stop[:2], f"stopped at {stop[2]:.2f} m height"
    )
    assert region is not None and region.box.name == f"{PREFIX}blocked-1"
    box = region.box
    assert evidence.obstacles == (box,) and evidence.excluded == {box.name: 0}
    low, high = box.aabb()
    assert low[2] == pytest.approx(0.0)  # it stands on the floor
    assert high[2] > stop[2] + model.ball_radius  # and reaches above the stop
    local = (stop - np.asarray(box.center)) @ box.rotation()
    assert (np.abs(local[:2]) <= np.asarray(box.half_extents[:2])).all()  # holds the stop
    # Across the flight: the ball radius and 2 σ (σ defaults to 1 cm) on either side.
    assert box.half_extents[1] == pytest.approx(model.ball_radius + 0.02)
    assert region.record.point == pytest.approx((stop[0], stop[1], round(stop[2], 2)))
    assert (region.record.attempt, region.record.throw_id, region.record.source) == (
        1,
        7,
        "ball blocked",
    )


def test_the_tracker_uncertainty_and_height_size_the_region(model, blocked_throw) -> None:
    throw, stop = blocked_throw
    sharp, vague = Evidence(model), Evidence(model)
    a = sharp.learn(1, 1, AttemptOutcome.BALL_BLOCKED, throw, stop[:2], "", 0.9, 0.001)
    b = vague.learn(1, 1, AttemptOutcome.BALL_BLOCKED, throw, stop[:2], "", 0.6, 0.05)
    assert a is not None and b is not None
    assert a.box.half_extents[1] == pytest.approx(model.ball_radius + 0.002)
    assert b.box.half_extents[1] == pytest.approx(model.ball_radius + 0.1)
    assert a.record.point[2] == 0.9 and b.record.point[2] == 0.6  # the tracker's, not the reason's


@pytest.mark.parametrize(
    ("observed", "height", "sigma", "why"),
    [
        (None, 0.9, 0.01, "no point"),
        ([np.nan, 0.0], 0.9, 0.01, "not two finite numbers"),
        ([50.0, 0.0], 0.9, 0.01, "farther than"),
        ([1.0, -1.0], np.nan, 0.01, "height nan"),
        ([1.0, -1.0], -0.5, 0.01, "height -0.5"),
        ([1.0, -1.0], 1e9, 0.01, "height"),
        ([1.0, -1.0], 0.9, np.inf, "uncertainty inf"),
        ([1.0, -1.0], 0.9, -1.0, "uncertainty -1.0"),
        ([1.0, -1.0], 0.9, 0.5, "uncertainty 0.5"),
    ],
)
def test_a_blocked_report_that_cannot_be_believed_gives_no_region(
    model, blocked_throw, observed, height, sigma, why
) -> None:
    throw, _ = blocked_throw
    evidence = Evidence(model)
    point = None if observed is None else np.array(observed)
    assert evidence.learn(3, 1, "ball blocked", throw, point, "", height, sigma) is None
    assert not evidence.regions and len(evidence.notes) == 1
    assert evidence.notes[0].startswith("attempt 3 (ball blocked)") and why in evidence.notes[0]


def test_without_a_height_the_region_takes_the_predicted_flight_s(model, blocked_throw) -> None:
    throw, stop = blocked_throw
    region = Evidence(model).learn(1, 1, "ball blocked", throw, stop[:2], "no height here")
    assert region is not None
    assert region.record.point[2] == pytest.approx(stop[2], abs=0.02)


def test_a_robot_collision_gives_a_keep_out_box_around_the_link_then(model, blocked_throw) -> None:
    from gpn_hil.robot.geometry import robot_geometry

    throw, _ = blocked_throw
    when = round(0.8 * throw.release_time, 3)
    reason = f"robot-obstacle: robot/r_gripper_r_finger touched obstacle/wall at {when:.3f} s"
    evidence = Evidence(model)
    region = evidence.learn(2, 5, AttemptOutcome.ROBOT_COLLISION, throw, None, reason)
    assert region is not None and region.box.name == f"{PREFIX}collision-1"
    assert region.box.yaw == 0.0
    # The finger at the contact time, in world coordinates, lies inside the box.
    geometry = robot_geometry(model)
    frames = geometry.kinematics.joint_frames(throw.sample(np.array([when]))[0])
    finger = geometry.kinematics.link_pose("r_gripper_r_finger", frames)[0][:3, 3]
    low, high = region.box.aabb()
    assert (low <= finger).all() and (finger <= high).all()
    assert region.record.point == pytest.approx(tuple(finger))
    assert np.ptp([low, high], axis=0).max() < 0.5  # a finger's box, not the arm's
    # The same with the obstacle named first, as another backend may say it.
    swapped = f"obstacle/wall touched robot/r_gripper_r_finger at {when:.3f} s"
    again = Evidence(model).learn(2, 5, "robot collision", throw, None, swapped)
    assert again is not None and again.box.center == region.box.center


def test_a_collision_without_a_link_stands_for_the_gripper(model, blocked_throw) -> None:
    throw, _ = blocked_throw
    when = round(0.8 * throw.release_time, 3)
    evidence = Evidence(model)
    gripper = evidence.learn(1, 1, "robot collision", throw, None, f"contact at {when} s")
    reason = f"robot/r_gripper_r_finger touched obstacle/x at {when} s"
    finger = Evidence(model).learn(1, 1, "robot collision", throw, None, reason)
    assert gripper is not None and finger is not None
    low, high = gripper.box.aabb()
    inner_low, inner_high = finger.box.aabb()
    assert (low <= inner_low + 1e-9).all() and (inner_high <= high + 1e-9).all()


@pytest.mark.parametrize(
    ("reason", "why"),
    [
        ("right_w1 touched obstacle/crate", "no contact time"),
        ("robot-self: robot/right_hand_link touched robot/torso at 0.5 s", "itself"),
        ("robot/torso touched obstacle/wall at 0.5 s", "not a moving link"),
        ("robot/no_such_link touched obstacle/wall at 0.5 s", "not a moving link"),
        ("robot/right_wrist touched obstacle/wall at 99 s", "outside the throw"),
        ("robot/right_wrist touched obstacle/wall at -1 s", "outside the throw"),
        ("robot/right_wrist touched obstacle/wall at nan s", "no contact time"),
    ],
)
def test_a_collision_report_that_cannot_be_believed_gives_no_region(
    model, blocked_throw, reason, why
) -> None:
    throw, _ = blocked_throw
    evidence = Evidence(model)
    assert evidence.learn(1, 1, "robot collision", throw, None, reason) is None
    assert not evidence.regions and why in evidence.notes[0], evidence.notes


def test_a_region_that_would_touch_the_arm_at_the_start_pose_is_not_used(
    model, blocked_throw
) -> None:
    throw, _ = blocked_throw
    evidence = Evidence(model)
    # A contact at t = 0: the link is where every throw starts.
    reason = "robot-obstacle: robot/right_wrist touched obstacle/wall at 0.000 s"
    assert evidence.learn(1, 1, "robot collision", throw, None, reason) is None
    assert "start pose" in evidence.notes[0]


def test_other_outcomes_teach_nothing(model, blocked_throw) -> None:
    throw, stop = blocked_throw
    evidence = Evidence(model)
    for outcome in ("miss", "hit", "not observed", "stopped", "refused"):
        assert evidence.learn(1, 1, outcome, throw, stop[:2], "stopped at 0.90 m height") is None
    assert not evidence.regions and not evidence.notes


def test_the_number_of_regions_is_bounded(model, blocked_throw) -> None:
    throw, stop = blocked_throw
    evidence = Evidence(model, limit=2)
    for attempt in (1, 2, 3):
        evidence.learn(attempt, 1, "ball blocked", throw, stop[:2], "stopped at 0.90 m height")
    assert len(evidence) == 2 and "already 2 regions" in evidence.notes[0]
    evidence.clear()
    assert not evidence.regions and not evidence.notes and not evidence.excluded


# -- screening candidates ------------------------------------------------------------------------


def test_the_screen_drops_flights_through_a_region_and_counts_them(
    model, forward, repertoire, blocked_throw
) -> None:
    throw, stop = blocked_throw
    policies, landing = repertoire
    evidence = Evidence(model)
    reason = f"stopped at {stop[2]:.2f} m height"
    box = evidence.learn(1, 1, "ball blocked", throw, stop[:2], reason)
    assert box is not None
    chosen = policies[np.linalg.norm(landing - BEHIND_THE_WALL, axis=1) < 0.3]
    clear = evidence.screen(*forward.release_state(chosen))
    touching = np.array(
        [first_touch(flight(forward, p), box.box, model.ball_radius) is not None for p in chosen]
    )
    assert touching.any() and (~touching).any()
    np.testing.assert_array_equal(clear, ~touching)
    assert evidence.excluded[box.box.name] == touching.sum()
    # The thrown policy itself goes through its own region.
    assert not evidence.screen(*forward.release_state(throw.policy[None]))[0]


def test_without_regions_the_screen_and_the_plan_are_unchanged(model, planner, repertoire) -> None:
    empty = Evidence(model)
    assert empty.screen(np.zeros((3, 3)), np.zeros((3, 3))).all() and not empty.excluded
    plain = planner.plan(BEHIND_THE_WALL, BEHIND_THE_WALL, rng=np.random.default_rng(4))
    with_empty = planner.plan(
        BEHIND_THE_WALL, BEHIND_THE_WALL, rng=np.random.default_rng(4), evidence=empty
    )
    assert plain is not None and with_empty is not None
    np.testing.assert_array_equal(plain.throw.policy, with_empty.throw.policy)
    assert with_empty.screened == 0


def test_the_plan_hands_the_regions_to_python_fcl(model, planner, blocked_throw) -> None:
    """A keep-out region the arm's path crosses refuses candidates in the fcl check (not only in
    the flight screen), and the region is charged with them."""
    throw, _ = blocked_throw
    evidence = Evidence(model)
    # The wrist halfway through the approach: where the arm goes on the way to this target.
    reason = f"robot/right_wrist touched obstacle/wall at {0.5 * throw.release_time:.3f} s"
    region = evidence.learn(1, 1, "robot collision", throw, None, reason)
    assert region is not None
    screen, by_flight = evidence.screen, []

    def counted(position: np.ndarray, velocity: np.ndarray, charge=None) -> np.ndarray:
        clear = screen(position, velocity, charge)
        by_flight.append(int((~clear).sum()))
        return clear

    evidence.screen = counted  # type: ignore[method-assign]
    plan = planner.plan(
        BEHIND_THE_WALL, BEHIND_THE_WALL, rng=np.random.default_rng(0), evidence=evidence
    )
    assert plan is not None
    assert CollisionChecker(model, (region.box,)).check(plan.throw).collision_free
    assert evidence.excluded[region.box.name] == plan.screened > sum(by_flight)


def test_a_refining_planner_moves_candidates_out_of_the_regions(
    model, forward, repertoire, blocked_throw
) -> None:
    """The refiner gets the regions as obstacles; the sampled candidates it had to move out of
    them count as kept out, and what it refined is screened again."""
    throw, stop = blocked_throw
    evidence = Evidence(model)
    region = evidence.learn(1, 1, "ball blocked", throw, stop[:2], "stopped at 0.90 m height")
    assert region is not None
    refining = CandidatePlanner(
        NearestSampler(*repertoire), model, candidates=32, check_batch=8, rounds=2
    )
    plan = refining.plan(
        BEHIND_THE_WALL, BEHIND_THE_WALL, rng=np.random.default_rng(0), evidence=evidence
    )
    assert plan is not None and plan.screened == evidence.excluded[region.box.name] > 0
    assert first_touch(flight(forward, plan.throw.policy), region.box, model.ball_radius) is None


# -- the retry loop against a hidden wall --------------------------------------------------------


def test_evidence_finds_the_hidden_wall_and_throws_around_it(planner, forward) -> None:
    runs = [_run(planner, forward, seed, infer=True) for seed in SEEDS]
    assert all(hit for hit, _, _ in runs)
    attempts = [len(loop.attempts) for _, loop, _ in runs]
    # Measured over these seeds: 1-3 attempts with evidence (median 2), 1-5 without.
    assert np.median(attempts) <= 2 and max(attempts) <= 3, attempts
    for _, loop, world in runs:
        outcomes = [a.outcome for a in loop.attempts]
        assert set(outcomes[:-1]) <= {AttemptOutcome.BALL_BLOCKED}
        assert len(loop.evidence) == outcomes.count(AttemptOutcome.BALL_BLOCKED)
        # Every throw after a region was inferred stays out of all regions inferred before it.
        for k, plan in enumerate(world.plans):
            earlier = loop.evidence.regions[:k]
            path = flight(forward, plan.throw.policy)
            for region in earlier:
                assert first_touch(path, region.box, forward.model.ball_radius) is None
        # What each attempt's plan screened is what the regions counted.
        assert sum(p.screened for p in world.plans) == sum(loop.evidence.excluded.values())


def test_evidence_takes_fewer_attempts_than_learning_nothing(planner, forward) -> None:
    with_evidence = [len(_run(planner, forward, s, True)[1].attempts) for s in SEEDS]
    without = [len(_run(planner, forward, s, False)[1].attempts) for s in SEEDS]
    # The first attempt knows nothing either way: the same throw.
    assert all(w >= e for w, e in zip(without, with_evidence, strict=True)), (
        without,
        with_evidence,
    )
    assert sum(without) > sum(with_evidence) and np.median(without) > 2


def test_the_first_attempt_is_the_same_with_or_without_evidence(planner, forward) -> None:
    for seed in (0, 1, 2):
        _, _, learning = _run(planner, forward, seed, True)
        _, _, plain = _run(planner, forward, seed, False)
        np.testing.assert_array_equal(learning.plans[0].throw.policy, plain.plans[0].throw.policy)


def test_kept_evidence_avoids_the_wall_from_the_first_attempt(model, planner, forward) -> None:
    kept = Evidence(model)
    hit, loop, _ = _run(planner, forward, 0, True, kept)
    assert hit and AttemptOutcome.BALL_BLOCKED in [a.outcome for a in loop.attempts]
    regions = len(kept)
    # The next request with the same evidence: the blocked throws are screened out at once.
    hit, loop, _ = _run(planner, forward, 0, True, kept)
    assert hit and [a.outcome for a in loop.attempts] == [AttemptOutcome.HIT]
    assert len(kept) == regions


def test_a_detailed_execution_sizes_the_region_from_the_tracker(model, planner, forward) -> None:
    world = HiddenWall(forward)

    def execute(number: int, plan: Plan) -> ExecutionDetail:
        throw_id, outcome, observed, reason = world(number, plan)
        height = float(reason.split()[2]) if outcome == "ball blocked" else None
        return ExecutionDetail(throw_id, AttemptOutcome(outcome), observed, reason, height, 0.002)

    loop = RetryLoop(planner, execute, BEHIND_THE_WALL, TAU, 10, seed=0)
    assert loop.run()
    assert loop.evidence is not None and loop.evidence.regions
    assert loop.evidence.regions[0].box.half_extents[1] == pytest.approx(model.ball_radius + 0.004)


def test_no_candidate_clear_of_the_regions_says_so(model, planner, forward) -> None:
    evidence = Evidence(model)
    # A region over the floor all around the target (and clear of the arm's start pose).
    box = BoxObstacle(f"{PREFIX}everything", (1.4, -1.0, 0.4), (0.3, 1.5, 0.4))
    evidence.regions.append(
        Region(
            box,
            InferredRegion(
                box.name, AttemptOutcome.BALL_BLOCKED, "", 1, 1, (1.4, -1.0, 0.4), "made up"
            ),
        )
    )
    evidence.excluded[box.name] = 0
    world = HiddenWall(forward)
    loop = RetryLoop(planner, world, BEHIND_THE_WALL, TAU, 3, seed=0, evidence=evidence)
    assert not loop.run() and not world.plans
    assert loop.attempts[-1].outcome == AttemptOutcome.NO_CANDIDATE
    assert loop.attempts[-1].reason.endswith("and the 1 inferred region(s)")


# -- the wire form -------------------------------------------------------------------------------


def _report(model, blocked_throw) -> EvidenceReport:
    throw, stop = blocked_throw
    evidence = Evidence(model)
    blocked = "stopped at 0.90 m height"
    evidence.learn(2, 9, "ball blocked", throw, stop[:2], blocked, request_id="r1")
    evidence.learn(3, 10, "robot collision", throw, None, "contact")
    evidence.excluded[evidence.regions[0].box.name] = 41
    return evidence.report("r1", 3, kept=True)


def test_the_evidence_report_round_trips(model, blocked_throw) -> None:
    report = _report(model, blocked_throw)
    again = EvidenceReport.decode(report.encode())
    assert again == report
    assert again.obstacles.obstacles[0].name == "inferred/blocked-1"
    assert again.regions[0].excluded == 41 and again.regions[0].request_id == "r1"
    assert len(again.notes) == 1 and "no contact time" in again.notes[0]
    (line, note) = again.summary()
    assert "kept 41 candidates out of the blocked region at" in line
    assert note.startswith("  no region: attempt 3 (robot collision)")


def _mutated(model, blocked_throw, change) -> bytes:
    data = json.loads(_report(model, blocked_throw).encode())
    change(data)
    return json.dumps(data).encode()


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda d: d.update(version=2), "unsupported version"),
        (lambda d: d.update(colour="red"), "unknown field"),
        (lambda d: d.pop("regions"), "missing field"),
        (lambda d: d.update(attempt=-1), "attempt must be"),
        (lambda d: d.update(attempt=True), "attempt must be a whole number"),
        (lambda d: d.update(kept="yes"), "kept must be true or false"),
        (lambda d: d.update(request_id=3), "request_id must be a string"),
        (lambda d: d.update(obstacles={"format": "x"}), "not a gpn-hil/obstacle-map"),
        (lambda d: d["regions"].pop(), "regions must name the map's boxes"),
        (lambda d: d["regions"].append(dict(d["regions"][0])), "regions must name"),
        (lambda d: d["regions"][0].update(name="other"), "regions must name"),
        (lambda d: d["regions"][0].update(source="hit"), "source must be one of"),
        (lambda d: d["regions"][0].update(point=[1, 2]), "point must be three numbers"),
        (lambda d: d["regions"][0].update(point=[1, 2, "nan"]), "finite number"),
        (lambda d: d["regions"][0].update(excluded=-3), "excluded ≥ 0"),
        (lambda d: d["regions"][0].update(extra=1), "unknown field"),
        (lambda d: d["regions"].__setitem__(0, "text"), "a region must be a JSON object"),
        (lambda d: d.update(notes=["x"] * 101), "at most 100 notes"),
        (lambda d: d.update(notes=["x" * 1001]), "at most 1000 characters"),
        (lambda d: d.update(notes="text"), "must be lists"),
    ],
)
def test_a_malformed_evidence_report_is_refused(model, blocked_throw, change, reason) -> None:
    with pytest.raises(RequestError, match=reason):
        EvidenceReport.decode(_mutated(model, blocked_throw, change))


def test_clear_and_keep_evidence_messages() -> None:
    assert ClearEvidence.decode(ClearEvidence().encode()) == ClearEvidence()
    with pytest.raises(RequestError, match="unknown field"):
        ClearEvidence.decode(b'{"version": 1, "everything": true}')
    with pytest.raises(RequestError, match="not JSON"):
        ClearEvidence.decode(b"\xff")
    request = ThrowRequest("r", (1.0, -1.0), keep_evidence=True)
    assert ThrowRequest.decode(request.encode()).keep_evidence is True
    plain = b'{"version": 1, "request_id": "r", "target": [1, 0]}'
    assert ThrowRequest.decode(plain).keep_evidence is False
    with pytest.raises(RequestError, match="keep_evidence must be true or false"):
        ThrowRequest.decode(plain[:-1] + b', "keep_evidence": 1}')
