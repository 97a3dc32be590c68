"""ruckig retiming: exact release state, Baxter's limits on every sample, refusals with reasons."""

from __future__ import annotations

import numpy as np
import pytest
from ruckig import InputParameter, Ruckig, Trajectory

from gpn_hil.motion.retiming import RetimingRefusedError, ThrowRetimer, sample_ruckig
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.policy import PolicyValidationError, sample_valid_policies


@pytest.fixture(scope="module")
def retimer(model: BaxterModel) -> ThrowRetimer:
    return ThrowRetimer(model)


@pytest.fixture(scope="module")
def plans(model: BaxterModel, retimer: ThrowRetimer):
    policies = sample_valid_policies(300, model, np.random.default_rng(21))
    plans, refused = [], []
    for policy in policies:
        try:
            plans.append(retimer.retime(policy))
        except RetimingRefusedError as exc:
            refused.append(str(exc))
    return plans, refused


def test_every_sample_of_every_plan_respects_the_limits(model: BaxterModel, plans) -> None:
    accepted, _ = plans
    assert len(accepted) > 200
    limits = model.limits
    for plan in accepted:
        tr = plan.trajectory
        assert (tr.positions >= limits.lower - 1e-9).all()
        assert (tr.positions <= limits.upper + 1e-9).all()
        assert (np.abs(tr.velocities) <= limits.velocity * (1 + 1e-6) + 1e-9).all()
        assert (np.abs(tr.accelerations) <= limits.acceleration * (1 + 1e-6) + 1e-9).all()
        jerk = np.diff(tr.accelerations, axis=0) / np.diff(tr.times)[:, None]
        assert (np.abs(jerk) <= limits.jerk * (1 + 1e-6) + 1e-6).all()


def test_start_at_rest_release_exact_end_at_rest(model: BaxterModel, plans) -> None:
    for plan in plans[0]:
        tr, k = plan.trajectory, plan.release_index
        np.testing.assert_allclose(tr.positions[0], model.start_pose, atol=1e-12)
        np.testing.assert_allclose(tr.velocities[0], 0.0, atol=1e-12)
        assert tr.times[k] == plan.release_time
        np.testing.assert_array_equal(tr.positions[k], plan.policy[:7])
        np.testing.assert_array_equal(tr.velocities[k], plan.policy[7:14])
        np.testing.assert_allclose(tr.velocities[-1], 0.0, atol=1e-9)
        np.testing.assert_allclose(tr.accelerations[-1], 0.0, atol=1e-9)
        if plan.kept_release_time:
            assert abs(plan.release_time - plan.policy[14]) < 1e-9
        else:
            assert plan.release_time > plan.policy[14]


def test_samples_are_regular_except_at_release(plans) -> None:
    for plan in plans[0][:20]:
        gaps = np.diff(plan.trajectory.times)
        assert gaps.max() <= 1e-3 + 1e-12
        assert (gaps > 0).all()


def test_most_release_times_are_kept(plans) -> None:
    accepted, _ = plans
    assert np.mean([p.kept_release_time for p in accepted]) > 0.8


def test_refusals_name_segment_joint_and_limit(plans) -> None:
    _, refused = plans
    assert refused, "some random policies cannot stop within the joint range"
    for message in refused:
        assert message.startswith(("the approach takes right_", "the follow-through takes right_"))
        assert "its limit" in message and "rad by" in message


def test_vectorised_sampling_matches_ruckig() -> None:
    otg, inp, traj = Ruckig(3), InputParameter(3), Trajectory(3)
    inp.current_position, inp.target_position = [0.0, 1.0, -0.5], [0.7, -0.2, 0.4]
    inp.current_velocity, inp.target_velocity = [0.0, 0.3, 0.0], [1.0, 0.0, -0.8]
    inp.current_acceleration, inp.target_acceleration = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1.5] * 3, [6.0] * 3, [60.0] * 3
    otg.calculate(inp, traj)
    times = np.linspace(0, traj.duration, 97)
    q, v, a = sample_ruckig(traj, times)
    reference = np.array([np.concatenate(traj.at_time(t)) for t in times])
    np.testing.assert_allclose(np.hstack([q, v, a]), reference, atol=1e-12)


@pytest.mark.parametrize(
    ("index", "value", "field"),
    [(2, np.nan, "right_e0"), (8, 9.0, "right_s1"), (14, -1.0, "release_time")],
)
def test_bad_policies_are_refused_naming_the_joint(
    retimer: ThrowRetimer, model: BaxterModel, index: int, value: float, field: str
) -> None:
    policy = np.r_[model.start_pose, np.zeros(7), 1.0]
    policy[index] = value
    with pytest.raises(PolicyValidationError, match=field):
        retimer.retime(policy)


def test_wrong_length_is_refused(retimer: ThrowRetimer) -> None:
    with pytest.raises(PolicyValidationError, match="shape"):
        retimer.retime(np.zeros(13))


def test_retime_many_keeps_order_and_returns_refusals(
    model: BaxterModel, retimer: ThrowRetimer
) -> None:
    from gpn_hil.motion.retiming import RetimedThrow, executable

    policies = sample_valid_policies(60, model, np.random.default_rng(21))
    results = retimer.retime_many(policies)
    assert len(results) == 60
    for policy, result in zip(policies, results, strict=True):
        if isinstance(result, RetimedThrow):
            np.testing.assert_array_equal(result.policy, policy)
        else:
            assert isinstance(result, RetimingRefusedError)
    assert len(executable(results)) == sum(isinstance(r, RetimedThrow) for r in results)
