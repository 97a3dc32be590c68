from __future__ import annotations

import numpy as np
import pytest

from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.policy import (
    CubicPlan,
    PolicyValidationError,
    ThrowPolicy,
    plan_violations,
    sample_valid_policies,
    validate_policies,
)


@pytest.fixture
def policies(model: BaxterModel, rng: np.random.Generator) -> np.ndarray:
    return sample_valid_policies(64, model, rng)


def test_eq3_boundary_conditions(model: BaxterModel, policies: np.ndarray) -> None:
    plan = CubicPlan(policies, model.start_pose)
    t_T = policies[:, 14:15]
    times = np.concatenate([np.zeros_like(t_T), t_T], axis=1)  # (N, 2) per plan
    q, qd = plan.positions(times), plan.velocities(times)
    np.testing.assert_allclose(q[:, 0], np.broadcast_to(model.start_pose, (64, 7)), atol=1e-12)
    np.testing.assert_allclose(qd[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(q[:, 1], policies[:, :7], atol=1e-12)
    np.testing.assert_allclose(qd[:, 1], policies[:, 7:14], atol=1e-12)


def test_eq3_coefficients_are_the_papers(model: BaxterModel) -> None:
    theta_T = np.array([0.3, -0.2, 0.1, 1.0, -0.5, 0.8, 0.2])
    theta_dot_T = np.array([1.0, -1.2, 0.4, 0.9, 2.0, -3.0, 1.5])
    t_T = 0.9
    plan = CubicPlan(np.r_[theta_T, theta_dot_T, t_T], model.start_pose)
    a1 = model.start_pose
    a2 = np.zeros(7) * t_T
    a3 = 3 * theta_T - theta_dot_T * t_T - 2 * a2 - 3 * a1
    a4 = theta_T - a1 - a2 - a3
    np.testing.assert_allclose(plan.coefficients[0], np.stack([a1, a2, a3, a4], axis=-1))
    s = 0.37
    expected = a4 * s**3 + a3 * s**2 + a2 * s + a1
    np.testing.assert_allclose(plan.positions(np.array([s * t_T]))[0, 0], expected)


def test_derivatives_match_finite_differences(model: BaxterModel, policies: np.ndarray) -> None:
    plan = CubicPlan(policies, model.start_pose)
    times = np.linspace(0.05, 0.25, 9)
    h = 1e-6
    fd_velocity = (plan.positions(times + h) - plan.positions(times - h)) / (2 * h)
    fd_acceleration = (plan.velocities(times + h) - plan.velocities(times - h)) / (2 * h)
    np.testing.assert_allclose(plan.velocities(times), fd_velocity, atol=1e-6)
    np.testing.assert_allclose(plan.accelerations(times), fd_acceleration, atol=1e-5)


def test_exact_extrema_bound_a_dense_sampling(model: BaxterModel, rng: np.random.Generator) -> None:
    from gpn_hil.throw.policy import policy_lower_upper

    lower, upper = policy_lower_upper(model)
    raw = rng.uniform(lower, upper, size=(200, 15))
    plan = CubicPlan(raw, model.start_pose)
    dense = np.linspace(0, 1, 4001)[None, :] * raw[:, 14:15]
    q, qd = plan.positions(dense), plan.velocities(dense)
    low, high = plan.extreme_positions()
    np.testing.assert_allclose(low, q.min(axis=1), atol=1e-6)
    np.testing.assert_allclose(high, q.max(axis=1), atol=1e-6)
    np.testing.assert_allclose(plan.peak_speeds(), np.abs(qd).max(axis=1), rtol=1e-5, atol=1e-6)


def test_sampled_policies_keep_their_plans_inside_limits(
    model: BaxterModel, policies: np.ndarray
) -> None:
    validate_policies(policies, model)
    assert not plan_violations(CubicPlan(policies, model.start_pose), model).any()


def test_round_trip_vector() -> None:
    vector = np.arange(15, dtype=float) / 10 + 0.1
    assert np.array_equal(ThrowPolicy.from_vector(vector).to_vector(), vector)


def _good(model: BaxterModel) -> np.ndarray:
    return np.r_[model.start_pose, np.zeros(7), 1.0]


@pytest.mark.parametrize(
    ("index", "value", "message"),
    [
        (3, np.nan, r"release_positions\[right_e1\] is nan"),
        (0, 2.0, r"release_positions\[right_s0\] = 2 rad is above the limit 1.702 rad by 0.2983"),
        (10, -1.8, r"release_velocities\[right_e1\] = -1.8 rad/s is below the limit -1.5"),
        (14, 0.0, r"release_time = 0 s must be positive"),
        (14, -0.5, r"release_time = -0.5 s must be positive"),
        (14, 5.0, r"release_time = 5 s is above the limit 2 s by 3 s"),
    ],
)
def test_validation_names_the_field(
    model: BaxterModel, index: int, value: float, message: str
) -> None:
    policy = _good(model)
    policy[index] = value
    with pytest.raises(PolicyValidationError, match=message):
        validate_policies(policy, model)


def test_validation_names_the_row(model: BaxterModel) -> None:
    batch = np.stack([_good(model)] * 3)
    batch[2, 12] = 9.0
    with pytest.raises(PolicyValidationError, match=r"policy 2: release_velocities\[right_w1\]"):
        validate_policies(batch, model)


@pytest.mark.parametrize("shape", [(14,), (3, 16), (2, 3, 15)])
def test_wrong_shape_is_refused(model: BaxterModel, shape: tuple[int, ...]) -> None:
    with pytest.raises(PolicyValidationError, match="shape"):
        validate_policies(np.zeros(shape), model)
