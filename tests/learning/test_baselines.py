"""The paper's baselines (lookup, lookup with noise, conditional KDE) on the shipped repertoire."""

from __future__ import annotations

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.learning.baselines import ConditionalKDE, RepertoireLookup
from gpn_hil.throw.policy import validate_policies


@pytest.fixture(scope="module")
def repertoire():
    with np.load(shipped.REPERTOIRE) as data:
        return data["policies"], data["landing"]


def test_lookup_returns_the_nearest_recorded_throws(repertoire, model) -> None:
    policies, landing = repertoire
    lookup = RepertoireLookup(policies, landing, model)
    target = landing[100]
    samples = lookup.sample(target, 10)
    distances = np.linalg.norm(samples.landing[0] - target, axis=1)
    assert distances[0] == 0 and (np.diff(distances) >= 0).all()
    everyone = np.sort(np.linalg.norm(landing[np.isfinite(landing).all(1)] - target, axis=1))
    np.testing.assert_allclose(distances, everyone[:10])
    np.testing.assert_array_equal(samples.policies[0, 0], policies[100])


def test_lookup_noise_stays_in_limits_and_grows_the_spread(repertoire, model, forward) -> None:
    policies, landing = repertoire
    target = landing[200]
    spreads = []
    for noise in (0.0, 0.02, 0.1):
        samples = RepertoireLookup(policies, landing, model, noise=noise).sample(target, 10, 0)
        validate_policies(samples.policies[0], model)
        predicted = forward.predict(samples.policies[0]).landing
        np.testing.assert_allclose(samples.landing[0], predicted, atol=0.03)
        spreads.append(np.linalg.norm(predicted - target, axis=1).mean())
    assert spreads[0] < spreads[1] < spreads[2]


def test_kde_samples_near_the_condition_and_flags_extrapolation(repertoire, model) -> None:
    policies, landing = repertoire
    targets = np.array([landing[300], [9.0, 9.0]])
    everyone = np.median(np.linalg.norm(landing[np.isfinite(landing).all(1)] - targets[0], axis=1))
    medians = []
    for scale in (1.0, 0.25):
        kde = ConditionalKDE(policies, landing, model, bandwidth_scale=scale)
        samples = kde.sample(targets, 200, seed=1)
        validate_policies(samples.policies.reshape(-1, 15), model)
        assert samples.extrapolated.tolist() == [False, True]
        medians.append(np.median(np.linalg.norm(samples.landing[0] - targets[0], axis=1)))
    # Draws land nearer the condition than the repertoire at large, and nearer still with a
    # narrower policy kernel (Scott's rule is broad in 15-D).
    assert medians[1] < 0.15 * everyone and medians[0] < 0.6 * everyone
    again = kde.sample(targets, 200, seed=1)
    np.testing.assert_array_equal(again.policies, samples.policies)


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.zeros(3)])
def test_baselines_refuse_bad_conditions(repertoire, model, bad) -> None:
    for sampler in (RepertoireLookup(*repertoire, model), ConditionalKDE(*repertoire, model)):
        with pytest.raises(ValueError, match="conditions"):
            sampler.sample(bad, 4)
    with pytest.raises(ValueError, match="noise"):
        RepertoireLookup(*repertoire, model, noise=-0.1)


@pytest.mark.slow
def test_bayesopt_starts_at_the_best_qd_throw_and_improves_on_it(
    repertoire, model, emulator
) -> None:
    from gpn_hil.learning.baselines import BayesOptSearch
    from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer

    policies, landing = repertoire
    retimer = ThrowRetimer(model)

    def evaluate(policy):
        throw = retimer.retime(policy)
        if not isinstance(throw, RetimedThrow):
            return None
        result = emulator.execute(throw.trajectory, throw.release_time)
        return result.landing_point if result.landed_on == "floor" else None

    lookup = RepertoireLookup(policies, landing, model)
    # A target between repertoire landings, so the best QD throw misses it a little.
    target = landing[500] + np.array([0.04, -0.03])
    samples = BayesOptSearch(lookup, evaluate).sample(target, 10, seed=0)
    assert samples.policies.shape == (1, 10, 15)
    validate_policies(samples.policies[0], model)
    np.testing.assert_allclose(samples.policies[0, 0], lookup.sample(target, 1).policies[0, 0])
    errors = np.linalg.norm(samples.landing[0] - target, axis=1)
    assert np.nanmin(errors[1:]) < errors[0]  # ten trials find a throw nearer the target
