"""`CandidateRefiner` on candidates from the shipped repertoire: onto a target, inside the policy
box and the joint range, close to where they started, over a wall across their flight and off
the robot's own torso (as ruckig and python-fcl see it)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gpn_hil import shipped
from gpn_hil.experiments.context import target_grid
from gpn_hil.learning.generative import load_sampler
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.planning.refine import CandidateRefiner
from gpn_hil.robot.geometry import fold_limits
from gpn_hil.throw.policy import policy_lower_upper, validate_policies
from gpn_hil.throw.torch_model import TorchForwardModel

# Spread over the landing area: dense (1.0, −0.5), behind-right (−1.0, −1.0), far (2.0, −1.5),
# to the left (1.5, 0.5).
TARGETS = [(1.0, -0.5), (-1.0, -1.0), (2.0, -1.5), (1.5, 0.5)]


@pytest.fixture(scope="module")
def repertoire() -> tuple[np.ndarray, np.ndarray]:
    with np.load(shipped.REPERTOIRE) as data:
        return data["policies"], data["landing"]


@pytest.fixture(scope="module")
def refiner(model) -> CandidateRefiner:
    return CandidateRefiner(model)


def nearby(repertoire, target, count: int, seed: int = 0) -> np.ndarray:
    """`count` repertoire policies that land 0.1–0.5 m from `target`."""
    policies, landing = repertoire
    distance = np.linalg.norm(landing - np.asarray(target), axis=1)
    pool = np.flatnonzero((distance > 0.1) & (distance < 0.5))
    return policies[np.random.default_rng(seed).choice(pool, count, replace=False)]


def unit_change(model, after: np.ndarray, before: np.ndarray) -> np.ndarray:
    """Pairwise (rows of `after`) × (rows of `before`) distances divided by the box widths."""
    lower, upper = policy_lower_upper(model)
    return np.linalg.norm((after[:, None] - before[None]) / (upper - lower), axis=-1)


def checked(model, policies: np.ndarray, obstacles: tuple[BoxObstacle, ...]) -> np.ndarray:
    """(N,) which policies ruckig retimes and python-fcl finds clear of `obstacles`."""
    throws = ThrowRetimer(model).retime_many(policies)
    executable = [i for i, t in enumerate(throws) if isinstance(t, RetimedThrow)]
    reports = CollisionChecker(model, obstacles).check_many([throws[i] for i in executable])
    clear = np.zeros(len(policies), dtype=bool)
    clear[executable] = [report.collision_free for report in reports]
    return clear


def wall_across(
    forward,
    policies: np.ndarray,
    target: np.ndarray,
    at: float = 0.75,
    above: float = 0.05,
    half_width: float = 0.6,
) -> BoxObstacle:
    """A 5 cm wall across the robot–target line at `at` of the way, `above` taller than the
    median height at which the policies' flights cross there (by default most hit it, and most
    could clear it)."""
    target = np.asarray(target, float)
    direction = target / np.linalg.norm(target)
    at = at * np.linalg.norm(target)
    flights = forward.ball_waypoints(forward.predict(policies), 128)
    along = flights[..., :2] @ direction
    heights = [np.interp(at, a, f[:, 2]) for a, f in zip(along, flights, strict=True)]
    top = float(np.median(heights)) + above
    return BoxObstacle(
        "wall",
        (*(at * direction), top / 2),
        (0.025, half_width, top / 2),
        float(np.arctan2(direction[1], direction[0])),
    )


@pytest.mark.parametrize("target", TARGETS)
def test_refined_candidates_land_on_the_target(refiner, repertoire, forward, model, target):
    start = nearby(repertoire, target, 64)
    refined = refiner.refine(start, np.array(target))
    validate_policies(refined.policies, model)
    landing = forward.predict(refined.policies).landing
    np.testing.assert_allclose(refined.landing, landing, atol=1e-12)
    error = np.linalg.norm(landing - target, axis=1)
    assert error.max() <= 0.01, np.sort(error)[-5:]
    np.testing.assert_allclose(refined.error, error, atol=1e-12)
    assert ((refined.start_error > 0.1) & (refined.start_error < 0.5)).all()
    assert refined.in_range.all()
    assert np.isinf(refined.clearance).all()  # no obstacles


@pytest.mark.parametrize("target", TARGETS)
def test_refined_candidates_stay_close_and_distinct(refiner, repertoire, model, target) -> None:
    start = nearby(repertoire, target, 64)
    refined = refiner.refine(start, np.array(target))
    # Root-mean-square change per component, in box widths: a median of 2.5 % (5.7 % for the
    # throws backward to (−1, −1), whose landing is the most sensitive), 15 % at most.
    assert np.median(refined.change) < 0.08 and refined.change.max() < 0.2
    np.testing.assert_allclose(
        np.diag(unit_change(model, refined.policies, start)), refined.change * np.sqrt(15)
    )
    # Distinct candidates stay as far apart: no pair closes in by half, and the typical pair
    # is as far apart as before.
    pairs = np.triu_indices(len(start), 1)
    ratio = (
        unit_change(model, refined.policies, refined.policies)[pairs]
        / (unit_change(model, start, start)[pairs])
    )
    assert ratio.min() > 0.5 and 0.9 < np.median(ratio) < 1.1


def test_refined_candidates_are_executable(refiner, repertoire, model) -> None:
    start = np.concatenate([nearby(repertoire, target, 16, seed=1) for target in TARGETS])
    targets = np.repeat(TARGETS, 16, axis=0)
    policies = np.concatenate(
        [refiner.refine(start[k : k + 16], targets[k]).policies for k in range(0, 64, 16)]
    )
    throws = ThrowRetimer(model).retime_many(policies)
    assert sum(isinstance(t, RetimedThrow) for t in throws) >= 62


def test_a_candidate_on_the_target_is_left_alone(refiner, repertoire, forward) -> None:
    policies, _ = repertoire
    # Repertoire policies well inside the box, so that the box margin does not clip them, and
    # clear of the robot's own body by the refiner's margin, so that nothing needs pushing.
    inside = np.flatnonzero(((policies > refiner.lower) & (policies < refiner.upper)).all(axis=1))
    inside = inside[:20]
    clear = inside[refiner.body_clearance(policies[inside]) >= refiner.body_margin]
    assert len(clear) >= 3
    for policy in policies[clear[:3]]:
        landing = forward.predict(policy).landing[0]
        refined = refiner.refine(policy[None], landing)
        np.testing.assert_array_equal(refined.policies[0], policy)
        assert refined.change[0] == 0.0 and refined.error[0] < 1e-12


def test_the_landing_jacobian_is_torch_autograds(refiner, repertoire, model) -> None:
    start = nearby(repertoire, TARGETS[0], 32)
    landing, jacobian = refiner.landing_jacobian(start)
    torch_model = TorchForwardModel(model, dtype=torch.float64)
    leaf = torch.as_tensor(start).requires_grad_()
    expected, _ = torch_model.landing(leaf)
    rows = [torch.autograd.grad(expected[:, k].sum(), leaf, retain_graph=True)[0] for k in (0, 1)]
    np.testing.assert_allclose(landing, expected.detach().numpy(), atol=1e-12)
    np.testing.assert_allclose(jacobian, torch.stack(rows, dim=1).numpy(), atol=1e-10)


@pytest.mark.parametrize("target", [(2.0, -1.5), (1.5, -2.0)])
def test_refinement_takes_the_flight_over_a_known_wall(
    refiner, repertoire, forward, model, target
) -> None:
    start = nearby(repertoire, target, 48)
    wall = wall_across(forward, start, np.array(target))
    raw = checked(model, start, (wall,))
    assert (~raw).sum() >= 24  # most of the candidates as sampled hit the wall

    refined = refiner.refine(start, np.array(target), (wall,))
    before = refiner.clearance(start, (wall,))
    assert np.median(before) < 0 < np.median(refined.clearance)
    # No candidate ends nearer the wall than it started, unless it clears it by the margin.
    assert (refined.clearance >= np.minimum(before, refiner.margin) - 1e-3).all()
    passed = checked(model, refined.policies, (wall,))
    assert (passed & ~raw).sum() >= 0.8 * (~raw).sum()
    assert (passed | ~raw).all()  # none that cleared the wall as sampled now fails
    assert refined.error[passed].max() <= 0.01
    assert refined.change.max() < 0.2

    # Knowing nothing of the wall, the refinement only lands the candidates.
    blind = refiner.refine(start, np.array(target))
    assert checked(model, blind.policies, (wall,)).sum() < passed.sum()


def test_a_wall_too_tall_for_the_steps_is_cleared_by_a_higher_arc(
    repertoire, forward, model
) -> None:
    # A 3 m wide wall halfway out, 0.3 m above the median flight: the null-space steps, which
    # hold the landing, get few flights over it; the lift's higher arcs get more.
    target = np.array((2.0, -1.5))
    start = nearby(repertoire, target, 48)
    wall = wall_across(forward, start, target, at=0.5, above=0.3, half_width=1.5)
    assert not checked(model, start, (wall,)).any()
    passed = {}
    for rounds in (0, 5):
        refined = CandidateRefiner(model, lift_rounds=rounds).refine(start, target, (wall,))
        passed[rounds] = checked(model, refined.policies, (wall,)) & (refined.error <= 0.01)
    assert passed[5].sum() >= max(8, 2 * passed[0].sum())


def first_collisions(model, policies: np.ndarray) -> list[str]:
    """Per policy: 'refused', 'free' or the other side of its first fcl collision."""
    throws = ThrowRetimer(model).retime_many(policies)
    executable = [i for i, t in enumerate(throws) if isinstance(t, RetimedThrow)]
    reports = CollisionChecker(model).check_many([throws[i] for i in executable])
    verdict = ["refused"] * len(policies)
    for i, report in zip(executable, reports, strict=True):
        verdict[i] = "free" if report.collision_free else report.events[0].second
    return verdict


@pytest.fixture(scope="module")
def projected_gpn_samples(repertoire) -> tuple[np.ndarray, np.ndarray]:
    """(T, 4, 15) samples of the GPN trained through the landing projection, whose raw throws
    often swing the upper elbow into the torso, and their (T, 2) grid targets."""
    targets = target_grid(repertoire[1], 5)
    return load_sampler(shipped.GPN_PROJECTION).sample(targets, 4, seed=0).policies, targets


def test_the_body_proxy_sees_what_fcl_finds_on_the_torso(
    refiner, model, projected_gpn_samples
) -> None:
    samples = projected_gpn_samples[0].reshape(-1, 15)
    verdict = np.array(first_collisions(model, samples))
    body = refiner.body_clearance(samples)
    torso = verdict == "robot/torso"
    assert torso.sum() >= 5
    assert (body[torso] < 0).mean() >= 0.75
    assert (body[verdict == "free"] >= 0).mean() >= 0.85


def test_refinement_keeps_the_arm_off_its_torso(refiner, model, projected_gpn_samples) -> None:
    samples, targets = projected_gpn_samples
    refined = [refiner.refine(p, t) for p, t in zip(samples, targets, strict=True)]
    before = first_collisions(model, samples.reshape(-1, 15))
    after = first_collisions(model, np.concatenate([r.policies for r in refined]))
    assert before.count("robot/torso") >= 5
    assert after.count("robot/torso") <= before.count("robot/torso") / 2
    assert after.count("free") > before.count("free")
    body = np.concatenate([r.body_clearance for r in refined])
    assert (body >= 0).mean() >= 0.9


def test_the_feasibility_shortfall_penalises_what_fcl_and_ruckig_refuse(
    refiner, model, projected_gpn_samples
) -> None:
    samples = projected_gpn_samples[0].reshape(-1, 15)
    penalty, gradient = refiner.feasibility_shortfall(samples)
    assert penalty.shape == (len(samples),) and gradient.shape == samples.shape
    assert (penalty >= 0).all()
    # The torso collisions python-fcl finds are penalised; most fcl-free, retimed throws not.
    verdict = np.array(first_collisions(model, samples))
    assert (penalty[verdict == "robot/torso"] > 0).mean() >= 0.75
    good = checked(model, samples, ())
    assert (penalty[good] == 0).mean() >= 0.6
    assert np.all(gradient[penalty == 0] == 0)
    # The gradient is the penalty's, by central differences along random directions.
    rng = np.random.default_rng(0)
    short = np.flatnonzero(penalty > 0)[:12]
    step = 1e-6 * refiner.width
    analytic, numeric = [], []
    for row in short:
        direction = rng.normal(size=15) * step
        up, _ = refiner.feasibility_shortfall(samples[row] + direction)
        down, _ = refiner.feasibility_shortfall(samples[row] - direction)
        numeric.append((up[0] - down[0]) / 2)
        analytic.append(gradient[row] @ direction)
    # Exact where only the range's run-up and extremum are short; within 10 % where the
    # refiner's linearisation holds something fixed (the follow-through's shared stop time, a
    # hull's nearest face), as its null-space steps take it.
    analytic, numeric = np.array(analytic), np.array(numeric)
    relative = np.abs(analytic - numeric) / np.maximum(np.abs(numeric), 1e-15)
    assert (relative < 1e-6).sum() >= 3 and relative.max() < 0.1, relative
    # A small step against the gradient lowers it.
    lowered, _ = refiner.feasibility_shortfall(
        samples[short] - 0.01 * gradient[short] / np.linalg.norm(gradient[short], axis=1)[:, None]
    )
    assert np.mean(lowered < penalty[short]) >= 0.9


def test_a_target_at_the_pedestal_is_aimed_where_a_ball_can_touch_down(refiner, model) -> None:
    # (−0.50, −0.20) is a grid target at the pedestal's back face (x = −0.50): a ball landing
    # on it would touch the pedestal. Its touchdown point is pushed out behind the face, and
    # the refined throws land there, fcl-free.
    target = np.array((-0.50, -0.20))
    aim = refiner.touchdown_points.aim
    point = aim(target)
    reach = model.ball_radius + refiner.touchdown_points.clearance
    assert point[0] <= -0.50 - reach + 1e-3 and point[1] == pytest.approx(target[1])
    np.testing.assert_array_equal(aim(point), point)  # clear: left where it is
    np.testing.assert_array_equal(aim(np.array(TARGETS[0])), TARGETS[0])
    samples = load_sampler(shipped.GPN_PROJECTION).sample(target[None], 10, seed=0).policies[0]
    refined = refiner.refine(samples, target)
    np.testing.assert_array_equal(refined.touchdown, point)
    assert first_collisions(model, refined.policies).count("free") >= 8
    np.testing.assert_allclose(refined.error, np.linalg.norm(point - target), atol=2e-3)


def test_the_range_proxy_agrees_with_ruckig_on_refined_samples(refiner, model, repertoire):
    """`in_range` is the refiner's stand-in for ruckig's range check (narrowed by the elbow's
    fold, which ruckig does not know): a candidate it passes is one ruckig retimes. Raw GPN
    samples refined onto the grid's targets swing far enough that ruckig's run-up to the
    release speed leaves the range for some (9 of 250 passed without the run-up in the proxy);
    with it, the two agree."""
    targets = target_grid(repertoire[1], 5)
    samples = load_sampler(shipped.GPN_PROJECTION).sample(targets, 10, seed=0).policies
    refined = [refiner.refine(p, t) for p, t in zip(samples, targets, strict=True)]
    policies = np.concatenate([r.policies for r in refined])
    in_range = np.concatenate([r.in_range for r in refined])
    throws = ThrowRetimer(model).retime_many(policies)
    retimed = np.array([isinstance(t, RetimedThrow) for t in throws])
    assert retimed[in_range].mean() >= 0.995, (in_range.sum(), retimed[in_range].sum())
    # ruckig does not know the fold: a throw it retimes through the fold is not in range.
    lower, upper = fold_limits(model)
    unfolded = np.array(
        [
            not isinstance(t, RetimedThrow)
            or ((t.trajectory.positions >= lower) & (t.trajectory.positions <= upper)).all()
            for t in throws
        ]
    )
    assert unfolded.mean() >= 0.95
    assert (in_range == retimed)[unfolded].mean() >= 0.99


def test_the_body_can_be_left_to_fcl(model, projected_gpn_samples) -> None:
    samples, targets = projected_gpn_samples
    blind = CandidateRefiner(model, avoid_body=False)
    refined = blind.refine(samples[0], targets[0])
    assert np.isinf(refined.body_clearance).all()
    assert np.isinf(blind.body_clearance(samples[0])).all()


def test_settings_out_of_range_are_refused(model) -> None:
    with pytest.raises(ValueError, match="lift rounds"):
        CandidateRefiner(model, lift_rounds=-1)
    with pytest.raises(ValueError, match="margins"):
        CandidateRefiner(model, touchdown_clearance=-0.01)


def test_refine_checks_shapes(refiner) -> None:
    with pytest.raises(ValueError, match="policies must be"):
        refiner.refine(np.zeros(15), np.zeros(2))
    with pytest.raises(ValueError, match="target"):
        refiner.refine(np.zeros((2, 15)), np.zeros(3))


def test_clearance_without_obstacles_is_infinite(refiner, repertoire) -> None:
    start = nearby(repertoire, TARGETS[0], 4)
    assert np.isinf(refiner.clearance(start, ())).all()
