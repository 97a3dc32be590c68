"""The ball's true path through a throw, as the emulator knows it: what the emulated cameras film.

A `GroundTruth` holds the ball centre and the arm configuration on one time base (the emulator's
1 kHz physics clock): the ball is in the gripper until release, then flies, and after its first
contact it stays where it stopped (`hold_s` more), as a ball that hit a wall and dropped out of
its flight would for a tracker that only follows its flight.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gpn_hil.interface.messages import BALL_AT_REST, BALL_FLYING, BALL_HELD
from gpn_hil.robot.kinematics import ArmKinematics

if TYPE_CHECKING:
    from robot_emulator.world import ThrowResult

# The phases of the wire message, so an emulator's ground truth and this one agree.
HELD, FLYING, AT_REST = BALL_HELD, BALL_FLYING, BALL_AT_REST


@dataclass(frozen=True)
class GroundTruth:
    """Samples of the ball and the arm.

    Attributes:
        times: (T,) s, increasing.
        ball: (T, 3) ball centre in the world frame, m.
        arm: (T, 7) right-arm joint angles, rad (the robot occludes cameras).
        phase: (T,) HELD, FLYING or AT_REST.
        throw_id: which throw this is.
    """

    times: np.ndarray
    ball: np.ndarray
    arm: np.ndarray
    phase: np.ndarray
    throw_id: int = 0

    def __post_init__(self) -> None:
        n = len(self.times)
        if self.ball.shape != (n, 3) or self.arm.shape != (n, 7) or self.phase.shape != (n,):
            raise ValueError(
                f"ground truth needs (T,), (T, 3), (T, 7), (T,) arrays, got {self.times.shape}, "
                f"{self.ball.shape}, {self.arm.shape}, {self.phase.shape}"
            )
        if n < 2 or not (np.diff(self.times) > 0).all():
            raise ValueError("ground-truth times must be increasing (at least two samples)")

    def at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ball (N, 3) and arm (N, 7) linearly interpolated at `times` (clamped to the ends)."""
        ball = np.column_stack([np.interp(times, self.times, self.ball[:, i]) for i in range(3)])
        arm = np.column_stack([np.interp(times, self.times, self.arm[:, i]) for i in range(7)])
        return ball, arm

    @classmethod
    def from_throw(
        cls,
        result: ThrowResult,
        kinematics: ArmKinematics,
        hold_s: float = 0.3,
        throw_id: int = 0,
        start_time: float = 0.0,
    ) -> GroundTruth:
        """From an emulator `ThrowResult`: the held ball by kinematics, then its recorded flight.

        Args:
            result: what `BaxterEmulator.execute` returned.
            kinematics: the arm's forward kinematics (the held ball sits at the gripper offset).
            hold_s: how long the ball stays at its last position after the flight ends.
            throw_id: the throw's number.
            start_time: the emulator clock when the throw began, s. A throw's own times start
                at 0; the clock a tracker sees runs on across throws, as a mocap clock does.
        """
        offset = np.asarray(kinematics.model.config.ball.offset_in_gripper, float)
        held = result.arm_times < result.ball_times[0]
        held_ball, _ = kinematics.point_state(
            result.arm_positions[held], result.arm_velocities[held], offset
        )
        flight_arm = np.column_stack(
            [
                np.interp(result.ball_times, result.arm_times, result.arm_positions[:, i])
                for i in range(7)
            ]
        )
        dt = float(np.median(np.diff(result.ball_times)))
        rest_times = result.ball_times[-1] + dt * np.arange(1, max(int(hold_s / dt), 1) + 1)
        times = np.concatenate([result.arm_times[held], result.ball_times, rest_times])
        ball = np.concatenate(
            [
                held_ball,
                result.ball_positions,
                np.repeat(result.ball_positions[-1:], len(rest_times), 0),
            ]
        )
        arm = np.concatenate(
            [result.arm_positions[held], flight_arm, np.repeat(flight_arm[-1:], len(rest_times), 0)]
        )
        phase = np.concatenate(
            [
                np.full(held.sum(), HELD),
                np.full(len(result.ball_times), FLYING),
                np.full(len(rest_times), AT_REST),
            ]
        )
        return cls(times + start_time, ball, arm, phase, throw_id)
