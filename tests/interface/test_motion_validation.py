"""The driver judges the motion between samples, not only the samples (issue #17 item 1): each
motion check refuses its attack naming the joint, segment and excess; genuine retimed throws pass
after a wire round trip; segments shorter than the minimum and over-long commands are refused;
the project's samplers never produce a segment below the minimum."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.interface import messages
from gpn_hil.interface.arm import (
    CommandRejectedError,
    SafetySettings,
    throw_command,
    validate_throw,
)
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.motion.trajectory import (
    MIN_SEGMENT_S,
    JointTrajectory,
    grid_before,
    throw_trajectory,
)
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

# The planner daemon's sampling period (gpn_hil.hil.planner_daemon.COMMAND_PERIOD), and the
# control period the conformance suite's test throw uses.
PERIODS = (0.005, 0.001)


def _wire(trajectory: JointTrajectory, release: float):
    """A ThrowCommand of `trajectory` as a driver receives it (CDR round trip)."""
    command = throw_command(1, trajectory, release)
    return messages.decode(messages.encode(command), "gpn_hil_msgs/msg/ThrowCommand")


def _validate(model: BaxterModel, trajectory: JointTrajectory, release: float, **settings):
    return validate_throw(
        _wire(trajectory, release),
        model.limits,
        trajectory.positions[0],
        SafetySettings(**settings),
    )


def _trajectory(times, positions, velocities=None) -> JointTrajectory:
    positions = np.asarray(positions, float)
    velocities = np.zeros_like(positions) if velocities is None else np.asarray(velocities)
    return JointTrajectory(
        np.asarray(times, float), positions, velocities, np.zeros_like(positions), RIGHT_ARM_JOINTS
    )


def _refusal(model, trajectory, release, **settings) -> str:
    with pytest.raises(CommandRejectedError) as refused:
        _validate(model, trajectory, release, **settings)
    return str(refused.value)


@pytest.fixture(scope="module")
def throws(model: BaxterModel) -> list[RetimedThrow]:
    """36 genuine throws: repertoire policies, spread over it, retimed as the planner does."""
    with np.load(shipped.REPERTOIRE) as data:
        policies = data["policies"]
    retimer = ThrowRetimer(model)
    picked = np.random.default_rng(17).choice(len(policies), 40, replace=False)
    retimed = [t for t in retimer.retime_many(policies[picked]) if isinstance(t, RetimedThrow)]
    assert len(retimed) >= 36
    return retimed[:36]


# -- each check refuses its attack, naming the joint, the segment and the excess -----------------


def test_the_issue_attack_is_refused_naming_joint_segment_and_excess(model) -> None:
    # Every sample inside the limits; s0 jumps +1 rad between t = 0 and 0.01 s, velocities 0.
    start = model.start_pose
    jump = start + np.eye(7)[0]
    trajectory = _trajectory([0.0, 0.01, 0.5], [start, jump, jump])
    reason = _refusal(model, trajectory, 0.25)
    assert "right_s0" in reason
    assert "segment 0–1 (t = 0.0000–0.0100 s)" in reason
    assert "implied velocity of 100.0000 rad/s over its limit 1.5000 rad/s" in reason


def test_implied_acceleration_beyond_the_limit_is_refused(model) -> None:
    # e1 at twice its acceleration limit, positions and velocities exactly consistent.
    a = 2 * model.limits.acceleration[3]
    times = np.arange(0.0, 0.051, 0.01)
    positions = np.tile(model.start_pose, (len(times), 1))
    velocities = np.zeros_like(positions)
    positions[:, 3] += a * times**2 / 2
    velocities[:, 3] = a * times
    reason = _refusal(model, _trajectory(times, positions, velocities), 0.02)
    assert "right_e1" in reason and "segment 0–1 (t = 0.0000–0.0100 s)" in reason
    assert "implied acceleration of 16.0000 rad/s² over its limit 8.0000 rad/s²" in reason


def test_implied_jerk_beyond_the_limit_is_refused(model) -> None:
    # s1's acceleration flips between ±a_max every 10 ms: velocities and accelerations inside
    # the limits, positions consistent with them, but a jerk of 2·a_max / 10 ms = 1200 rad/s³.
    a_max, dt = model.limits.acceleration[1], 0.01
    signs = np.array([1.0, -1.0, -1.0, 1.0])
    q, v = [0.0], [0.0]
    for sign in signs:
        q.append(q[-1] + v[-1] * dt + sign * a_max * dt**2 / 2)
        v.append(v[-1] + sign * a_max * dt)
    times = dt * np.arange(len(q))
    positions = np.tile(model.start_pose, (len(q), 1))
    velocities = np.zeros_like(positions)
    positions[:, 1] += q
    velocities[:, 1] = v
    reason = _refusal(model, _trajectory(times, positions, velocities), 0.02)
    assert "right_s1" in reason
    assert "segments 0–1–2 (t = 0.0000–0.0100–0.0200 s)" in reason
    assert "from 6.0000 to -6.0000 rad/s²" in reason
    assert "implied jerk of 1200.00 rad/s³ over its limit 60.00 rad/s³" in reason


def test_stated_velocities_inconsistent_with_positions_are_refused(model, throws) -> None:
    # A genuine throw, but its most-moving joint's stated velocities all 0: every other check
    # passes (no velocity, no change of it).
    throw = dataclasses.replace(throws[0], period=0.005)
    trajectory = throw.trajectory
    j = int(np.argmax(np.ptp(trajectory.positions, axis=0)))
    velocities = trajectory.velocities.copy()
    velocities[:, j] = 0.0
    lying = dataclasses.replace(trajectory, velocities=velocities)
    reason = _refusal(model, lying, throw.release_time)
    name, a_max = RIGHT_ARM_JOINTS[j], model.limits.acceleration[j]
    assert f"{name}'s stated velocities 0.0000 and 0.0000 rad/s do not match its motion" in reason
    k = int(re.search(r"segment (\d+)–", reason).group(1))
    assert f"segment {k}–{k + 1} (t = {trajectory.times[k]:.4f}–" in reason
    moved = trajectory.positions[k + 1, j] - trajectory.positions[k, j]
    assert f"it moves {moved:+.4g} rad where they imply +0 rad" in reason
    assert f"rad its acceleration limit {a_max:.4f} rad/s² allows" in reason


def test_velocities_biased_away_from_the_motion_are_refused(model, throws) -> None:
    # Stated velocities 0.1 rad/s above the motion's on the joint with the most headroom: every
    # sample, and every change of velocity, as genuine; over 5 ms the bias is 0.5 mrad of
    # position, beyond the 0.1 mrad that the acceleration limit allows the trapezoid rule.
    throw = dataclasses.replace(throws[1], period=0.005)
    trajectory = throw.trajectory
    headroom = model.limits.velocity - np.abs(trajectory.velocities).max(axis=0)
    j = int(np.argmax(headroom))
    assert headroom[j] > 0.1
    velocities = trajectory.velocities.copy()
    velocities[:, j] += 0.1
    biased = dataclasses.replace(trajectory, velocities=velocities)
    reason = _refusal(model, biased, throw.release_time)
    assert f"segment 0–1 (t = 0.0000–0.0050 s): {RIGHT_ARM_JOINTS[j]}'s stated velocities" in reason
    apart = float(re.search(r"([\d.e-]+) rad apart, more than the 0.0001 rad", reason).group(1))
    assert apart == pytest.approx(0.0005, abs=1e-5)


# -- genuine throws pass ---------------------------------------------------------------------------


@pytest.mark.parametrize("period", PERIODS)
def test_genuine_retimed_throws_pass_after_a_round_trip(model, throws, period) -> None:
    for throw in throws:
        sent = dataclasses.replace(throw, period=period)
        trajectory, release = _validate(model, sent.trajectory, sent.release_time)
        assert release == sent.release_time
        assert np.abs(trajectory.times - sent.trajectory.times).max() < 1e-9


# -- minimum segment and maximum duration ---------------------------------------------------------


def test_a_segment_shorter_than_the_minimum_is_refused(model) -> None:
    still = np.tile(model.start_pose, (4, 1))
    short = _trajectory([0.0, 0.01, 0.01 + MIN_SEGMENT_S / 2, 0.02], still)
    reason = _refusal(model, short, 0.015)
    assert "segment 1–2 (t = 0.0100–" in reason and "lasts 0.050000 ms" in reason
    assert f"shorter than the minimum {MIN_SEGMENT_S * 1e3} ms" in reason
    # One of exactly the minimum, as the samplers may leave before the release, is not.
    _validate(model, _trajectory([0.0, 0.01, 0.01 + MIN_SEGMENT_S, 0.02], still), 0.015)


def _still(model, duration: float) -> JointTrajectory:
    """The arm holding its start pose for `duration` s, sampled every 10 ms."""
    times = np.linspace(0.0, duration, round(duration / 0.01) + 1)
    return _trajectory(times, np.tile(model.start_pose, (len(times), 1)))


def test_a_command_longer_than_the_maximum_is_refused(model) -> None:
    still = np.tile(model.start_pose, (2, 1))
    longest = SafetySettings().max_duration_s
    assert longest == 30.0
    _validate(model, _still(model, longest - 1.0), 1.0)
    for duration in (longest + 1.0, 2.0**31 - 1):
        reason = _refusal(model, _trajectory([0.0, duration], still), 1.0)
        assert f"lasts {duration:.3f} s, longer than the maximum 30.0 s" in reason
    # The maximum is a setting.
    _validate(model, _still(model, 40.0), 1.0, max_duration_s=60.0)


def test_a_command_must_start_and_end_at_rest_and_sample_finely(model) -> None:
    """Two points a second apart, both stated at full speed: every mean-value bound holds, but
    the driver's straight line between them would take the arm from rest to 1.5 rad/s at once.
    Refused, as is the same motion stated at rest, and samples further apart than 20 ms."""
    start, v_max = model.start_pose, model.limits.velocity[0]
    end = start + v_max * np.eye(7)[0]
    fast = np.tile(v_max * np.eye(7)[0], (2, 1))
    reason = _refusal(model, _trajectory([0.0, 1.0], [start, end], fast), 0.5)
    assert "longer than the maximum 20 ms between points" in reason
    # Sampled finely, at constant speed from the first sample on, stated so.
    times = np.arange(0.0, 0.2001, 0.01)
    positions = start + np.outer(times, v_max * np.eye(7)[0])
    velocities = np.tile(v_max * np.eye(7)[0], (len(times), 1))
    reason = _refusal(model, _trajectory(times, positions, velocities), 0.1)
    assert "the first point is not at rest: right_s0 velocity +1.5000 rad/s" in reason
    # Stated at rest at the ends: the positions still start at full speed.
    velocities[0] = velocities[-1] = 0.0
    reason = _refusal(model, _trajectory(times, positions, velocities), 0.1)
    assert "right_s0" in reason


# -- the samplers never produce a segment below the minimum ---------------------------------------


def test_grid_before_keeps_the_last_point_at_least_the_minimum_before_the_end() -> None:
    assert grid_before(0.0105, 0.005).tolist() == [0.0, 0.005, 0.01]
    # 0.05 ms before the end: moved back to the minimum before it.
    np.testing.assert_allclose(grid_before(0.01005, 0.005), [0.0, 0.005, 0.01005 - MIN_SEGMENT_S])
    assert grid_before(0.01 + MIN_SEGMENT_S + 1e-12, 0.005).tolist() == [0.0, 0.005, 0.01]
    assert grid_before(0.01, 0.005).tolist() == [0.0, 0.005]
    assert grid_before(1e-6, 0.005).tolist() == [0.0]  # 0 itself always stays
    # A period under twice the minimum: the point is dropped rather than moved too close.
    np.testing.assert_allclose(grid_before(0.00031, 1.5e-4), [0.0, 1.5e-4])


def _shortest(trajectory: JointTrajectory, period: float) -> float:
    """The shortest segment of `trajectory`, once checked that none is longer than `period`."""
    gaps = np.diff(trajectory.times)
    assert gaps.max() <= period + 1e-12
    return float(gaps.min())


@pytest.mark.parametrize("gap", [1e-9, 5e-7, 0.5 * MIN_SEGMENT_S, 0.999 * MIN_SEGMENT_S])
def test_retimed_samples_keep_the_minimum_even_just_after_a_grid_point(model, throws, gap):
    # Periods that put a grid point `gap` before the release, or before the follow-through's end:
    # the grid point moves back, the release state stays exact, the command is accepted.
    throw = throws[2]
    stop = throw.duration - throw.release_time
    for period in (
        (throw.release_time - gap) / round(throw.release_time / 0.005),
        (stop - gap) / round(stop / 0.005),
    ):
        sent = dataclasses.replace(throw, period=period)
        trajectory = sent.trajectory
        assert _shortest(trajectory, period) >= MIN_SEGMENT_S - 1e-12
        k = sent.release_index
        assert trajectory.times[k] == sent.release_time
        assert (trajectory.positions[k] == throw.policy[:7]).all()
        assert (trajectory.velocities[k] == throw.policy[7:14]).all()
        assert trajectory.times[-1] == pytest.approx(throw.duration, abs=1e-12)
        _validate(model, trajectory, sent.release_time)


@pytest.mark.parametrize("period", (*PERIODS, 0.002, 0.0013))
def test_retimed_throws_have_no_segment_below_the_minimum(throws, period) -> None:
    for throw in throws:
        sent = dataclasses.replace(throw, period=period)
        assert _shortest(sent.trajectory, period) >= MIN_SEGMENT_S - 1e-12


def test_throw_trajectory_has_no_segment_below_the_minimum(model, throws) -> None:
    for throw in throws[:12]:
        t_T = float(throw.policy[-1])
        for period in (0.001, 0.005, (t_T - 1e-7) / round(t_T / 0.005)):
            trajectory, release = throw_trajectory(throw.policy, model, period)
            assert _shortest(trajectory, period) >= MIN_SEGMENT_S - 1e-12
            k = int(np.searchsorted(trajectory.times, release))
            assert trajectory.times[k] == release == t_T


def test_a_trajectory_message_owns_its_arrays_whatever_their_layout() -> None:
    """`joint_trajectory_msg` copies its inputs once, into C order: a column-major (K, 7)
    input (what `a[:, order]` gives) encodes to the same bytes as a C-ordered one, and
    changing an input afterwards does not change the message."""
    from gpn_hil.interface.arm import joint_trajectory_msg

    rng = np.random.default_rng(0)
    times = np.linspace(0.0, 1.0, 6)
    positions, velocities = rng.normal(size=(6, 7)), rng.normal(size=(6, 7))
    names = list(RIGHT_ARM_JOINTS)
    plain = messages.encode(joint_trajectory_msg(0.0, names, times, positions, velocities))
    fortran = np.asfortranarray(positions)
    message = joint_trajectory_msg(0.0, names, times, fortran, np.asfortranarray(velocities))
    assert messages.encode(message) == plain
    fortran[0, 0] = 99.0
    assert messages.encode(message) == plain
