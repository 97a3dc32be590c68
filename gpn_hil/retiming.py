"""Retiming a throw with ruckig so that a real Baxter can execute it.

The paper's Eq. 3 cubic starts from rest with a step in acceleration (θ̈(0) = 2α3 / t_T² ≠ 0),
i.e. unbounded jerk, so it cannot be sent as is to an arm with a jerk limit. Instead the approach
is ruckig's jerk-limited trajectory from the start pose at rest to exactly the policy's release
state (θ_T, θ̇_T, θ̈ = 0), under Baxter's velocity, acceleration and jerk limits, synchronised to
last t_T: when such a trajectory exists within t_T the release instant is kept at t_T, otherwise
ruckig's shortest duration is used and reported as the new release instant. The landing depends
only on the release state, so both reach the policy's landing point. A follow-through then brings
the arm to rest. A policy is refused when a segment would leave the joint range.

Sampling evaluates ruckig's piecewise-cubic profiles in numpy, all joints and samples at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from gpn_hil.baxter import BaxterModel
from gpn_hil.policy import POSITIONS, RELEASE_TIME, VELOCITIES, validate_policies
from gpn_hil.trajectory import JointTrajectory


class RetimingRefusedError(ValueError):
    """The policy cannot be executed within Baxter's limits; the message says which and why."""


@dataclass(frozen=True)
class RetimedThrow:
    """An executable throw.

    Attributes:
        trajectory: samples every `period` s from rest at the start pose, through the release
            state (an exact sample at `release_time`), to rest after the follow-through.
        release_time: when the gripper must open, s.
        release_index: index of the release sample in `trajectory`.
        kept_release_time: True when `release_time` equals the policy's t_T.
        policy: the (15,) policy it executes.
    """

    trajectory: JointTrajectory
    release_time: float
    release_index: int
    kept_release_time: bool
    policy: np.ndarray


def _profile_arrays(trajectory: Trajectory, dofs: int) -> tuple[np.ndarray, ...]:
    profiles = trajectory.profiles[0]
    if any(p.brake.duration > 0.0 for p in profiles):
        raise RuntimeError("ruckig brake pre-trajectory is not expected from a state within limits")
    starts = np.array([np.concatenate([[0.0], np.cumsum(p.t)])[:7] for p in profiles])  # (D, 7)
    p0 = np.array([p.p[:7] for p in profiles])
    v0 = np.array([p.v[:7] for p in profiles])
    a0 = np.array([p.a[:7] for p in profiles])
    jerk = np.array([p.j for p in profiles])
    return starts, p0, v0, a0, jerk


def sample_ruckig(trajectory: Trajectory, times: np.ndarray) -> tuple[np.ndarray, ...]:
    """Positions, velocities and accelerations of a ruckig trajectory at `times` (M,), each (M, D).

    Exact: each DOF's profile is seven constant-jerk phases, evaluated in closed form.
    """
    dofs = trajectory.degrees_of_freedom
    starts, p0, v0, a0, jerk = _profile_arrays(trajectory, dofs)
    times = np.clip(times, 0.0, trajectory.duration)
    phase = np.empty((len(times), dofs), dtype=int)
    for d in range(dofs):
        phase[:, d] = np.clip(np.searchsorted(starts[d], times, side="right") - 1, 0, 6)
    cols = np.arange(dofs)[None, :]
    tau = times[:, None] - starts[cols, phase]
    p, v, a, j = p0[cols, phase], v0[cols, phase], a0[cols, phase], jerk[cols, phase]
    positions = p + tau * (v + tau * (a / 2 + tau * j / 6))
    velocities = v + tau * (a + tau * j / 2)
    accelerations = a + tau * j
    return positions, velocities, accelerations


class ThrowRetimer:
    """Turns policies into executable, limit-respecting throw trajectories.

    Args:
        model: Baxter model (start pose, limits).
        period: sample spacing of the output trajectory, s (the control period).
    """

    def __init__(self, model: BaxterModel, period: float = 1e-3) -> None:
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        self.model = model
        self.period = period
        self._otg = Ruckig(7)
        limits = model.limits
        self._approach = InputParameter(7)
        self._stop = InputParameter(7)
        self._stop.control_interface = ControlInterface.Velocity
        for inp in (self._approach, self._stop):
            inp.max_velocity = list(limits.velocity)
            inp.max_acceleration = list(limits.acceleration)
            inp.max_jerk = list(limits.jerk)
        self._approach.current_position = list(model.start_pose)
        self._approach.current_velocity = [0.0] * 7
        self._approach.current_acceleration = [0.0] * 7
        self._approach.target_acceleration = [0.0] * 7
        self._stop.current_acceleration = [0.0] * 7
        self._stop.target_velocity = [0.0] * 7
        self._stop.target_acceleration = [0.0] * 7

    def _check_range(self, times: np.ndarray, positions: np.ndarray, segment: str) -> None:
        # Checked on the samples, which are exactly what is commanded (a driver interpolates
        # linearly between them). ruckig's own position_extrema was seen to miss in-phase minima.
        limits = self.model.limits
        for side, excess in (
            ("below", limits.lower - positions.min(axis=0)),
            ("above", positions.max(axis=0) - limits.upper),
        ):
            if (excess > 1e-9).any():
                j = int(np.argmax(excess))
                column = positions[:, j]
                k = int(np.argmin(column) if side == "below" else np.argmax(column))
                limit = limits.lower[j] if side == "below" else limits.upper[j]
                raise RetimingRefusedError(
                    f"{segment} takes {self.model.joint_names[j]} to {column[k]:.4f} rad at "
                    f"t = {times[k]:.3f} s, {side} its limit {limit:.4f} rad by {excess[j]:.4f} rad"
                )

    def retime(self, policy: np.ndarray) -> RetimedThrow:
        """Plan one throw.

        Args:
            policy: (15,) policy [θ_T, θ̇_T, t_T].

        Returns:
            `RetimedThrow`.

        Raises:
            PolicyValidationError: NaN, wrong shape or out-of-limit policy (names the field).
            RetimingRefusedError: no limit-respecting approach or follow-through stays in range.
        """
        vector = validate_policies(policy, self.model)[0]
        theta_T, theta_dot_T, t_T = vector[POSITIONS], vector[VELOCITIES], vector[RELEASE_TIME]

        self._approach.target_position = list(theta_T)
        self._approach.target_velocity = list(theta_dot_T)
        self._approach.minimum_duration = float(t_T)
        approach = Trajectory(7)
        result = self._otg.calculate(self._approach, approach)
        if result not in (Result.Working, Result.Finished):
            raise RetimingRefusedError(
                f"ruckig found no approach to the release state: {result.name}"
            )

        self._stop.current_position = list(theta_T)
        self._stop.current_velocity = list(theta_dot_T)
        stop = Trajectory(7)
        result = self._otg.calculate(self._stop, stop)
        if result not in (Result.Working, Result.Finished):
            raise RetimingRefusedError(f"ruckig found no follow-through to rest: {result.name}")

        release = approach.duration
        dt = self.period
        before = np.arange(0.0, release - 1e-9, dt)
        approach_times = np.append(before, release)
        after = np.arange(1, int(np.ceil(stop.duration / dt - 1e-9)) + 1) * dt
        after = np.minimum(after, stop.duration)
        q1, v1, a1 = sample_ruckig(approach, approach_times)
        q2, v2, a2 = sample_ruckig(stop, after)
        # ruckig lands on the target to ~1e-15; pin the release sample to the policy exactly.
        q1[-1], v1[-1], a1[-1] = theta_T, theta_dot_T, 0.0
        self._check_range(approach_times, q1, "the approach")
        self._check_range(release + after, q2, "the follow-through")
        trajectory = JointTrajectory(
            times=np.concatenate([approach_times, release + after]),
            positions=np.vstack([q1, q2]),
            velocities=np.vstack([v1, v2]),
            accelerations=np.vstack([a1, a2]),
            joint_names=self.model.joint_names,
        )
        return RetimedThrow(
            trajectory=trajectory,
            release_time=float(release),
            release_index=len(approach_times) - 1,
            kept_release_time=bool(abs(release - t_T) < 1e-9),
            policy=vector,
        )
