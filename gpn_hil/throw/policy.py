"""The 15-D open-loop throwing policy π = [θ_T, θ̇_T, t_T] and its Eq. 3 cubic plan (paper III.C).

A policy names the right arm's joint angles θ_T (7) and velocities θ̇_T (7) at the release
instant t_T. The arm gets there from the fixed start pose at rest along the cubic of Eq. 3.
Arrays of policies have shape (N, 15), laid out [θ_T (7), θ̇_T (7), t_T].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpn_hil.robot.baxter import BaxterModel

POLICY_DIM = 15
POSITIONS = slice(0, 7)
VELOCITIES = slice(7, 14)
RELEASE_TIME = 14


class PolicyValidationError(ValueError):
    """A policy that cannot be executed; the message names the field and by how much it is off."""


@dataclass(frozen=True)
class ThrowPolicy:
    """One throw: joint angles (7,) rad and velocities (7,) rad/s at release, release time s."""

    release_positions: np.ndarray
    release_velocities: np.ndarray
    release_time: float

    @classmethod
    def from_vector(cls, vector: np.ndarray) -> ThrowPolicy:
        """Build from a (15,) vector laid out [θ_T, θ̇_T, t_T]."""
        vector = np.asarray(vector, float)
        if vector.shape != (POLICY_DIM,):
            raise PolicyValidationError(
                f"a policy is a vector of {POLICY_DIM} numbers, got shape {vector.shape}"
            )
        return cls(vector[POSITIONS].copy(), vector[VELOCITIES].copy(), float(vector[RELEASE_TIME]))

    def to_vector(self) -> np.ndarray:
        """The (15,) vector [θ_T, θ̇_T, t_T]."""
        return np.concatenate(
            [self.release_positions, self.release_velocities, [self.release_time]]
        )


def policy_lower_upper(model: BaxterModel) -> tuple[np.ndarray, np.ndarray]:
    """Per-component box of valid policies, each (15,): joint range, ±velocity limit, t_T range."""
    limits, bounds = model.limits, model.config.policy_bounds
    lower = np.concatenate([limits.lower, -limits.velocity, [bounds.min_release_time]])
    upper = np.concatenate([limits.upper, limits.velocity, [bounds.max_release_time]])
    return lower, upper


def _component_name(model: BaxterModel, index: int) -> tuple[str, str]:
    if index < 7:
        return f"release_positions[{model.joint_names[index]}]", "rad"
    if index < 14:
        return f"release_velocities[{model.joint_names[index - 7]}]", "rad/s"
    return "release_time", "s"


def validate_policies(policies: np.ndarray, model: BaxterModel) -> np.ndarray:
    """Check policies against shape, finiteness, Baxter's limits and the release-time range.

    Args:
        policies: (15,) or (N, 15) array.
        model: supplies the limits.

    Returns:
        The policies as a float (N, 15) array.

    Raises:
        PolicyValidationError: naming the first offending policy and component and the excess,
            e.g. "policy 3: release_velocities[right_e1] = 2.1 rad/s is above the limit 1.5 rad/s
            by 0.6 rad/s".
    """
    array = np.asarray(policies, dtype=float)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != POLICY_DIM:
        raise PolicyValidationError(
            f"policies must have shape (15,) or (N, 15) laid out [θ_T (7), θ̇_T (7), t_T], "
            f"got {np.shape(policies)}"
        )
    bad = ~np.isfinite(array)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        name, _ = _component_name(model, col)
        raise PolicyValidationError(f"policy {row}: {name} is {array[row, col]} (not finite)")
    if (array[:, RELEASE_TIME] <= 0).any():
        row = int(np.argmax(array[:, RELEASE_TIME] <= 0))
        raise PolicyValidationError(
            f"policy {row}: release_time = {array[row, RELEASE_TIME]:g} s must be positive"
        )
    lower, upper = policy_lower_upper(model)
    for side, test, bound in (("below", array < lower, lower), ("above", array > upper, upper)):
        if test.any():
            row, col = np.argwhere(test)[0]
            name, unit = _component_name(model, col)
            value, limit = array[row, col], bound[col]
            raise PolicyValidationError(
                f"policy {row}: {name} = {value:.4g} {unit} is {side} the limit {limit:.4g} {unit} "
                f"by {abs(value - limit):.4g} {unit}"
            )
    return array


class CubicPlan:
    """The paper's Eq. 3 joint-space cubic from (θ_0, θ̇_0) at t = 0 to (θ_T, θ̇_T) at t = t_T.

    θ(t) = α4 s³ + α3 s² + α2 s + α1 with s = t / t_T and
    α1 = θ_0, α2 = θ̇_0 t_T, α3 = 3θ_T − θ̇_T t_T − 2α2 − 3α1, α4 = θ_T − α1 − α2 − α3.

    Args:
        policies: (N, 15) validated policies (or (15,)).
        start_positions: (7,) θ_0.
        start_velocities: (7,) θ̇_0; zero for the paper's throws from rest.
    """

    def __init__(
        self,
        policies: np.ndarray,
        start_positions: np.ndarray,
        start_velocities: np.ndarray | None = None,
    ) -> None:
        policies = np.atleast_2d(np.asarray(policies, float))
        theta_T = policies[:, POSITIONS]
        theta_dot_T = policies[:, VELOCITIES]
        self.release_time = policies[:, RELEASE_TIME]  # (N,)
        t_T = self.release_time[:, None]
        theta_0 = np.broadcast_to(np.asarray(start_positions, float), theta_T.shape)
        theta_dot_0 = np.zeros_like(theta_T) if start_velocities is None else start_velocities
        a1 = theta_0
        a2 = np.broadcast_to(theta_dot_0, theta_T.shape) * t_T
        a3 = 3 * theta_T - theta_dot_T * t_T - 2 * a2 - 3 * a1
        a4 = theta_T - a1 - a2 - a3
        self.coefficients = np.stack([a1, a2, a3, a4], axis=-1)  # (N, 7, 4): α1..α4

    def _phase(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        times = np.asarray(times, float)
        if times.ndim == 1:
            times = np.broadcast_to(times, (len(self.release_time), times.shape[0]))
        t_T = self.release_time[:, None]
        return times / t_T, t_T  # s: (N, M)

    def positions(self, times: np.ndarray) -> np.ndarray:
        """θ at `times` ((M,) shared or (N, M) per plan), returned as (N, M, 7)."""
        s, _ = self._phase(times)
        a1, a2, a3, a4 = (self.coefficients[:, None, :, k] for k in range(4))
        s = s[..., None]
        return ((a4 * s + a3) * s + a2) * s + a1

    def velocities(self, times: np.ndarray) -> np.ndarray:
        """θ̇ at `times`, (N, M, 7)."""
        s, t_T = self._phase(times)
        _, a2, a3, a4 = (self.coefficients[:, None, :, k] for k in range(4))
        s = s[..., None]
        return (3 * a4 * s**2 + 2 * a3 * s + a2) / t_T[..., None]

    def accelerations(self, times: np.ndarray) -> np.ndarray:
        """θ̈ at `times`, (N, M, 7)."""
        s, t_T = self._phase(times)
        _, _, a3, a4 = (self.coefficients[:, None, :, k] for k in range(4))
        s = s[..., None]
        return (6 * a4 * s + 2 * a3) / t_T[..., None] ** 2

    def extreme_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact min and max of θ(t) over [0, t_T] per joint, each (N, 7).

        The cubic's extrema lie at the ends or where θ̇ = 0, i.e. at the real roots in (0, 1) of
        3α4 s² + 2α3 s + α2.
        """
        a1, a2, a3, a4 = np.moveaxis(self.coefficients, -1, 0)
        candidates = [a1, a1 + a2 + a3 + a4]
        qa, qb, qc = 3 * a4, 2 * a3, a2
        disc = qb**2 - 4 * qa * qc
        sqrt_disc = np.sqrt(np.maximum(disc, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            quadratic = np.abs(qa) > 1e-12
            roots = [
                np.where(quadratic, (-qb + sqrt_disc) / (2 * qa), -qc / qb),
                np.where(quadratic, (-qb - sqrt_disc) / (2 * qa), -qc / qb),
            ]
        for s in roots:
            valid = (disc >= 0) & np.isfinite(s) & (s > 0) & (s < 1)
            s = np.where(valid, s, 0.0)
            value = ((a4 * s + a3) * s + a2) * s + a1
            candidates.append(np.where(valid, value, a1))
        stacked = np.stack(candidates)
        return stacked.min(axis=0), stacked.max(axis=0)

    def peak_speeds(self) -> np.ndarray:
        """Exact max |θ̇(t)| over [0, t_T] per joint, (N, 7).

        θ̇ is a parabola in s; its extremes lie at the ends or at its vertex s = −α3 / (3α4).
        """
        _a1, a2, a3, a4 = np.moveaxis(self.coefficients, -1, 0)
        t_T = self.release_time[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            vertex = np.where(np.abs(a4) > 1e-12, -a3 / (3 * a4), 0.0)
        vertex = np.clip(vertex, 0.0, 1.0)
        speeds = [np.abs(3 * a4 * s**2 + 2 * a3 * s + a2) for s in (0.0, 1.0, vertex)]
        return np.max(np.stack(speeds), axis=0) / t_T


def plan_violations(plan: CubicPlan, model: BaxterModel) -> np.ndarray:
    """Which plans leave the joint range or exceed the velocity limit before release, (N,) bool."""
    low, high = plan.extreme_positions()
    limits = model.limits
    outside = (low < limits.lower).any(axis=1) | (high > limits.upper).any(axis=1)
    too_fast = (plan.peak_speeds() > limits.velocity * (1 + 1e-9)).any(axis=1)
    return np.asarray(outside | too_fast)


def sample_valid_policies(
    n: int, model: BaxterModel, rng: np.random.Generator, margin: float = 0.05
) -> np.ndarray:
    """Uniform random policies whose Eq. 3 plan stays inside position and velocity limits.

    Args:
        n: how many.
        model: limits and start pose.
        rng: numpy generator (seeded by the caller).
        margin: fraction of each joint range kept clear at both ends for θ_T, so that the
            follow-through has room to stop.

    Returns:
        (n, 15) policies.
    """
    lower, upper = policy_lower_upper(model)
    span = upper - lower
    lower = lower + margin * span * np.r_[np.ones(7), np.zeros(8)]
    upper = upper - margin * span * np.r_[np.ones(7), np.zeros(8)]
    kept: list[np.ndarray] = []
    count = 0
    while count < n:
        batch = rng.uniform(lower, upper, size=(max(4 * n, 1024), POLICY_DIM))
        good = batch[~plan_violations(CubicPlan(batch, model.start_pose), model)]
        kept.append(good)
        count += len(good)
    return np.concatenate(kept)[:n]
