"""Comparing a robot's own description (URDF) with a driver's configured joints and limits."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

TOLERANCE = 1e-3  # rad, rad/s: URDFs print limits to 4 or so digits


def limit_disagreements(
    urdf: str,
    joints: tuple[str, ...],
    lower: np.ndarray,
    upper: np.ndarray,
    velocity: np.ndarray,
) -> list[str]:
    """Every way the URDF's limits for `joints` differ from the configured ones ([] if none).

    A joint missing from the URDF, or with no limit element, is a disagreement; so is a
    configured range wider than the robot's, or a different velocity limit.
    """
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as exc:
        return [f"the robot description is not valid URDF: {exc}"]
    found = {j.get("name"): j for j in root.iter("joint")}
    problems = []
    for k, name in enumerate(joints):
        joint = found.get(name)
        limit = None if joint is None else joint.find("limit")
        if limit is None:
            problems.append(f"{name}: not a limited joint in the robot description")
            continue
        robot = {
            "lower": float(limit.get("lower", "nan")),
            "upper": float(limit.get("upper", "nan")),
            "velocity": float(limit.get("velocity", "nan")),
        }
        config = {"lower": lower[k], "upper": upper[k], "velocity": velocity[k]}
        for key in ("lower", "upper", "velocity"):
            if not abs(robot[key] - config[key]) <= TOLERANCE:
                problems.append(
                    f"{name}: {key} limit {robot[key]:.4f} on the robot, {config[key]:.4f} in "
                    "the driver's config"
                )
    return problems
