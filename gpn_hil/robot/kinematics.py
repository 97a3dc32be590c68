"""Batched forward kinematics and point velocity of Baxter's right arm, in numpy.

For N joint configurations at once: the pose of the `right_gripper` frame and the linear velocity
of any point rigidly attached to it (the ball centre), v = J(q) θ̇ with the geometric Jacobian
column of revolute joint i being a_i × (p − o_i).
"""

from __future__ import annotations

import numpy as np

from gpn_hil.robot.baxter import BaxterModel


def axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rotation matrices about one axis, by Rodrigues' formula R = I + sin θ K + (1 − cos θ) K².

    Args:
        axis: (3,) unit rotation axis.
        angles: (N,) rotation angles, rad (right-handed about `axis`).

    Returns:
        (N, 3, 3) rotation matrices, one per angle.
    """
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    c, s = np.cos(angles)[:, None, None], np.sin(angles)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def _read_only(array: np.ndarray) -> np.ndarray:
    """A float copy that cannot be written, so callers of the public steps cannot bend the arm."""
    copy = np.array(array, dtype=float)
    copy.flags.writeable = False
    return copy


class ArmKinematics:
    """Forward kinematics of the chain base → right_gripper, vectorised over configurations.

    Args:
        model: the Baxter model (chain, base placement).
    """

    def __init__(self, model: BaxterModel) -> None:
        self.model = model
        base = model.base_transform()
        # Fold every run of fixed joints into the transform that precedes the next moving joint.
        steps: list[tuple[np.ndarray, np.ndarray]] = []
        pending = base
        for joint in model.chain:
            pending = pending @ joint.origin
            if joint.kind != "fixed":
                if joint.kind not in ("revolute", "continuous"):
                    raise ValueError(f"{joint.name}: only revolute arm joints are supported")
                steps.append((_read_only(pending), _read_only(joint.axis)))
                pending = np.eye(4)
        self._steps = tuple(steps)
        self._tool_offset = _read_only(pending)  # last moving joint → right_gripper

    @property
    def joint_steps(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """The chain as 7 steps, one per arm joint (s0 … w2), root first; read-only arrays.

        Step i is (T_i, a_i): T_i (4, 4) the fixed transform from joint i − 1's moving frame (the
        world frame for i = 0, so it includes the base placement) to joint i's frame, with every
        fixed joint in between folded in, m; a_i (3,) the unit rotation axis in joint i's frame.
        The pose after joint i is that before it times T_i times Rot(a_i, q_i). Any other model
        of the arm (e.g. `gpn_hil.throw.torch_model`) builds on these, so there is one chain.
        """
        return self._steps

    @property
    def tool_offset(self) -> np.ndarray:
        """(4, 4) fixed transform from the last arm joint's (w2's) moving frame to right_gripper;
        read-only, m."""
        return self._tool_offset

    def forward(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Poses along the chain for configurations `q`.

        Args:
            q: (N, 7) joint angles, rad.

        Returns:
            dict with
              'tool_position' (N, 3) and 'tool_rotation' (N, 3, 3): the right_gripper frame;
              'joint_origins' (N, 7, 3) and 'joint_axes' (N, 7, 3): each arm joint in world.
        """
        q = np.atleast_2d(np.asarray(q, float))
        n = q.shape[0]
        R = np.broadcast_to(np.eye(3), (n, 3, 3))
        p = np.zeros((n, 3))
        origins = np.empty((n, 7, 3))
        axes = np.empty((n, 7, 3))
        for i, (fixed, axis) in enumerate(self.joint_steps):
            p = p + R @ fixed[:3, 3]
            R = R @ fixed[:3, :3]
            origins[:, i] = p
            axes[:, i] = R @ axis
            R = R @ axis_rotations(axis, q[:, i])
        tool = self.tool_offset
        p = p + R @ tool[:3, 3]
        R = R @ tool[:3, :3]
        return {
            "tool_position": p,
            "tool_rotation": R,
            "joint_origins": origins,
            "joint_axes": axes,
        }

    def point_jacobian(
        self, q: np.ndarray, offset_in_tool: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World position and linear-velocity Jacobian of a point fixed in the right_gripper
        frame.

        Args:
            q: (N, 7) joint angles, rad.
            offset_in_tool: (3,) point in the right_gripper frame, m.

        Returns:
            positions (N, 3) m and Jacobian columns (N, 7, 3): row j is the point's velocity,
            m/s, per rad/s of joint j.
        """
        frames = self.forward(q)
        point = frames["tool_position"] + frames["tool_rotation"] @ np.asarray(
            offset_in_tool, float
        )
        lever = point[:, None, :] - frames["joint_origins"]  # (N, 7, 3)
        return point, np.cross(frames["joint_axes"], lever)

    def point_state(
        self, q: np.ndarray, qd: np.ndarray, offset_in_tool: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World position and linear velocity of a point fixed in the right_gripper frame.

        Args:
            q: (N, 7) joint angles, rad.
            qd: (N, 7) joint velocities, rad/s.
            offset_in_tool: (3,) point in the right_gripper frame, m.

        Returns:
            positions (N, 3) m and velocities (N, 3) m/s.
        """
        point, columns = self.point_jacobian(q, offset_in_tool)
        velocity = np.einsum("nij,ni->nj", columns, np.atleast_2d(np.asarray(qd, float)))
        return point, velocity
