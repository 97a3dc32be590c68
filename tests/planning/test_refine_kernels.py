"""The refiner's numba kernels: the landing step and the joint range against the numpy forms they
replaced (kept here as the reference), on repertoire policies and on the cases their branches
are for (components at the box's limits, joints at rest, a Jacobian with no free column); the
chain against the numpy forward model's release state and its finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.planning.refine import CandidateRefiner
from gpn_hil.planning.refine_kernels import landing_steps, range_shortfalls, release_chain
from gpn_hil.robot.geometry import fold_limits
from gpn_hil.robot.kinematics import ArmKinematics
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import POSITIONS, RELEASE_TIME, VELOCITIES


@pytest.fixture(scope="module")
def refiner(model) -> CandidateRefiner:
    return CandidateRefiner(model, avoid_body=False)


@pytest.fixture(scope="module")
def policies(refiner) -> np.ndarray:
    """Repertoire policies, then some with components pushed to the box's limits, and some with
    joints at rest."""
    with np.load(shipped.REPERTOIRE) as data:
        drawn = data["policies"][:48].astype(float)
    rng = np.random.default_rng(3)
    at_limits = drawn[:8].copy()
    for row in at_limits:
        chosen = rng.choice(15, 4, replace=False)
        row[chosen] = np.where(rng.random(4) < 0.5, refiner.lower[chosen], refiner.upper[chosen])
    resting = drawn[8:16].copy()
    resting[:, 7 + rng.integers(0, 7, 8)] = 0.0
    return np.clip(np.vstack([drawn, at_limits, resting]), refiner.lower, refiner.upper)


def numpy_landing_step(refiner, policies, jacobian, landing, target):
    scaled = jacobian * refiner.width
    residual = (target - landing)[..., None]
    free = np.ones(policies.shape, dtype=bool)
    for _ in range(2):
        jac = scaled * free[:, None, :]
        normal = jac @ np.swapaxes(jac, 1, 2)
        scale = np.trace(normal, axis1=1, axis2=2) / 2
        normal += (refiner.damping * scale + 1e-300)[:, None, None] * np.eye(2)
        step = (np.swapaxes(jac, 1, 2) @ np.linalg.solve(normal, residual))[..., 0]
        norm = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, refiner.max_step / np.maximum(norm, 1e-300))[:, None]
        held = ((policies <= refiner.lower) & (step < 0)) | (
            (policies >= refiner.upper) & (step > 0)
        )
        if not (held & free).any():
            break
        free &= ~held
    stepped = np.clip(policies + step * refiner.width, refiner.lower, refiner.upper)
    return stepped, not free.all()


def kernel_step(refiner, policies, jacobian, landing, target):
    """`landing_steps` with the refiner's box and settings."""
    return landing_steps(
        policies,
        jacobian,
        landing,
        target,
        refiner.width,
        refiner.lower,
        refiner.upper,
        refiner.damping,
        refiner.max_step,
    )


def numpy_range(refiner, start, lower, upper, policies, own_stop, run_up_rate, stop_slope):
    theta, rate, t_T = policies[:, POSITIONS], policies[:, VELOCITIES], policies[:, RELEASE_TIME]
    lead_rate = t_T[:, None] * rate
    travel = theta - start
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (2 * lead_rate - 6 * travel) / (3 * lead_rate - 6 * travel)
    inside = np.isfinite(s) & (s > 0) & (s < 1)
    s = np.where(inside, s, 1.0)
    blend, lead = 3 * s**2 - 2 * s**3, s**3 - s**2
    extremum = np.where(inside, start + blend * travel + lead * lead_rate, start)
    run_up = theta - 0.5 * own_stop * rate
    slowest = own_stop.argmax(axis=1)
    half_stop = 0.5 * own_stop.max(axis=1, keepdims=True)
    values = np.stack([run_up, extremum, theta + half_stop * rate])
    room = np.stack([values - lower, upper - values], axis=1)
    slack = room.min(axis=(0, 1, 3))
    ones, zeros = np.ones_like(theta), np.zeros_like(theta)
    d_theta = np.stack([ones, np.where(inside, blend, 0.0), ones])
    d_rate = np.stack([-run_up_rate, lead * t_T[:, None], np.broadcast_to(half_stop, theta.shape)])
    d_time = np.stack([zeros, lead * rate, zeros])
    end_through_slowest = 0.5 * rate * np.take_along_axis(stop_slope, slowest[:, None], 1)
    which, side, row, joint = np.nonzero(room < refiner.range_margin)
    sign = 1.0 - 2.0 * side
    gradient = np.zeros((len(row), 15))
    rows = np.arange(len(row))
    gradient[rows, joint] = sign * d_theta[which, row, joint]
    gradient[rows, 7 + joint] = sign * d_rate[which, row, joint]
    gradient[:, RELEASE_TIME] = sign * d_time[which, row, joint]
    ends = which == 2
    gradient[rows[ends], 7 + slowest[row[ends]]] += (
        sign[ends] * end_through_slowest[row[ends], joint[ends]]
    )
    return slack, row, refiner.range_margin - room[which, side, row, joint], gradient


@pytest.mark.parametrize("target", [(1.0, -0.5), (-1.0, -1.0), (2.5, 1.5)])
def test_the_landing_step_is_the_numpy_step(refiner, policies, target) -> None:
    landing, jacobian = refiner.landing_jacobian(policies)
    target = np.asarray(target, float)
    expected, froze = numpy_landing_step(refiner, policies, jacobian, landing, target)
    assert froze  # the step taken again without the components it held
    got = kernel_step(refiner, policies, jacobian, landing, target)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    assert not np.allclose(got, policies)  # the steps move the candidates


@pytest.mark.parametrize("gradients", [True, False])
def test_the_range_shortfalls_are_the_numpy_ones(model, refiner, policies, gradients) -> None:
    start = np.asarray(model.start_pose, float)
    lower, upper = fold_limits(model)
    stops = refiner.jerk_limited_stop(policies[:, VELOCITIES])
    slack, row, deficit, gradient = range_shortfalls(
        policies, start, *stops, lower, upper, refiner.range_margin, gradients
    )
    expected = numpy_range(refiner, start, lower, upper, policies, *stops)
    np.testing.assert_allclose(slack, expected[0], rtol=0, atol=1e-12)
    if gradients:
        assert len(row) > 10  # the policies at the box's limits fall short of the range
        np.testing.assert_array_equal(row, expected[1])
        np.testing.assert_allclose(deficit, expected[2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(gradient, expected[3], rtol=0, atol=1e-12)
    else:
        assert len(row) == 0 and gradient.shape == (0, 15)


def test_a_policy_with_a_nan_is_not_in_range(refiner, policies) -> None:
    broken = policies[:4].copy()
    broken[1, 3] = np.nan
    refinement = refiner.refine(broken, np.array([1.0, -0.5]))
    assert not refinement.in_range[1]


def test_a_step_with_no_free_column_is_no_step(refiner, policies) -> None:
    """The landing moves with one component only, which sits at its upper limit and the step
    would push beyond: held, nothing is left to move (the 2 × 2 system is singular)."""
    policy = policies[:1].copy()
    policy[0, 3] = refiner.upper[3]
    jacobian = np.zeros((1, 2, 15))
    jacobian[0, 0, 3] = 1.0
    landing, target = np.zeros((1, 2)), np.array([0.5, 0.0])
    expected, froze = numpy_landing_step(refiner, policy, jacobian, landing, target)
    got = kernel_step(refiner, policy, jacobian, landing, target)
    assert froze
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(got, policy)


def test_the_release_chain_is_the_forward_models(model, policies) -> None:
    """Position and velocity as the numpy forward model's release state; their derivatives by
    θ as its central differences."""
    kinematics = ArmKinematics(model)
    fixed = np.array([step[:3, :3] for step, _ in kinematics.joint_steps])
    # Rows e_i × a: the matrix K with K v = a × v.
    skews = [np.cross(np.eye(3), axis) for _, axis in kinematics.joint_steps]
    ball = np.asarray(model.config.ball.offset_in_gripper, float)
    tool = kinematics.tool_offset
    position, velocity, columns, dv_dq = release_chain(
        np.ascontiguousarray(policies[:, POSITIONS]),
        np.ascontiguousarray(policies[:, VELOCITIES]),
        fixed,
        np.array([f @ k for f, k in zip(fixed, skews, strict=True)]),
        np.array([f @ k @ k for f, k in zip(fixed, skews, strict=True)]),
        np.array([step[:3, 3] for step, _ in kinematics.joint_steps]),
        np.array([step[:3, :3] @ axis for step, axis in kinematics.joint_steps]),
        tool[:3, :3] @ ball + tool[:3, 3],
    )
    forward = ForwardModel(model)
    expected_position, expected_velocity = forward.release_state(policies)
    np.testing.assert_allclose(position, expected_position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(velocity, expected_velocity, rtol=0, atol=1e-12)
    h = 1e-6
    for joint in range(7):
        up, down = policies.copy(), policies.copy()
        up[:, joint] += h
        down[:, joint] -= h
        (p_up, v_up), (p_down, v_down) = forward.release_state(up), forward.release_state(down)
        np.testing.assert_allclose(columns[:, joint], (p_up - p_down) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(dv_dq[:, joint], (v_up - v_down) / (2 * h), atol=1e-7)
