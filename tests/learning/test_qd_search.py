"""The QD search in-process (`QDSearch`, `ThrowEvaluator`), on a tiny CMA-MAE archive: what it
keeps is valid, retimable and collision-free, described by the forward model, and seeded."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.learning.qd_search import INVALID, MAX_SPEED, QDSearch, SearchConfig, throw_measures
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.throw.policy import validate_policies

# 144 cells, one CMA-ES and one Gaussian emitter of 8 each: 16 throws per step.
TINY = SearchConfig(cells=(6, 6, 2, 2), emitters=1, batch_size=8, gaussian_emitters=1, seed=0)
STEPS = 8


def run_search(model, seeds: np.ndarray, config: SearchConfig = TINY) -> QDSearch:
    search = QDSearch(model, config, seeds)
    for _ in range(STEPS):
        search.step()
    return search


@pytest.fixture(scope="module")
def seeds() -> np.ndarray:
    """Two valid throws to start the emitters from (the shipped repertoire's)."""
    with np.load(shipped.REPERTOIRE) as data:
        return data["policies"][[0, 7500]]


@pytest.fixture(scope="module")
def search(model, seeds) -> QDSearch:
    return run_search(model, seeds)


@pytest.fixture(scope="module")
def elites(search) -> dict[str, np.ndarray]:
    return search.elites()


def test_the_archive_fills(search, elites) -> None:
    count = len(elites["cell"])
    assert count >= 10, search.stats()  # grown well past the two seeds
    assert search.elite_count() == count
    assert len(np.unique(elites["cell"])) == count and np.all(np.diff(elites["cell"]) > 0)
    stats = search.stats()
    assert stats["cells"] == 144 and stats["elites"] == count
    assert stats["coverage"] == pytest.approx(count / 144)
    assert stats["qd_score"] == pytest.approx(elites["objective"].sum())
    assert stats["evaluations"] == STEPS * 16
    assert 0 < search.valid_share() <= 1


def test_kept_throws_are_valid_retimable_and_collision_free(model, forward, elites) -> None:
    policies = elites["policies"]
    validate_policies(policies, model)  # inside Baxter's limits
    throws = ThrowRetimer(model).retime_many(policies)
    assert all(isinstance(t, RetimedThrow) for t in throws), throws
    reports = CollisionChecker(model).check_many(throws)
    assert all(r.collision_free for r in reports), [r.first for r in reports]
    speed = np.linalg.norm(forward.predict(policies).release_velocity, axis=1)
    np.testing.assert_allclose(elites["objective"], MAX_SPEED - speed, rtol=1e-6)
    assert (elites["objective"] >= 0).all()


def test_descriptors_are_what_the_forward_model_says(model, forward, search, elites) -> None:
    prediction = forward.predict(elites["policies"])
    measures = elites["measures"]
    np.testing.assert_allclose(
        measures, throw_measures(prediction, model.config.gravity), atol=1e-6
    )
    np.testing.assert_allclose(measures[:, :2], prediction.landing, atol=1e-6)
    # apex: the top of the predicted flight; heading offset: velocity against landing bearing
    top = forward.ball_waypoints(prediction)[..., 2].max(axis=1)
    assert (top <= measures[:, 2] + 1e-9).all() and (measures[:, 2] - top < 0.01).all()
    velocity = prediction.release_velocity[:, :2]
    bearing = prediction.landing / np.linalg.norm(prediction.landing, axis=1, keepdims=True)
    cosine = (velocity * bearing).sum(axis=1) / np.linalg.norm(velocity, axis=1)
    np.testing.assert_allclose(np.cos(measures[:, 3]), cosine, atol=1e-6)
    # each elite sits in the cell its measures fall in
    np.testing.assert_array_equal(search.result.index_of(measures), elites["cell"])


def test_invalid_candidates_get_the_invalid_objective(model, forward, search) -> None:
    evaluator = search.evaluator
    solutions = np.random.default_rng(3).uniform(size=(40, 15))
    evaluation = evaluator.evaluate(solutions)
    assert evaluation.valid.any() and not evaluation.valid.all()
    policies = evaluator.to_policies(solutions)
    throws = ThrowRetimer(model).retime_many(policies)
    checker = CollisionChecker(model)
    for throw, valid in zip(throws, evaluation.valid, strict=True):
        executable = isinstance(throw, RetimedThrow)
        assert valid == (executable and checker.check(throw).collision_free)
    np.testing.assert_array_equal(evaluation.objective[~evaluation.valid], INVALID)
    speed = np.linalg.norm(forward.predict(policies).release_velocity, axis=1)
    np.testing.assert_allclose(
        evaluation.objective[evaluation.valid], MAX_SPEED - speed[evaluation.valid]
    )


def test_solutions_map_onto_the_policy_limits(search) -> None:
    evaluator = search.evaluator
    np.testing.assert_array_equal(evaluator.to_policies(np.zeros((1, 15)))[0], evaluator.lower)
    np.testing.assert_array_equal(evaluator.to_policies(np.full((1, 15), 2.0))[0], evaluator.upper)
    solutions = np.random.default_rng(0).uniform(size=(5, 15))
    round_trip = evaluator.to_solutions(evaluator.to_policies(solutions))
    np.testing.assert_allclose(round_trip, solutions, atol=1e-12)


def test_the_same_seed_gives_the_same_archive(model, seeds, elites) -> None:
    again = run_search(model, seeds).elites()
    assert again.keys() == elites.keys()
    for key, value in elites.items():
        np.testing.assert_array_equal(again[key], value, err_msg=key)


def test_another_seed_gives_another_archive(model, seeds, elites) -> None:
    other = run_search(model, seeds, replace(TINY, seed=1)).elites()
    assert not np.array_equal(other["policies"], elites["policies"])
    assert len(other["cell"]) > 0
