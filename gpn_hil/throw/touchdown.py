"""Where a thrown ball can touch down clear of the robot's own body.

A ball touches down with its centre one radius above the floor. Where that centre would be
within `clearance` of one of the robot's static hulls (its pedestal; the torso stands above a
ball on the floor), the ball touches the robot, and no throw at that point is collision-free:
two of Experiment 1's grid targets lie on the line of the pedestal's back face and one beside
its side face. `TouchdownPoints.aim` moves such a target out along the floor to where a ball
can touch down (6.6 cm behind the back face, 2.4 cm beside the side face, for those three),
and leaves every other target where it is. The refiner aims its landing steps there, the
landing projection its samples, and the retry loop its attempts; the planner daemon refuses a
τ smaller than the point's distance from the target (`gpn_hil.planning.refine`,
`gpn_hil.learning.generative.base`, `gpn_hil.planning.planner`, `gpn_hil.hil.planner_daemon`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.geometry import robot_geometry, supporting_planes

# A face counts as a side where its normal is within 60° of the floor's plane.
_SIDE_NORMAL_XY = 0.5
# How far beyond the ball's radius its centre is kept from a hull, m (`CandidateRefiner`'s
# `touchdown_clearance` says why 3 cm).
DEFAULT_CLEARANCE = 0.03


@dataclass(frozen=True)
class _SideFaces:
    """One static hull's side faces, unmerged (a merged plane can stand 10 cm out from a face
    at the floor).

    Attributes:
        normals: (J, 3) unit normals. offsets: (J,) supports, m: a point x is inside every face
            where normals x ≤ offsets. bottom: the hull's lowest point's height, m.
    """

    normals: np.ndarray
    offsets: np.ndarray
    bottom: float


class TouchdownPoints:
    """Touchdown points clear of the robot's static hulls.

    Args:
        model: the robot; its collision model's static convex shapes are the hulls.
        clearance: how far beyond the ball's radius its centre must be from a hull, m.

    Raises:
        ValueError: a negative clearance.
    """

    def __init__(self, model: BaxterModel, clearance: float = DEFAULT_CLEARANCE) -> None:
        if clearance < 0:
            raise ValueError(f"clearance must be at least 0 m, got {clearance}")
        self.clearance = clearance
        self.ball_radius = float(model.ball_radius)
        hulls = []
        for _, world in robot_geometry(model).static_hulls():
            normals, offsets = supporting_planes(world, 0.0)
            side = np.linalg.norm(normals[:, :2], axis=1) > _SIDE_NORMAL_XY
            hulls.append(_SideFaces(normals[side], offsets[side], float(world[:, 2].min())))
        self._hulls = tuple(hulls)

    def aim(self, target: np.ndarray) -> np.ndarray:
        """The target itself, or, where a ball touching down there would be within `clearance`
        of a hull, the point pushed out along the floor across the hull's side face that is
        nearest by its plane, to that clearance. The plane distance is a lower bound of the
        distance to the hull, so near its edges the push can be a little longer than the least
        one.

        Args:
            target: (2,) m.

        Returns:
            (2,) m.
        """
        point = np.array([*np.asarray(target, float), self.ball_radius])
        reach = self.ball_radius + self.clearance
        for _ in range(len(self._hulls) + 1):  # a push off one hull may land on another
            pushed = False
            for hull in self._hulls:
                if hull.bottom > reach:
                    continue  # above a ball on the floor (the torso)
                # Its sides only: a ball on the floor is never pushed out through the bottom.
                faces = hull.normals @ point - hull.offsets
                face = int(faces.argmax())
                deficit = reach - float(faces[face])
                if deficit > 0:
                    across = hull.normals[face, :2]
                    point[:2] += across * (deficit + 1e-6) / float(across @ across)
                    pushed = True
            if not pushed:
                break
        return point[:2]
