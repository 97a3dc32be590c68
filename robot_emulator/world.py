"""A headless pybullet world with Baxter, the floor, a ball in the right gripper and box obstacles.

`BaxterEmulator.execute()` runs one throw: the right arm's joint motors track a joint trajectory
at the control rate, the gripper lets go of the ball at the release instant, and the ball flies
until it first touches the floor or an obstacle. It returns what happened: the executed arm
trajectory, the ball trajectory, the landing point and every contact, with link names.

`ArmRun` is the same run stepped by its caller (the wire-level robot emulations drive one from the
commands they receive). Both drive the world only through its stepping API: `reset_to_start`,
`command`/`hold`, `apply_ball_force`, `step`, `arm_state`, `ball_state`, `attach_ball`/
`release_ball`, `contact_points`/`describe_contact`, `next_throw` and `time_step`.

`EmulatorConfig.reality_gap` (`robot_emulator.reality_gap`, off by default) makes the arm differ
from this ideal one as a real Baxter does: late release, joint velocity error at release, ball
slip, air drag, calibration offsets between the true and the reported joint angles.

Modelling choices, and why:
- While held, the ball is kinematically attached: after every physics step it is placed at the
  gripper point and given that point's velocity. A real gripper holds the ball rigidly; a soft
  pybullet constraint would add spurious spring dynamics at release.
- The ball never collides with the gripper it sits in (the fingers overlap it by design).
- Pairs of robot links that are rigidly joined, joined by one joint, or already touching at the
  start pose (the URDF's overlapping cylinders) never report self-contact. The list comes from
  `gpn_hil.robot.geometry`, so the python-fcl checker and the emulator share it.
- Only the right arm moves: every other joint is frozen into a fixed joint at its hold pose.
- The pedestal stands on the floor, so pedestal–floor contact is not reported.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.baxter import BaxterModel, resolved_urdf_path
from gpn_hil.robot.config import RIGHT_ARM_JOINTS
from gpn_hil.robot.geometry import robot_geometry
from gpn_hil.robot.kinematics import ArmKinematics
from robot_emulator.reality_gap import RealityGap, ThrowDraw, velocity_error_profile

logger = logging.getLogger(__name__)

# How long a stopped arm is simulated holding its position, s.
STOP_HOLD_S = 0.3
# monitor(t, q, qd, ball, held) -> keep going?
StepMonitor = Callable[[float, list, list, tuple, bool], bool]
# pybullet ids of two touching things: (body_a, link_a, body_b, link_b); link -1 is a body's base.
BodyLinkPair = tuple[int, int, int, int]


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulator runs.

    Attributes:
        physics_hz: physics steps per second (Baxter's motor loop is 1 kHz).
        control_hz: joint-command updates per second; must divide physics_hz.
        realtime: pace the simulation to the wall clock; False is the fast batch mode.
        motor_force_limits: per-joint force limits of the right-arm motors, N·m; None takes the
            URDF effort limits plus the neutral-pose gravity torque, since Baxter's s1 carries a
            gravity spring and its controller adds gravity feed-forward (see `_motor_forces`).
        position_gain, velocity_gain: pybullet's position-control gains (Kp, Kd).
        release_jitter_s: shorthand for a `reality_gap` with only a release jitter: std of a
            random delay added to each release, s (gripper latency); 0 releases exactly at the
            commanded instant.
        seed: seeds the gap the shorthands build (a `reality_gap` carries its own seed).
        max_flight_s: give up on a ball that has not landed this long after release.
        drag: shorthand for a `reality_gap` with only quadratic air drag on the ball in flight.
        reality_gap: how the emulated arm differs from an ideal one (release delay and jitter,
            joint velocity error at release, ball slip, air drag, joint offsets), seeded; off by
            default. See `robot_emulator.reality_gap`. Every effect lives there: after
            construction the shorthands above have been folded into it, and the emulator reads
            only it.

    Raises:
        ValueError: bad rates, or a shorthand set together with an enabled `reality_gap`.
    """

    physics_hz: int = 1000
    control_hz: int = 1000
    realtime: bool = False
    motor_force_limits: tuple[float, ...] | None = None
    position_gain: float = 0.5
    velocity_gain: float = 1.0
    release_jitter_s: float = 0.0
    seed: int = 0
    max_flight_s: float = 4.0
    drag: bool = False
    reality_gap: RealityGap = field(default_factory=RealityGap)

    def __post_init__(self) -> None:
        if self.physics_hz <= 0 or self.control_hz <= 0 or self.physics_hz % self.control_hz:
            raise ValueError(
                f"control_hz ({self.control_hz}) must be a positive divisor of physics_hz "
                f"({self.physics_hz})"
            )
        gap = RealityGap.from_config(self.reality_gap)
        if self.release_jitter_s < 0.0:
            raise ValueError(f"release_jitter_s must be ≥ 0, got {self.release_jitter_s}")
        if self.release_jitter_s > 0.0 or self.drag:
            shorthand = RealityGap.only(
                seed=self.seed, release_jitter_s=self.release_jitter_s, drag=self.drag
            )
            if gap.enabled and gap != shorthand:
                raise ValueError(
                    "release_jitter_s and drag are shorthands for a reality gap: set them in "
                    "reality_gap (release_jitter_s, drag) when one is enabled"
                )
            gap = shorthand
        object.__setattr__(self, "reality_gap", gap)


@dataclass(frozen=True)
class Contact:
    """The start of one contact between two bodies.

    Attributes:
        kind: 'ball-floor', 'ball-obstacle', 'ball-robot', 'robot-obstacle', 'robot-self'
            or 'robot-floor'.
        first: 'ball', 'floor', 'obstacle/<name>' or 'robot/<link>'.
        second: same naming.
        time: s since the start of motion when the contact was first seen.
        position: (3,) a contact point on `first`, m. Only points where the shapes touch, or
            where Bullet applies a contact force, count (it also lists points a few mm apart).
    """

    kind: str
    first: str
    second: str
    time: float
    position: tuple[float, float, float]


@dataclass(frozen=True)
class ThrowResult:
    """What one executed throw did.

    Attributes:
        arm_times: (K,) s. arm_positions, arm_velocities: (K, 7) measured right-arm joint states.
        ball_times: (B,) s. ball_positions: (B, 3) ball centre from release to landing.
        release_time: s, when the gripper actually let go; None if the arm was stopped first.
        release_position, release_velocity: (3,) ball state at that instant (None likewise).
        landing_point: (2,) ball centre (x, y) at touchdown on the floor, or at first contact with
            an obstacle; None if the ball never landed within `max_flight_s`.
        landing_time: s since start of motion, or None.
        landed_on: 'floor', 'obstacle/<name>', or 'nothing'.
        contacts: every contact that began during the throw, in time order.
        stopped_at: s, when a monitor stopped the arm (it then held its position); None if the
            trajectory ran to its end.
    """

    arm_times: np.ndarray
    arm_positions: np.ndarray
    arm_velocities: np.ndarray
    ball_times: np.ndarray
    ball_positions: np.ndarray
    release_time: float | None
    release_position: np.ndarray | None
    release_velocity: np.ndarray | None
    landing_point: np.ndarray | None
    landing_time: float | None
    landed_on: str
    contacts: tuple[Contact, ...] = field(default_factory=tuple)
    stopped_at: float | None = None

    @property
    def self_collided(self) -> bool:
        """Whether the robot touched itself (outside the allowed pairs)."""
        return any(c.kind == "robot-self" for c in self.contacts)

    @property
    def ball_hit_obstacle(self) -> bool:
        """Whether the ball touched an obstacle before (or instead of) the floor."""
        return any(c.kind == "ball-obstacle" for c in self.contacts)

    @property
    def robot_hit_obstacle(self) -> bool:
        """Whether any robot link touched an obstacle."""
        return any(c.kind == "robot-obstacle" for c in self.contacts)


class BaxterEmulator:
    """The pybullet Baxter world, headless.

    Args:
        config: `EmulatorConfig`; defaults to 1 kHz physics and control, fast mode.
        model: the Baxter model; the default one if None.
        obstacles: boxes to place in the world.

    `execute` runs a whole throw. To step the world yourself (as `ArmRun` does): `reset_to_start`,
    then per physics step `command` (or `hold`), `step`, and read `arm_state`, `ball_state` and
    `contact_points`; `release_ball` lets go, `attach_ball` hands the gripper a new ball.

    Use as a context manager, or call `close()`.
    """

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        model: BaxterModel | None = None,
        obstacles: tuple[BoxObstacle, ...] | list[BoxObstacle] = (),
    ) -> None:
        self.config = config or EmulatorConfig()
        self.model = model or BaxterModel()
        # The session's share of the reality gap (calibration offsets, velocity gain errors);
        # each throw draws its own from it (`next_throw`).
        self.gap = self.config.reality_gap.session(len(RIGHT_ARM_JOINTS))
        bias = self.gap.joint_bias
        self._bias = None if bias is None else [float(b) for b in bias]
        self._ball_offset = tuple(float(v) for v in self.model.config.ball.offset_in_gripper)
        self._client = pb.connect(pb.DIRECT)
        self._dt = 1.0 / self.config.physics_hz
        self._obstacles: dict[int, str] = {}
        self._initial_state: int | None = None
        # The ball's (position, velocity) tuples as of the last step, and whether the gripper
        # holds it; `attach_ball` sets both when the world is built.
        self._ball_state: tuple[tuple[float, ...], tuple[float, ...]]
        self._ball_held = True
        try:
            self._build_world()
            self.set_obstacles(obstacles)
        except Exception:
            self.close()
            raise

    # -- set-up -----------------------------------------------------------------------------

    def _build_world(self) -> None:
        c = self._client
        pb.setGravity(0, 0, -self.model.config.gravity, physicsClientId=c)
        pb.setTimeStep(self._dt, physicsClientId=c)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.floor = pb.createMultiBody(0, plane, physicsClientId=c)
        # Implicit cylinders: by default pybullet tessellates URDF cylinders into padded hulls,
        # which makes them touch ~2 mm early compared with the exact shapes fcl checks.
        flags = (
            pb.URDF_USE_SELF_COLLISION
            | pb.URDF_USE_INERTIA_FROM_FILE
            | pb.URDF_USE_IMPLICIT_CYLINDER
        )
        self.robot = pb.loadURDF(
            str(resolved_urdf_path(self.model.frozen_joints())),
            basePosition=[0, 0, self.model.base_height],
            useFixedBase=True,
            flags=flags,
            physicsClientId=c,
        )
        self._joint_index: dict[str, int] = {}
        self._link_names: dict[int, str] = {-1: "base"}
        for i in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, i, physicsClientId=c)
            self._joint_index[info[1].decode()] = i
            self._link_names[i] = info[12].decode()
        self._link_index = {name: i for i, name in self._link_names.items()}
        self._arm = [self._joint_index[n] for n in RIGHT_ARM_JOINTS]
        self._tool = self._link_index["right_gripper"]

        ball_cfg = self.model.config.ball
        sphere = pb.createCollisionShape(pb.GEOM_SPHERE, radius=ball_cfg.radius, physicsClientId=c)
        self.ball = pb.createMultiBody(ball_cfg.mass, sphere, physicsClientId=c)
        pb.changeDynamics(self.ball, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        pb.setCollisionFilterPair(
            self.floor, self.robot, -1, self._link_index["pedestal"], 0, physicsClientId=c
        )
        self._reset_robot(self.model.start_pose)
        self.allowed_self_contacts = self._apply_collision_filters()  # sorted link-name pairs
        # Lists, built once: pybullet converts its arguments on every motor command.
        self._forces = list(self._motor_forces())
        self._position_gains = [self.config.position_gain] * 7
        self._velocity_gains = [self.config.velocity_gain] * 7

    def _apply_collision_filters(self) -> frozenset[tuple[str, str]]:
        # Allowed robot pairs, and the ball against the gripper holding it, never collide.
        geometry = robot_geometry(self.model)
        index = self._link_index
        for a, b in geometry.allowed:
            if a in index and b in index:
                pb.setCollisionFilterPair(
                    self.robot, self.robot, index[a], index[b], 0, physicsClientId=self._client
                )
        for link in geometry.gripper_links:
            pb.setCollisionFilterPair(
                self.ball, self.robot, -1, index[link], 0, physicsClientId=self._client
            )
        return geometry.allowed

    def _motor_forces(self) -> np.ndarray:
        if self.config.motor_force_limits is not None:
            forces = np.asarray(self.config.motor_force_limits, float)
            if forces.shape != (7,) or (forces <= 0).any():
                raise ValueError("motor_force_limits needs 7 positive numbers")
            return forces
        # Baxter's s1 has a gravity-compensating spring and its joint controller adds gravity
        # feed-forward, so the URDF effort limit is headroom *above* holding the arm up. pybullet
        # motors must also carry gravity, hence effort + the gravity torque at the start pose.
        # Every other joint is frozen, so the arm's are the only degrees of freedom, in order.
        q = [pb.getJointState(self.robot, i, physicsClientId=self._client)[0] for i in self._arm]
        gravity = pb.calculateInverseDynamics(
            self.robot, q, [0.0] * 7, [0.0] * 7, physicsClientId=self._client
        )
        return self.model.limits.effort + np.abs(gravity)

    def _reset_robot(self, arm_positions: np.ndarray) -> None:
        for joint, q in zip(self._arm, arm_positions, strict=True):
            pb.resetJointState(self.robot, joint, float(q), 0.0, physicsClientId=self._client)
        self.attach_ball()

    def set_obstacles(self, obstacles: tuple[BoxObstacle, ...] | list[BoxObstacle]) -> None:
        """Replace the world's box obstacles."""
        c = self._client
        for body in self._obstacles:
            pb.removeBody(body, physicsClientId=c)
        self._obstacles = {}
        for box in obstacles:
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=list(box.half_extents), physicsClientId=c
            )
            body = pb.createMultiBody(
                0,
                shape,
                basePosition=list(box.center),
                baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, box.yaw]),
                physicsClientId=c,
            )
            self._obstacles[body] = box.name
        # Every throw restores this snapshot (robot at the start pose, ball in hand), which also
        # clears the contact caches, so a throw does not depend on the one before it. With a
        # calibration offset the arm truly stands off the start pose its sensors report.
        start = self.model.start_pose
        self._reset_robot(start if self._bias is None else start + np.array(self._bias))
        if self._initial_state is not None:
            pb.removeState(self._initial_state, physicsClientId=c)
        self._initial_state = pb.saveState(physicsClientId=c)

    @property
    def physics_client(self) -> int:
        """The pybullet client id of this world (for inspection and benchmarks)."""
        return self._client

    @property
    def time_step(self) -> float:
        """Duration of one physics step (`step`), s."""
        return self._dt

    # -- stepping ---------------------------------------------------------------------------

    def reset_to_start(self) -> None:
        """Restore the snapshot: arm at rest at the start pose, ball in the gripper, no contacts.

        Taken by `set_obstacles`, so nothing of an earlier run carries over.
        """
        pb.restoreState(self._initial_state, physicsClientId=self._client)
        self.attach_ball()

    def command(
        self, positions: Sequence[float] | np.ndarray, velocities: Sequence[float] | np.ndarray
    ) -> None:
        """Set the right-arm motor targets, held until the next command.

        Args:
            positions: (7,) joint targets, rad, in `RIGHT_ARM_JOINTS` order, as the arm's joint
                sensors read them (with a reality gap's offsets, the true angles differ).
            velocities: (7,) feed-forward joint velocities, rad/s.
        """
        if self._bias is not None:
            positions = [q + b for q, b in zip(positions, self._bias, strict=True)]
        pb.setJointMotorControlArray(
            self.robot,
            self._arm,
            pb.POSITION_CONTROL,
            targetPositions=positions,
            targetVelocities=velocities,
            forces=self._forces,
            positionGains=self._position_gains,
            velocityGains=self._velocity_gains,
            physicsClientId=self._client,
        )

    def hold(self, positions: Sequence[float] | np.ndarray) -> None:
        """Hold the right arm at (7,) joint positions, rad, with zero velocity."""
        self.command(positions, [0.0] * 7)

    def apply_ball_force(self, force: Sequence[float]) -> None:
        """Push the ball's centre with (3,) `force`, N, world frame, during the next `step` only.

        pybullet clears external forces after every step, so apply it before each one.
        """
        pb.applyExternalForce(
            self.ball, -1, force, self._ball_state[0], pb.WORLD_FRAME, physicsClientId=self._client
        )

    def step(self) -> None:
        """Advance the physics by `time_step`, then update `ball_state`.

        A held ball is put back at the gripper point with that point's velocity (the rigid grip
        of the module docstring); a released one is read from the simulation.
        """
        c = self._client
        pb.stepSimulation(physicsClientId=c)
        if self._ball_held:
            self._place_ball_in_gripper()
        else:
            self._ball_state = (
                pb.getBasePositionAndOrientation(self.ball, physicsClientId=c)[0],
                pb.getBaseVelocity(self.ball, physicsClientId=c)[0],
            )

    def arm_state(self) -> tuple[list[float], list[float]]:
        """The right arm's measured joint state now.

        Returns:
            (7,) positions, rad, and (7,) velocities, rad/s, in `RIGHT_ARM_JOINTS` order (lists,
            for speed): what the joint sensors report, so with a reality gap's calibration
            offsets the true angles differ by them.
        """
        states = pb.getJointStates(self.robot, self._arm, physicsClientId=self._client)
        if self._bias is not None:
            return [s[0] - b for s, b in zip(states, self._bias, strict=True)], [
                s[1] for s in states
            ]
        return [s[0] for s in states], [s[1] for s in states]

    @property
    def ball_state(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The ball's (3,) centre position, m, and (3,) velocity, m/s, world frame, as of the
        last `step` or `attach_ball` (tuples, for speed)."""
        return self._ball_state

    @property
    def ball_held(self) -> bool:
        """Whether the gripper holds the ball."""
        return self._ball_held

    def attach_ball(self) -> None:
        """Put a ball in the gripper where it is now (a person hands it one); it is held."""
        self._ball_held = True
        self._place_ball_in_gripper()

    def release_ball(self, velocity_change: Sequence[float] | None = None) -> None:
        """Let go of the ball: from the next `step` on it flies from its current state.

        Args:
            velocity_change: (3,) m/s added to the ball's velocity as it leaves (a reality
                gap's slip); None leaves it the gripper point's.
        """
        self._ball_held = False
        if velocity_change is not None:
            position, velocity = self._ball_state
            velocity = tuple(v + dv for v, dv in zip(velocity, velocity_change, strict=True))
            _, angular = pb.getBaseVelocity(self.ball, physicsClientId=self._client)
            pb.resetBaseVelocity(self.ball, velocity, angular, physicsClientId=self._client)
            self._ball_state = (position, velocity)

    def next_throw(self) -> ThrowDraw:
        """The reality gap's draws for the next throw of this session (zeros when it is off)."""
        return self.gap.next_throw()

    def contact_points(self) -> list[tuple[BodyLinkPair, tuple[float, float, float]]]:
        """Where things touch now, after the last `step`.

        Returns:
            one (pair, position) per contact point: the pybullet `BodyLinkPair` and a (3,) point
            on its first body, m. Only points where the shapes touch, or where Bullet applies a
            contact force, count: it also keeps manifold points up to a few mm apart.
        """
        return [
            ((point[1], point[3], point[2], point[4]), point[5])
            for point in pb.getContactPoints(physicsClientId=self._client)
            # point[8] is the separation, m; point[9] the normal force, N. A point apart still
            # counts when it pushes (a speculative contact deflecting the ball).
            if not (point[8] > 0.0 and point[9] <= 0.0)
        ]

    def describe_contact(
        self, pair: BodyLinkPair, time: float, position: Sequence[float]
    ) -> Contact:
        """The `Contact`, with kind and names, of a pair from `contact_points`.

        Args:
            pair: the touching bodies and links.
            time: s, when the contact was seen.
            position: (3,) the contact point on the first body, m.
        """
        body_a, link_a, body_b, link_b = pair
        x, y, z = position
        return Contact(
            kind=self._classify(body_a, body_b),
            first=self._name(body_a, link_a),
            second=self._name(body_b, link_b),
            time=time,
            position=(x, y, z),
        )

    def _place_ball_in_gripper(self) -> None:
        # Called every physics step while the ball is held, so it avoids numpy for 3-vectors.
        c = self._client
        state = pb.getLinkState(
            self.robot,
            self._tool,
            computeLinkVelocity=1,
            computeForwardKinematics=1,
            physicsClientId=c,
        )
        frame_position, frame_orientation, linear, angular = state[4], state[5], state[6], state[7]
        position, _ = pb.multiplyTransforms(
            frame_position, frame_orientation, self._ball_offset, (0, 0, 0, 1)
        )
        rx, ry, rz = (position[i] - frame_position[i] for i in range(3))
        wx, wy, wz = angular
        velocity = (
            linear[0] + wy * rz - wz * ry,
            linear[1] + wz * rx - wx * rz,
            linear[2] + wx * ry - wy * rx,
        )
        pb.resetBasePositionAndOrientation(
            self.ball, position, frame_orientation, physicsClientId=c
        )
        pb.resetBaseVelocity(self.ball, velocity, angular, physicsClientId=c)
        self._ball_state = (position, velocity)

    def _name(self, body: int, link: int) -> str:
        if body == self.ball:
            return "ball"
        if body == self.floor:
            return "floor"
        if body == self.robot:
            return f"robot/{self._link_names[link]}"
        return f"obstacle/{self._obstacles.get(body, body)}"

    def _classify(self, body_a: int, body_b: int) -> str:
        def role(body: int) -> str:
            if body == self.ball:
                return "ball"
            if body == self.robot:
                return "robot"
            return "floor" if body == self.floor else "obstacle"

        roles = sorted(
            (role(body_a), role(body_b)), key=["ball", "robot", "floor", "obstacle"].index
        )
        if roles == ["robot", "robot"]:
            return "robot-self"
        return "-".join(roles)

    def check_trajectory(self, trajectory: JointTrajectory, release_time: float) -> None:
        """Refuse a trajectory this emulator cannot run; raises ValueError saying why."""
        if tuple(trajectory.joint_names) != RIGHT_ARM_JOINTS:
            raise ValueError(
                f"trajectory joints {trajectory.joint_names} must be the right arm's "
                f"{RIGHT_ARM_JOINTS} in that order"
            )
        if not (np.isfinite(release_time) and 0.0 <= release_time <= trajectory.duration):
            raise ValueError(
                f"release_time {release_time} must lie within the trajectory [0, "
                f"{trajectory.duration:.3f}] s"
            )
        if abs(trajectory.times[0]) > 1e-9:
            raise ValueError("trajectory must start at t = 0")
        jump = np.abs(trajectory.positions[0] - self.model.start_pose).max()
        if jump > 1e-3:
            raise ValueError(
                f"trajectory starts {jump:.4f} rad away from the start pose; throws start there"
            )

    def execute(
        self,
        trajectory: JointTrajectory,
        release_time: float,
        monitor: StepMonitor | None = None,
    ) -> ThrowResult:
        """Run one throw from the start pose.

        Args:
            trajectory: right-arm joint trajectory starting at the start pose at t = 0.
            release_time: s after the start at which the gripper opens.
            monitor: called after every physics step as monitor(t, q, qd, ball, held) with the
                arm's joint positions and velocities, the ball centre and whether the gripper
                still holds it (tuples, for speed). Returning False stops the arm: it holds its
                position from then on (joint targets frozen, zero velocity) and, if it has not
                let go yet, keeps the ball. A flying ball is followed to its landing; a held one
                for `STOP_HOLD_S`.

        Returns:
            `ThrowResult`.

        Raises:
            ValueError: the trajectory is refused (nothing is simulated).
        """
        self.check_trajectory(trajectory, release_time)
        run = ArmRun(self)
        dt = self._dt
        control_every = self.config.physics_hz // self.config.control_hz
        # A reality gap opens the gripper late (the lag is 0 without one).
        release_step = round((release_time + run.draw.release_lag_s) / dt)
        arm_steps = int(np.ceil(trajectory.duration / dt))
        max_steps = release_step + int(self.config.max_flight_s / dt)
        stop_step: int | None = None
        hold_steps = round(STOP_HOLD_S / dt)
        # Commands for every control tick, interpolated from the trajectory's samples.
        ticks = np.arange(0, arm_steps + 1, control_every) * dt
        target_q, target_qd = trajectory.interpolate(ticks)
        if self.gap.velocity_gain is not None:
            target_q, target_qd = self._with_velocity_error(
                ticks, target_q, target_qd, release_step * dt, run.draw
            )
        wall_start = time.perf_counter()
        step = -1
        while step + 1 < max_steps:
            step += 1
            if stop_step is None and step % control_every == 0:
                tick = min(step // control_every, len(ticks) - 1)
                run.command(target_q[tick], target_qd[tick])
            run.step(release=step + 1 >= release_step and stop_step is None)
            t = run.t
            if self.config.realtime:
                lag = wall_start + t - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
            if (
                stop_step is None
                and monitor is not None
                and not monitor(t, run.q, run.qd, run.ball, run.held)
            ):
                stop_step = step
                run.hold(run.q)
                # Follow a flying ball to its landing; a held one only through the hold.
                max_steps = step + hold_steps if run.held else max(max_steps, step + hold_steps)
            if run.landed_on != "nothing" and (
                step + 1 >= arm_steps if stop_step is None else step >= stop_step + hold_steps
            ):
                break
        if run.release_state is None and stop_step is None:  # impossible after check_trajectory
            raise RuntimeError("the ball was never released")
        return run.result(None if stop_step is None else (stop_step + 1) * dt)

    def _with_velocity_error(
        self,
        ticks: np.ndarray,
        target_q: np.ndarray,
        target_qd: np.ndarray,
        release: float,
        draw: ThrowDraw,
    ) -> tuple[np.ndarray, np.ndarray]:
        # The arm tracks its joint velocities at release with the reality gap's error: the
        # motor targets get a smooth excursion whose velocity is that error at the release
        # instant and which vanishes away from it, so the joints' positions at release and the
        # rest of the throw are as commanded. The joint states show it, as a real arm's would.
        tick = min(int(np.searchsorted(ticks, release - 1e-12)), len(ticks) - 1)
        error = self.gap.release_velocity_error(draw, target_qd[tick])
        shape, rate = velocity_error_profile(ticks, release)
        return target_q + np.outer(shape, error), target_qd + np.outer(rate, error)

    def close(self) -> None:
        """Disconnect from pybullet; idempotent."""
        if self._client is not None and self._client >= 0:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=self._client)
        self._client = None

    def __enter__(self) -> BaxterEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ArmRun:
    """The arm stepped by its caller: motor targets, the gripper, one physics step at a time.

    `BaxterEmulator.execute` drives one through a whole trajectory; the wire-level robot
    emulations (`robot_emulator.wire_robots`) drive one from the commands they receive. It
    starts from the emulator's snapshot (start pose, ball in hand); times are s since then.
    It adds to the emulator's stepping API the bookkeeping of a throw: the release, the landing,
    the contacts that begin, and (with `record`) the arm's and the ball's trajectories.

    Args:
        emulator: the world it steps.
        record: keep every sample for `result()` (a long-running robot emulation does not).
    """

    def __init__(self, emulator: BaxterEmulator, record: bool = True) -> None:
        self.emulator = emulator
        self.record = record
        emulator.reset_to_start()
        ball = emulator.model.config.ball
        gap = emulator.config.reality_gap
        self._drag = ball.drag_constant() if gap.drag_on else 0.0
        self._slips = gap.slips
        self._kinematics: ArmKinematics | None = None  # built for the first velocity error
        self._offset = np.asarray(ball.offset_in_gripper, float)
        self.draw = emulator.next_throw()  # this throw's share of the reality gap
        self.steps = 0
        self.q, self.qd = emulator.arm_state()
        self._clear()

    def _clear(self) -> None:
        self.arm_t: list[float] = []
        self.arm_q: list[list[float]] = []
        self.arm_qd: list[list[float]] = []
        self.ball_t: list[float] = []
        self.ball_p: list[tuple] = []
        self.contacts: list[Contact] = []
        self._touching: set[BodyLinkPair] = set()
        self.release_state: tuple | None = None
        self.landing_point: np.ndarray | None = None
        self.landing_time: float | None = None
        self.landed_on = "nothing"

    @property
    def t(self) -> float:
        """s since the run began."""
        return self.steps * self.emulator.time_step

    @property
    def ball(self) -> tuple:
        """(3,) the ball centre, m."""
        return self.emulator.ball_state[0]

    @property
    def held(self) -> bool:
        """Whether the gripper still holds the ball."""
        return self.emulator.ball_held

    def command(self, q: Sequence[float] | np.ndarray, qd: Sequence[float] | np.ndarray) -> None:
        """Joint-motor targets (7,) positions, rad, and (7,) velocities, rad/s."""
        self.emulator.command(q, qd)

    def hold(self, q: Sequence[float] | np.ndarray) -> None:
        """Hold the (7,) positions with zero velocity."""
        self.emulator.hold(q)

    def new_ball(self) -> None:
        """A new ball in the gripper where it is now (a person hands it one); the records of
        the previous throw are dropped; it is a new throw of the reality gap."""
        self._clear()
        self.draw = self.emulator.next_throw()
        self.emulator.attach_ball()

    def step(self, release: bool = False, velocity_error: np.ndarray | None = None) -> None:
        """One physics step; with `release`, the gripper lets go at its end (if it holds).

        Args:
            velocity_error: (7,) rad/s the joints move faster than the physics has them as the
                ball leaves: the reality gap's tracking error, for a caller that learns of the
                release only as it happens (a wire robot) and so cannot shape the motor targets
                around it as `BaxterEmulator.execute` does. The ball leaves with the gripper
                point's velocity from it added, taken at the joints' reported angles (a 0.5°
                calibration offset changes it by under 1 %); the arm's own motion does not
                show it.
        """
        e = self.emulator
        if not e.ball_held and self._drag > 0.0:
            v = np.array(e.ball_state[1])
            e.apply_ball_force(-self._drag * e.model.config.ball.mass * np.linalg.norm(v) * v)
        before_step = e.ball_state
        e.step()
        self.steps += 1
        t = self.t
        self.q, self.qd = e.arm_state()
        if self.record:
            self.arm_t.append(t)
            self.arm_q.append(self.q)
            self.arm_qd.append(self.qd)
        if not e.ball_held:
            self._record_ball(t)
        elif release:
            change = np.array(self._slip(e.ball_state[1])) if self._slips else np.zeros(3)
            if velocity_error is not None:
                if self._kinematics is None:
                    self._kinematics = ArmKinematics(e.model)
                change += self._kinematics.point_state(
                    np.array(self.q)[None], np.asarray(velocity_error, float)[None], self._offset
                )[1][0]
            e.release_ball(change.tolist() if change.any() else None)
            self.release_state = (t, *e.ball_state)
            self._record_ball(t)
        self._contacts(t, before_step)

    def _slip(self, velocity: Sequence[float]) -> list[float]:
        # The gap's slip is drawn per m/s of release speed.
        speed = float(np.linalg.norm(velocity))
        return [float(v) * speed for v in self.draw.slip]

    def _record_ball(self, t: float) -> None:
        if self.record:
            self.ball_t.append(t)
            self.ball_p.append(self.emulator.ball_state[0])

    def _contacts(self, t: float, before_step: tuple) -> None:
        e = self.emulator
        for pair, position in e.contact_points():
            if pair in self._touching:
                continue
            self._touching.add(pair)
            contact = e.describe_contact(pair, t, position)
            self.contacts.append(contact)
            if (
                self.landed_on == "nothing"
                and not e.ball_held
                and "ball" in (contact.first, contact.second)
            ):
                other = contact.second if contact.first == "ball" else contact.first
                if other == "floor":
                    self.landed_on = "floor"
                    self.landing_point, dt_land = self._touchdown(before_step)
                    self.landing_time = t - e.time_step + dt_land
                elif other.startswith("obstacle/"):
                    self.landed_on = other
                    self.landing_point, self.landing_time = np.array(e.ball_state[0][:2]), t

    def _touchdown(self, state: tuple) -> tuple[np.ndarray, float]:
        # The contact is seen at the end of the step that reached the floor; solve the last
        # (drag-free, 1 ms) ballistic arc from the state before it for the exact touchdown.
        p, v = np.asarray(state[0]), np.asarray(state[1])
        model = self.emulator.model
        g, r = model.config.gravity, model.ball_radius
        height = max(p[2] - r, 0.0)
        t = (v[2] + np.sqrt(v[2] ** 2 + 2 * g * height)) / g
        return p[:2] + v[:2] * t, float(t)

    def result(self, stopped_at: float | None = None) -> ThrowResult:
        """What the recorded run did."""
        release = self.release_state or (None, None, None)
        return ThrowResult(
            arm_times=np.array(self.arm_t),
            arm_positions=np.array(self.arm_q),
            arm_velocities=np.array(self.arm_qd),
            ball_times=np.array(self.ball_t),
            ball_positions=np.array(self.ball_p, dtype=float).reshape(-1, 3),
            release_time=release[0],
            release_position=None if release[1] is None else np.array(release[1]),
            release_velocity=None if release[2] is None else np.array(release[2]),
            landing_point=self.landing_point,
            landing_time=self.landing_time,
            landed_on=self.landed_on,
            contacts=tuple(self.contacts),
            stopped_at=stopped_at,
        )
