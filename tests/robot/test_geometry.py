"""`supporting_planes`: few planes around a hull that never overstate a point's distance from it,
checked against python-fcl's distance on the robot's own torso and pedestal."""

from __future__ import annotations

import fcl
import numpy as np
import pytest

from gpn_hil.robot.geometry import robot_geometry, supporting_planes


def hull_in_world(model, link: str) -> tuple[np.ndarray, fcl.CollisionObject]:
    """The link's hull: (V, 3) world vertices and the fcl object the collision check uses."""
    geometry = robot_geometry(model)
    shape = next(s for s in geometry.shapes if s.link == link and s.kind == "convex")
    pose = geometry.kinematics.link_pose(link) @ shape.origin
    hull = fcl.CollisionObject(shape.fcl_geometry(), fcl.Transform(pose[:3, :3], pose[:3, 3]))
    return shape.vertices @ pose[:3, :3].T + pose[:3, 3], hull


@pytest.mark.parametrize("link", ["torso", "pedestal"])
@pytest.mark.parametrize("degrees", [0.0, 25.0])
def test_planes_contain_the_hull_and_bound_its_distance(model, link, degrees) -> None:
    vertices, hull = hull_in_world(model, link)
    normals, offsets = supporting_planes(vertices, degrees)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    # Every vertex inside, and every plane touching the hull.
    slack = vertices @ normals.T - offsets
    assert (slack <= 1e-12).all()
    assert np.allclose(slack.max(axis=0), 0.0, atol=1e-12)
    # Points around the hull: the planes' distance never exceeds fcl's to a 1 mm sphere there.
    low, high = vertices.min(axis=0) - 0.3, vertices.max(axis=0) + 0.3
    points = np.random.default_rng(0).uniform(low, high, (300, 3))
    bound = (points @ normals.T - offsets).max(axis=1)
    outside = bound > 0.002
    assert outside.sum() > 100
    gaps = []
    for point, planes in zip(points[outside], bound[outside], strict=True):
        probe = fcl.CollisionObject(fcl.Sphere(0.001), fcl.Transform(point))
        true = fcl.distance(hull, probe, fcl.DistanceRequest(), fcl.DistanceResult()) + 0.001
        assert planes <= true + 1e-6
        gaps.append(true - planes)
    # And not much below it: measured, a median gap of 0.01 cm with every face and 0.4-0.5 cm
    # merged at 25 degrees.
    assert np.median(gaps) <= 0.015, np.median(gaps)


def test_merging_keeps_few_planes_on_the_torso(model) -> None:
    vertices, _ = hull_in_world(model, "torso")
    every, _ = supporting_planes(vertices, 0.0)
    merged, _ = supporting_planes(vertices, 25.0)
    assert len(merged) <= 30 < len(every)
