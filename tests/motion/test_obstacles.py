"""Obstacle maps: JSON form, validation on load, seeded generators."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gpn_hil.motion.obstacles import (
    BoxObstacle,
    ObstacleMap,
    ObstacleMapError,
    OcclusionSettings,
    random_occlusion_map,
    robot_keep_out,
    wall_between,
)


def test_round_trip(tmp_path: Path) -> None:
    original = ObstacleMap(
        (
            BoxObstacle("a", (1.0, 0.5, 0.2), (0.1, 0.2, 0.2), yaw=0.4),
            BoxObstacle("b", (2.0, -1.0, 0.5), (0.05, 0.6, 0.5)),
        ),
        "hand-made",
    )
    path = original.save(tmp_path / "maps" / "m.json")
    assert ObstacleMap.load(path) == original
    assert not list(path.parent.glob("*.tmp"))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "malformed JSON"),
        ('{"format": "something-else"}', "not a gpn-hil/obstacle-map"),
        ('{"format": "gpn-hil/obstacle-map", "version": 99, "obstacles": []}', "version 99"),
        ('{"format": "gpn-hil/obstacle-map", "version": 1, "obstacles": {}}', "must be a list"),
        (
            json.dumps(
                {
                    "format": "gpn-hil/obstacle-map",
                    "version": 1,
                    "obstacles": [
                        {"name": "neg", "center": [1, 1, 0.1], "half_extents": [0.1, -0.2, 0.1]}
                    ],
                }
            ),
            "obstacle 0: obstacle 'neg': half_extents must be positive",
        ),
        (
            json.dumps(
                {
                    "format": "gpn-hil/obstacle-map",
                    "version": 1,
                    "obstacles": [
                        {"name": "short", "center": [1, 1], "half_extents": [0.1, 0.2, 0.1]}
                    ],
                }
            ),
            "need 3 numbers",
        ),
        (
            json.dumps(
                {
                    "format": "gpn-hil/obstacle-map",
                    "version": 1,
                    "obstacles": [{"center": [1, 1, 1], "half_extents": [0.1, 0.2, 0.1]}],
                }
            ),
            "obstacle 0",
        ),
    ],
)
def test_bad_files_are_refused_with_the_file_named(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ObstacleMapError, match=message) as info:
        ObstacleMap.load(path)
    assert str(path) in str(info.value)


def test_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ObstacleMapError, match="cannot read"):
        ObstacleMap.load(tmp_path / "nowhere.json")


def test_obstacle_on_the_robot_base_is_refused(model) -> None:
    keep_out = robot_keep_out(model)
    assert keep_out[0][0] < 0 < keep_out[1][0] and keep_out[0][1] < 0 < keep_out[1][1]
    on_base = ObstacleMap((BoxObstacle("crate", (0.3, 0.0, 0.2), (0.2, 0.2, 0.2)),))
    with pytest.raises(ObstacleMapError, match=r"crate.*overlaps the robot base"):
        on_base.check_clear_of(keep_out, "crate.json")
    ObstacleMap((BoxObstacle("far", (1.5, 0.0, 0.2), (0.2, 0.2, 0.2)),)).check_clear_of(keep_out)
    # a rotated wall whose corner reaches the base is caught too
    corner = ObstacleMap((BoxObstacle("w", (0.95, 0.0, 0.5), (0.02, 0.8, 0.5), yaw=1.2),))
    with pytest.raises(ObstacleMapError):
        corner.check_clear_of(keep_out)


def test_occlusion_map_covers_the_requested_share(model) -> None:
    keep_out = robot_keep_out(model)
    settings = OcclusionSettings(rate=0.05, keep_out=(tuple(keep_out[0]), tuple(keep_out[1])))
    first = random_occlusion_map(settings, np.random.default_rng(3), "seed=3")
    again = random_occlusion_map(settings, np.random.default_rng(3), "seed=3")
    other = random_occlusion_map(settings, np.random.default_rng(4), "seed=4")
    assert first == again and first != other
    (x0, x1), (y0, y1) = settings.area
    covered = sum(4 * o.half_extents[0] * o.half_extents[1] for o in first.obstacles)
    assert abs(covered / ((x1 - x0) * (y1 - y0)) - 0.05) < 0.01
    first.check_clear_of(keep_out)
    assert "seed=3" in first.description


def test_bad_occlusion_rate_is_refused() -> None:
    with pytest.raises(ValueError, match="occlusion rate"):
        OcclusionSettings(rate=1.0)


def test_wall_stands_across_the_line_to_the_target() -> None:
    target = np.array([2.0, 1.0])
    for seed in range(5):
        wall = wall_between(target, np.random.default_rng(seed))
        center = np.array(wall.center[:2])
        along = center @ target / np.linalg.norm(target)
        assert 0.3 * np.linalg.norm(target) < along < 0.8 * np.linalg.norm(target)
        facing = np.array([np.cos(wall.yaw), np.sin(wall.yaw)])
        np.testing.assert_allclose(facing, target / np.linalg.norm(target), atol=1e-12)
        assert wall.center[2] == pytest.approx(wall.half_extents[2])
    with pytest.raises(ValueError, match="too close"):
        wall_between(np.array([0.2, 0.1]), np.random.default_rng(0))
