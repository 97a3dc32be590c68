"""Configuration defaults that the URDF does not give: start pose, acceleration/jerk limits, ball.

Every number here is a choice, not a measurement of a real Baxter; each says where it comes from.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RIGHT_ARM_JOINTS: tuple[str, ...] = (
    "right_s0",
    "right_s1",
    "right_e0",
    "right_e1",
    "right_w0",
    "right_w1",
    "right_w2",
)

# baxter_interface.Limb.move_to_neutral(): the pose Rethink's SDK parks the arms in. Every throw
# starts here at rest (paper III.C: "the starting robot arm configuration is the same for each
# trial").
NEUTRAL_RIGHT_ARM: tuple[float, ...] = (0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)
# The left arm does not throw; it is held at the mirror image of the right arm's neutral pose.
NEUTRAL_LEFT_ARM: tuple[float, ...] = (0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)

# Rethink publishes no acceleration or jerk limits for Baxter (its URDF has position, velocity and
# effort only). These defaults are sized against the URDF effort limits (50 N·m on s0–e1, 15 N·m
# on w0–w2): with every joint at its velocity limit and accelerating at its acceleration limit at
# once, the torque beyond gravity, |M(q)·q̈ + C(q, q̇)q̇|, stays within the effort limit at the start
# pose (peak share 0.93, on s1) and reaches at worst 1.17 (s0) and 1.09 (s1) over random poses of
# the full joint range; `python benchmarks/limits_torque_check.py` prints those shares. Jerk
# limits let each joint reach its acceleration limit in 0.1 s, which keeps the commanded torque
# smooth at Baxter's 1 kHz motor loop.
DEFAULT_ACCELERATION_LIMITS: tuple[float, ...] = (6.0, 6.0, 8.0, 8.0, 16.0, 16.0, 16.0)
DEFAULT_JERK_LIMITS: tuple[float, ...] = (60.0, 60.0, 80.0, 80.0, 160.0, 160.0, 160.0)


@dataclass(frozen=True)
class BallConfig:
    """The thrown ball: a tennis-ball-sized sphere (ITF: 6.54–6.86 cm, 56–59.4 g).

    Attributes:
        radius: sphere radius in m.
        mass: kg.
        offset_in_gripper: ball centre in the `right_gripper` (fingertip) frame, m, shape (3,).
        drag_coefficient: C_d of a sphere, used only when drag is switched on.
        air_density: kg/m³, used only when drag is switched on.
    """

    radius: float = 0.033
    mass: float = 0.058
    offset_in_gripper: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drag_coefficient: float = 0.5
    air_density: float = 1.2

    def drag_constant(self) -> float:
        """k in a = -k |v| v, the quadratic-drag deceleration per unit speed squared (1/m)."""
        area = np.pi * self.radius**2
        return 0.5 * self.air_density * self.drag_coefficient * area / self.mass


@dataclass(frozen=True)
class PolicyBounds:
    """Box the 15-D policy lives in besides the joint limits.

    Attributes:
        min_release_time: shortest t_T in s; below it Eq. 3 asks for accelerations no arm gives.
        max_release_time: longest t_T in s; a throw wind-up longer than this is not a throw.
    """

    min_release_time: float = 0.3
    max_release_time: float = 2.0


@dataclass(frozen=True)
class BaxterConfig:
    """Choices about the robot that are not in its URDF."""

    start_pose: tuple[float, ...] = NEUTRAL_RIGHT_ARM
    left_arm_pose: tuple[float, ...] = NEUTRAL_LEFT_ARM
    acceleration_limits: tuple[float, ...] = DEFAULT_ACCELERATION_LIMITS
    jerk_limits: tuple[float, ...] = DEFAULT_JERK_LIMITS
    ball: BallConfig = field(default_factory=BallConfig)
    policy_bounds: PolicyBounds = field(default_factory=PolicyBounds)
    gravity: float = 9.81
