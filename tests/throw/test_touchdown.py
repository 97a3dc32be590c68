"""Touchdown points: a target where a ball would touch the robot's pedestal is moved out along
the floor to where it touches down clear; every other target is left where it is."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from gpn_hil.robot.geometry import robot_geometry
from gpn_hil.throw.touchdown import TouchdownPoints


def _outside_by(model, point: np.ndarray) -> float:
    """How far the centre of a ball touching down at `point` is outside the nearest static
    hull that reaches down to it, by the hull's face planes (scipy's, not the code under test's):
    a lower bound of its distance, negative inside, m."""
    centre = np.array([*point, model.ball_radius])
    distances = []
    for _, world in robot_geometry(model).static_hulls():
        if world[:, 2].min() > 2 * model.ball_radius:
            continue  # the torso, above any ball on the floor
        equations = ConvexHull(world).equations  # (F, 4): n · x + c ≤ 0 inside
        distances.append(float((equations[:, :3] @ centre + equations[:, 3]).max()))
    return min(distances)


def test_a_target_at_the_pedestal_is_moved_out_to_the_clearance(model) -> None:
    points = TouchdownPoints(model, clearance=0.03)
    reach = model.ball_radius + 0.03
    # Experiment 1's grid targets on the line of the pedestal's back face and beside its side.
    grid = (
        ((-0.49959373, -0.19647203), 0.066),
        ((-0.49959373, 0.27290306), 0.066),
        ((0.05948368, -0.45537312), 0.024),
    )
    for target, moved in grid:
        assert _outside_by(model, np.array(target)) < reach
        aimed = points.aim(np.array(target))
        assert np.linalg.norm(aimed - target) == pytest.approx(moved, abs=1e-3)
        assert _outside_by(model, aimed) >= reach - 1e-6
        np.testing.assert_array_equal(points.aim(aimed), aimed)  # clear now: left there


def test_a_clear_target_is_left_where_it_is_and_a_bad_clearance_refused(model) -> None:
    points = TouchdownPoints(model)
    for target in ((1.2, -1.0), (1.5, 0.0), (-0.8, -0.2)):
        np.testing.assert_array_equal(points.aim(np.array(target)), target)
    with pytest.raises(ValueError, match="clearance must be at least 0 m"):
        TouchdownPoints(model, clearance=-0.01)
