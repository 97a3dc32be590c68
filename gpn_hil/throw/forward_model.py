"""The batched forward model of a throw: policy → release state → landing point on the floor.

For N policies at once: FK of θ_T gives the ball centre at release, the Jacobian times θ̇_T its
velocity (the ball leaves the hand with the hand's velocity at the ball centre), and ballistic
flight takes it to the floor. No collisions are modelled here; python-fcl checks do that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.kinematics import ArmKinematics
from gpn_hil.throw.ballistics import ballistic_waypoints, flight_to_floor
from gpn_hil.throw.policy import POSITIONS, VELOCITIES, validate_policies


@dataclass(frozen=True)
class ThrowPrediction:
    """What the forward model expects of N throws.

    Attributes:
        release_position: (N, 3) ball centre at release, m.
        release_velocity: (N, 3) ball velocity at release, m/s.
        landing: (N, 2) ball centre (x, y) when it touches the floor, m.
        flight_time: (N,) release to touchdown, s.
    """

    release_position: np.ndarray
    release_velocity: np.ndarray
    landing: np.ndarray
    flight_time: np.ndarray


class ForwardModel:
    """Predicts where throws land.

    Args:
        model: the Baxter model (kinematics, ball, gravity).
        drag: include quadratic air drag (off by default, as in the emulator's default).
    """

    def __init__(self, model: BaxterModel, drag: bool = False) -> None:
        self.model = model
        self.kinematics = ArmKinematics(model)
        self.drag = model.config.ball.drag_constant() if drag else 0.0
        self._ball_offset = np.asarray(model.config.ball.offset_in_gripper, float)

    def release_state(self, policies: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ball centre position (N, 3) and velocity (N, 3) at release for (N, 15) policies."""
        policies = np.atleast_2d(policies)
        return self.kinematics.point_state(
            policies[:, POSITIONS], policies[:, VELOCITIES], self._ball_offset
        )

    def release_jacobian(self, policies: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ball centre at release (N, 3), m, and its velocity per joint speed (N, 7, 3): row j
        is the ball's velocity, m/s, per rad/s of joint j, for (N, 15) policies."""
        policies = np.atleast_2d(policies)
        return self.kinematics.point_jacobian(policies[:, POSITIONS], self._ball_offset)

    def predict(self, policies: np.ndarray, validate: bool = True) -> ThrowPrediction:
        """Landing points of policies.

        Args:
            policies: (N, 15) or (15,) policies.
            validate: check limits first (raises `PolicyValidationError`); switch off only for
                arrays already validated, e.g. inside a search loop.

        Returns:
            `ThrowPrediction` with N rows.
        """
        if validate:
            policies = validate_policies(policies, self.model)
        position, velocity = self.release_state(policies)
        landing, flight = flight_to_floor(
            position, velocity, self.model.ball_radius, self.model.config.gravity, self.drag
        )
        return ThrowPrediction(position, velocity, landing, flight)

    def ball_waypoints(self, prediction: ThrowPrediction, count: int = 32) -> np.ndarray:
        """(N, count, 3) ball centre waypoints equally spaced in time from release to landing."""
        if self.drag > 0.0:
            raise ValueError("waypoints are closed-form and assume no drag")
        return ballistic_waypoints(
            prediction.release_position,
            prediction.release_velocity,
            prediction.flight_time,
            count,
            self.model.config.gravity,
        )
