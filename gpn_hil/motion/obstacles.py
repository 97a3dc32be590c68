"""Box obstacles and obstacle maps, shared by the emulator, the collision checker and experiments.

An obstacle is a box standing in the world, rotated about z by `yaw`. Two seeded generators
build the paper's environments: random occlusion maps (IV.C: inaccessible floor areas making up a
given share of the floor) and a wall between the robot and a target (IV.D).

On-disk form (JSON, `ObstacleMap.save` / `ObstacleMap.load`)::

    {
      "format": "gpn-hil/obstacle-map",
      "version": 1,
      "description": "occlusion rate=0.05 cell=0.25 height=0.25 seed=3",
      "obstacles": [
        {"name": "cell_3_7", "center": [x, y, z], "half_extents": [hx, hy, hz], "yaw": 0.0}
      ]
    }

Units are metres and radians in the world frame (robot at the origin facing +x, floor z = 0).
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from gpn_hil.files import write_json

MAP_FORMAT = "gpn-hil/obstacle-map"
MAP_VERSION = 1
# The most boxes a map may hold: a map of 5,000 boxes made the next throws fail until it was
# cleared (issue #17), and every candidate is fcl-checked against each box. Scenes need a few.
MAX_OBSTACLES = 64
# Footprint that no obstacle may overlap: the pedestal's and torso's collision hulls (x, y) with
# a 5 cm margin, from `gpn_hil.robot.geometry`; see `robot_keep_out`.
_KEEP_OUT_MARGIN = 0.05


class ObstacleMapError(ValueError):
    """An obstacle map that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class BoxObstacle:
    """A box standing in the world.

    Attributes:
        name: identifies the box in contact reports.
        center: (3,) box centre, m.
        half_extents: (3,) half sizes along the box's own x, y, z, m, all positive.
        yaw: rotation of the box about the world z axis, rad.
    """

    name: str
    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        center = np.asarray(self.center, float)
        half = np.asarray(self.half_extents, float)
        if center.shape != (3,) or half.shape != (3,):
            raise ValueError(f"obstacle {self.name!r}: center and half_extents need 3 numbers each")
        if not (np.isfinite(center).all() and np.isfinite(half).all() and np.isfinite(self.yaw)):
            raise ValueError(f"obstacle {self.name!r}: center, half_extents and yaw must be finite")
        if (half <= 0).any():
            raise ValueError(f"obstacle {self.name!r}: half_extents must be positive, got {half}")
        object.__setattr__(self, "center", tuple(float(v) for v in center))
        object.__setattr__(self, "half_extents", tuple(float(v) for v in half))
        object.__setattr__(self, "yaw", float(self.yaw))

    def rotation(self) -> np.ndarray:
        """(3, 3) rotation of the box frame in the world."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounding box (low (3,), high (3,))."""
        reach = np.abs(self.rotation()) @ np.asarray(self.half_extents)
        center = np.asarray(self.center)
        return center - reach, center + reach

    def footprint(self) -> np.ndarray:
        """(4, 2) floor corners of the box, counter-clockwise."""
        hx, hy, _ = self.half_extents
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return corners @ self.rotation()[:2, :2].T + np.asarray(self.center[:2])


@dataclass(frozen=True)
class ObstacleMap:
    """A set of box obstacles and how they were made.

    Attributes:
        obstacles: the boxes, names unique.
        description: generator, parameters and seed (free text, kept in the JSON).
    """

    obstacles: tuple[BoxObstacle, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise ObstacleMapError("obstacle names must be unique")

    def to_dict(self) -> dict:
        """The JSON-ready dictionary of this map."""
        return {
            "format": MAP_FORMAT,
            "version": MAP_VERSION,
            "description": self.description,
            "obstacles": [asdict(o) for o in self.obstacles],
        }

    @classmethod
    def from_dict(cls, data: object, source: str = "<dict>") -> ObstacleMap:
        """Parse the dictionary form; raises `ObstacleMapError` naming `source` and the problem."""
        if not isinstance(data, dict) or data.get("format") != MAP_FORMAT:
            raise ObstacleMapError(f"{source}: not a {MAP_FORMAT} document")
        if data.get("version") != MAP_VERSION:
            raise ObstacleMapError(
                f"{source}: version {data.get('version')!r} is not supported (expected "
                f"{MAP_VERSION})"
            )
        entries = data.get("obstacles")
        if not isinstance(entries, list):
            raise ObstacleMapError(f"{source}: 'obstacles' must be a list")
        if len(entries) > MAX_OBSTACLES:
            raise ObstacleMapError(
                f"{source}: {len(entries)} obstacles; a map holds at most {MAX_OBSTACLES}"
            )
        boxes = []
        for i, entry in enumerate(entries):
            try:
                boxes.append(
                    BoxObstacle(
                        name=str(entry["name"]),
                        center=tuple(entry["center"]),
                        half_extents=tuple(entry["half_extents"]),
                        yaw=float(entry.get("yaw", 0.0)),
                    )
                )
            except (KeyError, TypeError, ValueError, OverflowError) as exc:
                raise ObstacleMapError(f"{source}: obstacle {i}: {exc}") from exc
        return cls(tuple(boxes), str(data.get("description", "")))

    @classmethod
    def decode(cls, payload: bytes, source: str) -> ObstacleMap:
        """Parse a map received as JSON bytes; raises `ObstacleMapError` for anything else
        (not JSON, nested deeper than the parser goes, numbers too large for a float, ...)."""
        try:
            data = json.loads(payload)
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise ObstacleMapError(f"{source}: not JSON ({exc})") from exc
        return cls.from_dict(data, source)

    @classmethod
    def load(cls, path: str | Path) -> ObstacleMap:
        """Read a map file; raises `ObstacleMapError` for unreadable or malformed files."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise ObstacleMapError(f"{path}: cannot read: {exc.strerror}") from exc
        except json.JSONDecodeError as exc:
            raise ObstacleMapError(f"{path}: malformed JSON: {exc}") from exc
        return cls.from_dict(data, str(path))

    def save(self, path: str | Path) -> Path:
        """Write the map atomically (a temporary file renamed into place)."""
        return write_json(path, self.to_dict())

    def check_clear_of(self, keep_out: tuple[np.ndarray, np.ndarray], source: str = "map") -> None:
        """Refuse obstacles whose floor footprint overlaps the `keep_out` (low, high) x-y box."""
        low, high = np.asarray(keep_out[0])[:2], np.asarray(keep_out[1])[:2]
        for box in self.obstacles:
            if _rectangle_overlaps_box(box.footprint(), low, high):
                raise ObstacleMapError(
                    f"{source}: obstacle {box.name!r} overlaps the robot base "
                    f"(keep-out x {low[0]:.2f}..{high[0]:.2f}, y {low[1]:.2f}..{high[1]:.2f} m)"
                )


def _rectangle_overlaps_box(corners: np.ndarray, low: np.ndarray, high: np.ndarray) -> bool:
    # Separating-axis test between a rotated rectangle and an axis-aligned one.
    box = np.array([[low[0], low[1]], [high[0], low[1]], [high[0], high[1]], [low[0], high[1]]])
    edges = np.diff(np.vstack([corners, corners[:1]]), axis=0)
    axes = [np.array([1.0, 0.0]), np.array([0.0, 1.0])] + [np.array([-e[1], e[0]]) for e in edges]
    for axis in axes:
        a, b = corners @ axis, box @ axis
        if a.max() <= b.min() or b.max() <= a.min():
            return False
    return True


def check_world_map(obstacles: ObstacleMap, source: str) -> ObstacleMap:
    """`obstacles` if they may be placed in the (emulated) world: clear of the shipped Baxter's
    base (`robot_keep_out`); the driver, the tracker and `gpn-hil up --world` all check this.

    Raises:
        ObstacleMapError: a box overlaps the base, named with the keep-out's extent.
    """
    obstacles.check_clear_of(_baxter_keep_out(), source)
    return obstacles


@functools.cache
def _baxter_keep_out() -> tuple[np.ndarray, np.ndarray]:
    from gpn_hil.robot.baxter import BaxterModel

    return robot_keep_out(BaxterModel())


def robot_keep_out(model: object) -> tuple[np.ndarray, np.ndarray]:
    """World (low, high) box around Baxter's pedestal and torso that obstacles must stay out of."""
    from gpn_hil.robot.geometry import robot_geometry

    geometry = robot_geometry(model)
    lows, highs = [], []
    for shape in geometry.shapes:
        if shape.link not in ("pedestal", "torso"):
            continue
        pose = geometry.kinematics.link_pose(shape.link) @ shape.origin
        world = shape.vertices @ pose[:3, :3].T + pose[:3, 3]
        lows.append(world.min(axis=0))
        highs.append(world.max(axis=0))
    margin = np.array([_KEEP_OUT_MARGIN, _KEEP_OUT_MARGIN, 0.0])
    return np.min(lows, axis=0) - margin, np.max(highs, axis=0) + margin


@dataclass(frozen=True)
class OcclusionSettings:
    """Parameters of a random occlusion map (paper IV.C).

    Attributes:
        rate: share of the floor `area` made inaccessible, in [0, 1).
        area: ((x_min, x_max), (y_min, y_max)) floor region considered, m.
        cell: side of one square inaccessible area, m.
        height: how tall the inaccessible areas stand, m (a ball or arm that touches one fails).
    """

    rate: float
    area: tuple[tuple[float, float], tuple[float, float]] = ((-1.0, 3.0), (-2.5, 2.5))
    cell: float = 0.25
    height: float = 0.25
    keep_out: tuple[tuple[float, ...], tuple[float, ...]] | None = field(default=None)

    def __post_init__(self) -> None:
        if not 0.0 <= self.rate < 1.0:
            raise ValueError(f"occlusion rate must be in [0, 1), got {self.rate}")
        if self.cell <= 0 or self.height <= 0:
            raise ValueError("cell and height must be positive")


def occlusion_cells(settings: OcclusionSettings) -> tuple[BoxObstacle, ...]:
    """Every cell an occlusion map may block: a grid over `settings.area`, without the cells
    that overlap the robot keep-out (`settings.keep_out`), in (i, j) order."""
    (x0, x1), (y0, y1) = settings.area
    nx, ny = round((x1 - x0) / settings.cell), round((y1 - y0) / settings.cell)
    half = settings.cell / 2
    cells = []
    for i in range(nx):
        for j in range(ny):
            cx, cy = x0 + (i + 0.5) * settings.cell, y0 + (j + 0.5) * settings.cell
            if settings.keep_out is not None:
                low, high = settings.keep_out
                if not (
                    cx + half <= low[0]
                    or cx - half >= high[0]
                    or cy + half <= low[1]
                    or cy - half >= high[1]
                ):
                    continue
            cells.append(
                BoxObstacle(
                    name=f"cell_{i}_{j}",
                    center=(cx, cy, settings.height / 2),
                    half_extents=(half, half, settings.height / 2),
                )
            )
    return tuple(cells)


def draw_occluded(
    settings: OcclusionSettings, free_cells: int, rng: np.random.Generator
) -> np.ndarray:
    """Indices (sorted) into `occlusion_cells(settings)` of one random map's blocked cells.

    The count is `settings.rate` of the whole area's cells (to one cell), at most `free_cells`.
    """
    (x0, x1), (y0, y1) = settings.area
    total = round((x1 - x0) / settings.cell) * round((y1 - y0) / settings.cell)
    wanted = round(settings.rate * total)
    return np.sort(rng.choice(free_cells, size=min(wanted, free_cells), replace=False))


def random_occlusion_map(
    settings: OcclusionSettings, rng: np.random.Generator, seed_note: str = ""
) -> ObstacleMap:
    """Random inaccessible floor cells covering `settings.rate` of the area (to one cell).

    Cells are drawn without replacement from `occlusion_cells`, so the robot always stands free.
    """
    cells = occlusion_cells(settings)
    boxes = tuple(cells[k] for k in draw_occluded(settings, len(cells), rng))
    note = (
        f"occlusion rate={settings.rate:g} cell={settings.cell:g} height={settings.height:g} "
        f"area={settings.area}"
    )
    return ObstacleMap(boxes, f"{note} {seed_note}".strip())


def wall_between(
    target: np.ndarray,
    rng: np.random.Generator,
    fraction: tuple[float, float] = (0.4, 0.7),
    width: tuple[float, float] = (0.6, 1.2),
    height: tuple[float, float] = (0.8, 1.5),
    thickness: float = 0.05,
    lateral: float = 0.2,
) -> BoxObstacle:
    """A wall across the line from the robot (0, 0) to `target` (2,), at a random place (IV.D).

    Args:
        target: (2,) floor target, m.
        rng: seeded generator.
        fraction: range of the wall's distance along the line, as a share of the target distance.
        width, height: ranges of the wall's size, m.
        thickness: m.
        lateral: the wall centre is shifted sideways by up to this much, m.
    """
    target = np.asarray(target, float)
    distance = float(np.linalg.norm(target))
    if distance < 0.5:
        raise ValueError("the target is too close to the robot to put a wall between them")
    direction = target / distance
    normal = np.array([-direction[1], direction[0]])
    along = rng.uniform(*fraction) * distance
    center = along * direction + rng.uniform(-lateral, lateral) * normal
    h = rng.uniform(*height)
    return BoxObstacle(
        name="wall",
        center=(float(center[0]), float(center[1]), h / 2),
        half_extents=(thickness / 2, rng.uniform(*width) / 2, h / 2),
        yaw=float(np.arctan2(direction[1], direction[0])),
    )
