"""`speed_sensitivity` against Monte-Carlo draws of the forward model it linearises."""

from __future__ import annotations

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import VELOCITIES
from gpn_hil.throw.sensitivity import speed_sensitivity

DRAWS = 4000


@pytest.fixture(scope="module")
def throws() -> np.ndarray:
    """Eight repertoire throws (real ones: they land on the floor in front of the robot)."""
    with np.load(shipped.REPERTOIRE) as data:
        return data["policies"][::1500][:8]


def _monte_carlo_rms(forward: ForwardModel, policy: np.ndarray, sigma: float, seed: int) -> float:
    """Root-mean-square landing shift over DRAWS throws whose joint speeds are each off by an
    independent N(0, σ) relative error."""
    base = forward.predict(policy, validate=False).landing[0]
    drawn = np.repeat(policy[None], DRAWS, axis=0)
    drawn[:, VELOCITIES] *= 1.0 + sigma * np.random.default_rng(seed).standard_normal((DRAWS, 7))
    shift = forward.predict(drawn, validate=False).landing - base
    return float(np.sqrt(np.mean(np.sum(shift**2, axis=1))))


@pytest.mark.parametrize("drag", [False, True])
def test_it_is_the_rms_landing_shift_of_random_joint_speed_errors(model, throws, drag) -> None:
    forward = ForwardModel(model, drag=drag)
    sigma = 0.01  # small, where the linearisation holds
    rows = throws if not drag else throws[:3]  # the drag flight is integrated: slower
    predicted = speed_sensitivity(forward, rows, speed_error=sigma)
    drawn = [_monte_carlo_rms(forward, policy, sigma, seed) for seed, policy in enumerate(rows)]
    # 4000 draws estimate an RMS to about 1 %.
    np.testing.assert_allclose(predicted, drawn, rtol=0.05)
    assert (predicted > 1e-5).all()  # at 1 %: 0.1 mm and up


def test_it_is_zero_without_joint_speed(forward, throws) -> None:
    still = throws[:2].copy()
    still[:, VELOCITIES] = 0.0  # nothing moves at release: no speed to be off
    np.testing.assert_array_equal(speed_sensitivity(forward, still), 0.0)


def test_throws_differ_and_a_broken_row_is_nan_alone(forward, throws) -> None:
    rows = throws.copy()
    rows[1, 9] = np.nan
    values = speed_sensitivity(forward, rows)
    assert np.isnan(values[1]) and np.isfinite(np.delete(values, 1)).all()
    others = speed_sensitivity(forward, np.delete(throws, 1, axis=0))
    np.testing.assert_allclose(np.delete(values, 1), others, rtol=1e-12)
    assert np.nanmax(values) > 1.5 * np.nanmin(values)
