"""Obstacle evidence: what failed throws show about obstacles the planner was not told of.

Every failure the stack observes becomes an inferred obstacle region, a `BoxObstacle` named
"inferred/…", that the planner keeps its candidates out of for the rest of the request (and,
when the request asks, across requests: `ThrowRequest.keep_evidence`):

- **ball blocked** at (x, y) with height z (the tracker's `LandingEvent`): a box standing on the
  floor under that point, up to the ball's top there, along the last stretch of the flight
  (`Evidence.from_blocked`, sizes below);
- **robot collision** of link L at time t ("robot-obstacle: robot/L touched obstacle/… at t s",
  the emulator driver's reason): the box around L's collision shapes at t and 10 ms before,
  from the trajectory that was sent (`Evidence.from_collision`). A reason that names no link
  (a real arm's) but a time stands for the gripper at that time, the arm's farthest-reaching
  and fastest part; a reason with neither gives no region (a note says so).

`CandidatePlanner.plan` (given an `Evidence`) screens every sampled candidate's drag-free flight
from its release state against the regions before anything is retimed (`Evidence.screen`, a
1 ms grid like python-fcl's flight check, the ball a sphere of its radius), then hands the known
obstacles plus the regions to the refiner and to python-fcl, which also checks the arm and the
held ball against them. Each region counts the candidates it kept out: sampled ones whose flight
passes through it (dropped, or moved out of it by a refining planner, which then screens what it
refined again) and ones python-fcl refused for touching it. A region that would touch the arm at
its start pose (every throw starts there, so it would exclude everything) is not used; a note
says so. Without regions none of this runs.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, replace

import fcl
import numpy as np

from gpn_hil.interface.requests import (
    MAX_NOTES,
    MAX_TEXT,
    AttemptOutcome,
    EvidenceReport,
    InferredRegion,
)
from gpn_hil.motion.obstacles import MAX_OBSTACLES, BoxObstacle, ObstacleMap
from gpn_hil.motion.retiming import RetimedThrow
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.geometry import GRIPPER_ROOT_LINK, CollisionShape, robot_geometry
from gpn_hil.throw.forward_model import ForwardModel

logger = logging.getLogger(__name__)

PREFIX = "inferred/"
# The most regions one `Evidence` holds (later failures are noted, not used): half an obstacle
# map, so known and inferred boxes together stay within what python-fcl is asked to check.
MAX_REGIONS = MAX_OBSTACLES // 2
# The tracker's slowest frame rate (OptiTrack runs 120, 240 or 360 Hz; the emulated rig 120).
# Its blocked point is the flight's fit at the first frame off the parabola, so the ball met
# the obstacle at most one frame before it: the region reaches back that far along the flight.
FRAME_S = 1.0 / 120.0
# The region's margin is 2 σ of the tracker's horizontal uncertainty. On the emulated rig the
# blocked points had σ = 0.2-1.3 mm and lay 0.6-1.7 cm from where the emulator's ball met the
# wall, along the flight (12 blocked balls of benchmarks/unknown_wall.py): the frame the region
# reaches back covers that. A source that reports no σ is taken to be this uncertain, about the
# largest of those distances.
DEFAULT_SIGMA_M = 0.01
# A blocked point vaguer than this says too little about where the obstacle is to exclude
# anything with (the tracker reports inf when it does not know).
MAX_SIGMA_M = 0.10
# Where a blocked point or a contact may be at all: the floor the repertoire lands on is within
# 3 m of the robot and the ball is released below 2 m; beyond these, a report is nonsense.
MAX_REACH_M = 10.0
MAX_HEIGHT_M = 3.0
# A contact is reported at most one control tick after it began (the slowest backend runs at
# 100 Hz; the emulator reports within its 1 ms physics step): the keep-out box covers the
# link from this long before the reported time, and 1 cm more on every side for the gap between
# the link's hull and the obstacle's surface at first contact.
CONTACT_LAG_S = 0.01
CONTACT_PAD_M = 0.01
# The flight is screened on this grid, as python-fcl checks it (`collision._BALL_PERIOD`).
SCREEN_PERIOD_S = 0.001

_CONTACT = re.compile(
    r"(?:robot/(?P<link>[\w.\-]+) touched obstacle/\S+"
    r"|obstacle/\S+ touched robot/(?P<link2>[\w.\-]+)) at (?P<time>[-+0-9.eE]+) s"
)
_TIME = re.compile(r"\bat (?P<time>[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?) s\b")
_HEIGHT = re.compile(r"stopped at (?P<z>[-+]?\d+(?:\.\d*)?) m height")


def _outline(shape: CollisionShape) -> np.ndarray:
    """(V, 3) points in a shape's own frame whose bounding box, rotated anywhere, holds the
    shape to within 8 % of a cylinder's radius (less than `CONTACT_PAD_M` on Baxter's)."""
    if shape.vertices is not None:
        return shape.vertices
    if shape.kind == "box":
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        return 0.5 * signs * np.asarray(shape.size)
    radius, length = shape.size  # a cylinder along its z axis
    angle = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    ring = np.c_[radius * np.cos(angle), radius * np.sin(angle)]
    return np.vstack([np.c_[ring, np.full(16, z)] for z in (-length / 2, length / 2)])


@dataclass(frozen=True)
class Region:
    """One inferred region: its box, and what it was inferred from as the wire reports it
    (`record.name` is the box's; its `excluded` count stays 0 here: `Evidence.excluded` counts)."""

    box: BoxObstacle
    record: InferredRegion


class Evidence:
    """The inferred obstacle regions of a request (or of a planner session).

    Args:
        model: the Baxter model (the forward model's release state, the links' geometry).
        limit: the most regions kept.
    """

    def __init__(self, model: BaxterModel, limit: int = MAX_REGIONS) -> None:
        self.model = model
        self.limit = limit
        self.forward = ForwardModel(model)
        self.regions: list[Region] = []
        self.excluded: dict[str, int] = {}
        self.notes: list[str] = []
        self._made = 0
        self._start: list[fcl.CollisionObject] | None = None
        self._boxes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.regions)

    @property
    def obstacles(self) -> tuple[BoxObstacle, ...]:
        """The regions' boxes, oldest first."""
        return tuple(region.box for region in self.regions)

    def clear(self) -> None:
        """Forget every region, count and note."""
        self.regions, self.excluded, self.notes = [], {}, []
        self._boxes = None

    # -- learning from a failure ----------------------------------------------------------------

    def learn(
        self,
        attempt: int,
        throw_id: int,
        outcome: AttemptOutcome,
        throw: RetimedThrow,
        observed: np.ndarray | None,
        reason: str,
        height: float | None = None,
        uncertainty_m: float | None = None,
        request_id: str = "",
    ) -> Region | None:
        """The region an attempt's failure shows, added; None (and a note) when it shows none.

        Only "ball blocked" and "robot collision" show obstacles; other outcomes add nothing.

        Args:
            attempt, throw_id: the attempt. outcome: how it ended. throw: what was sent.
            observed: (2,) where the ball stopped (blocked), else ignored.
            reason: the attempt's reason ("stopped at 0.93 m height", "robot-obstacle: …").
            height, uncertainty_m: the tracker's height of the stop and 1-σ horizontal
                uncertainty, when known (else from `reason` and `DEFAULT_SIGMA_M`).
            request_id: the request, for the region's provenance.
        """
        if outcome == AttemptOutcome.BALL_BLOCKED:
            made = self.from_blocked(throw, observed, reason, height, uncertainty_m)
        elif outcome == AttemptOutcome.ROBOT_COLLISION:
            made = self.from_collision(throw, reason)
        else:
            return None
        source = f"attempt {attempt} ({outcome})"
        if isinstance(made, str):
            self._note(f"{source}: {made}")
            return None
        if len(self.regions) >= self.limit:
            self._note(
                f"{source}: already {self.limit} regions, the most kept (clear kept ones on "
                "planner/evidence/clear)"
            )
            return None
        box, point = made
        if self._touches_start_pose(box):
            self._note(f"{source}: its region would touch the arm at the start pose")
            return None
        self._made += 1
        kind = "blocked" if outcome == AttemptOutcome.BALL_BLOCKED else "collision"
        name = f"{PREFIX}{kind}-{self._made}"
        box = BoxObstacle(name, box.center, box.half_extents, box.yaw)
        record = InferredRegion(
            name,
            outcome,
            request_id,
            attempt,
            throw_id,
            (float(point[0]), float(point[1]), float(point[2])),
            reason[:MAX_TEXT],
        )
        region = Region(box, record)
        self.regions.append(region)
        self.excluded[name] = 0
        self._boxes = None
        logger.info("%s: inferred %s %s", source, name, box)
        return region

    def _note(self, text: str) -> None:
        logger.info("no region: %s", text)
        self.notes = [*self.notes[-(MAX_NOTES - 1) :], text[:MAX_TEXT]]

    def from_blocked(
        self,
        throw: RetimedThrow,
        observed: np.ndarray | None,
        reason: str = "",
        height: float | None = None,
        uncertainty_m: float | None = None,
    ) -> tuple[BoxObstacle, np.ndarray] | str:
        """The box a blocked ball shows and the (3,) point it stopped at, or why there is none.

        The tracker reports where the flight's fit was at the first frame the ball left it,
        (x, y), and the height z it stopped at. The ball touched the obstacle between that frame
        and the one before, on the stretch of flight the planner predicted for the throw it
        sent. The box (yawed along the flight's horizontal heading h, speed |v_h|):

        - along h: from one frame of flight (|v_h| · `FRAME_S`) before the point to the point,
          widened by m = r + 2σ on both ends (r: ball radius, σ: the tracker's uncertainty):
          the obstacle's surface is up to one ball radius from the ball's centre in any
          direction, and the point is known to 2 σ;
        - across h: m on either side of the point;
        - in height: from the floor (every obstacle of the lab's maps stands on it: something
          that stopped a ball in the air reaches down to the floor below) up to z plus the
          height the flight covers in that frame and m.

        A later candidate is refused where its ball (a sphere of radius r) touches the box.

        Args:
            throw: the throw that was sent. observed: (2,) x, y of the stop, m.
            reason: the attempt's reason, for the height when `height` is None.
            height: z of the stop, m. uncertainty_m: 1-σ horizontal uncertainty, m.
        """
        if observed is None:
            return "the tracker gave no point"
        point = np.asarray(observed, float).reshape(-1)[:2]
        if point.shape != (2,) or not np.isfinite(point).all():
            return f"the point {observed!r} is not two finite numbers"
        if np.linalg.norm(point) > MAX_REACH_M:
            return f"the point ({point[0]:.1f}, {point[1]:.1f}) is farther than {MAX_REACH_M} m"
        sigma = DEFAULT_SIGMA_M if uncertainty_m is None else float(uncertainty_m)
        if not (math.isfinite(sigma) and 0.0 <= sigma <= MAX_SIGMA_M):
            return f"the point's uncertainty {sigma!r} m is not within 0…{MAX_SIGMA_M} m"
        position, velocity = self.forward.release_state(np.asarray(throw.policy)[None])
        p0, v0 = position[0], velocity[0]
        horizontal = float(np.hypot(v0[0], v0[1]))
        gravity = self.model.config.gravity
        if horizontal > 1e-6:
            heading = v0[:2] / horizontal
            # The predicted flight passes over the point after τ s (horizontal motion is
            # uniform); its vertical speed there sets how much height one frame spans.
            tau = max(float((point - p0[:2]) @ heading) / horizontal, 0.0)
        else:  # thrown straight up: the heading is release → point
            offset = point - p0[:2]
            heading = offset / max(float(np.linalg.norm(offset)), 1e-9)
            tau = 0.0
        z_speed = abs(float(v0[2]) - gravity * tau)
        if height is None:
            match = _HEIGHT.search(reason)
            if match:
                height = float(match["z"])
            else:  # the predicted flight's height above the point
                height = float(p0[2] + v0[2] * tau - 0.5 * gravity * tau**2)
        if not (math.isfinite(height) and 0.0 <= height <= MAX_HEIGHT_M):
            return f"the height {height!r} m is not within 0…{MAX_HEIGHT_M} m"
        margin = self.model.ball_radius + 2.0 * sigma
        back = horizontal * FRAME_S
        top = height + z_speed * FRAME_S + margin
        along = point - 0.5 * back * heading
        box = BoxObstacle(
            "blocked",
            (float(along[0]), float(along[1]), 0.5 * top),
            (0.5 * back + margin, margin, 0.5 * top),
            yaw=float(np.arctan2(heading[1], heading[0])),
        )
        return box, np.array([point[0], point[1], height])

    def from_collision(
        self, throw: RetimedThrow, reason: str
    ) -> tuple[BoxObstacle, np.ndarray] | str:
        """The keep-out box a robot collision shows and the touching link's (3,) origin then,
        or why there is none.

        The box holds the world bounding box of the link's collision shapes at the contact
        time t and `CONTACT_LAG_S` before (the arm follows the sent trajectory, sampled
        exactly), padded by `CONTACT_PAD_M`: the obstacle touched the link's surface there.

        Args:
            throw: the throw that was sent. reason: the driver's reason, "robot-obstacle:
                robot/<link> touched obstacle/<name> at <t> s"; one without a known moving
                link but with "at <t> s" stands for the gripper's links.
        """
        geometry = robot_geometry(self.model)
        kinematics = geometry.kinematics
        match = _CONTACT.search(reason)
        links: set[str]
        origin_link = GRIPPER_ROOT_LINK
        if match:
            link = match["link"] or match["link2"]
            moving = {s.link for s in geometry.shapes if kinematics.driver.get(s.link, -1) >= 0}
            if link not in moving:
                return f"link {link!r} is not a moving link of the arm"
            links, time_text, origin_link = {link}, match["time"], link
        else:
            if "robot-self" in reason or "robot-floor" in reason:
                return "the robot touched itself or the floor, not an obstacle"
            found = _TIME.search(reason)
            if found is None:
                return "the reason names no contact time"
            links = kinematics.descendants(GRIPPER_ROOT_LINK)
            time_text = found["time"]
        try:
            when = float(time_text)
        except ValueError:
            return f"the contact time {time_text!r} is not a number"
        if not (math.isfinite(when) and 0.0 <= when <= throw.duration):
            return f"the contact time {when!r} s is outside the throw (0…{throw.duration:.3f} s)"
        times = np.array([max(when - CONTACT_LAG_S, 0.0), when])
        frames = kinematics.joint_frames(throw.sample(times)[0])
        corners = []
        for shape in geometry.shapes:
            if shape.link not in links:
                continue
            poses = kinematics.link_pose(shape.link, frames) @ shape.origin  # (2, 4, 4)
            if shape.kind == "sphere":
                center = poses[:, :3, 3]
                corners.append(
                    (center[:, None] + shape.size[0] * np.r_[np.eye(3), -np.eye(3)]).reshape(-1, 3)
                )
                continue
            local = _outline(shape)
            corners.append(
                np.einsum("kij,vj->kvi", poses[:, :3, :3], local).reshape(-1, 3)
                + np.repeat(poses[:, :3, 3], len(local), axis=0)
            )
        if not corners:
            return "the link has no collision shapes"
        world = np.concatenate(corners)
        low, high = world.min(axis=0) - CONTACT_PAD_M, world.max(axis=0) + CONTACT_PAD_M
        low[2] = max(low[2], 0.0)
        if high[2] <= low[2]:
            return "the link was below the floor"
        origin = kinematics.link_pose(origin_link, frames)[-1][:3, 3]
        box = BoxObstacle("collision", tuple((low + high) / 2), tuple((high - low) / 2))
        return box, origin

    def _touches_start_pose(self, box: BoxObstacle) -> bool:
        """Whether `box` touches the arm or the held ball at the start pose."""
        if self._start is None:
            geometry = robot_geometry(self.model)
            kinematics = geometry.kinematics
            frames = kinematics.joint_frames(self.model.start_pose[None])
            self._start = []
            for shape in geometry.shapes:
                if kinematics.driver[shape.link] < 0:
                    continue
                pose = kinematics.link_pose(shape.link, frames)[0] @ shape.origin
                transform = fcl.Transform(pose[:3, :3], pose[:3, 3])
                self._start.append(fcl.CollisionObject(shape.fcl_geometry(), transform))
            ball, _ = self.forward.kinematics.point_state(
                self.model.start_pose[None],
                np.zeros((1, 7)),
                np.asarray(self.model.config.ball.offset_in_gripper, float),
            )
            held = fcl.Transform(np.eye(3), ball[0])
            self._start.append(fcl.CollisionObject(fcl.Sphere(self.model.ball_radius), held))
        other = fcl.CollisionObject(
            fcl.Box(*(2 * np.asarray(box.half_extents))),
            fcl.Transform(box.rotation(), np.asarray(box.center)),
        )
        request = fcl.CollisionRequest()
        return any(
            fcl.collide(shape, other, request, fcl.CollisionResult()) for shape in self._start
        )

    # -- using it ---------------------------------------------------------------------------------

    def screen(
        self, position: np.ndarray, velocity: np.ndarray, charge: np.ndarray | None = None
    ) -> np.ndarray:
        """Which candidates' flights stay clear of every region; each region is charged with
        the candidates whose ball reaches it first.

        The flight is drag-free from the release state until the ball's centre is one radius
        above the floor, on a `SCREEN_PERIOD_S` grid; the ball is a sphere of its radius. The
        arm and the held ball are python-fcl's to check (the regions go to it as obstacles).

        Args:
            position, velocity: (N, 3) ball release states, m and m/s.
            charge: (N,) bool, which candidates may be counted (default: all); the others
                were counted already (a refining planner screens them before and after).

        Returns:
            (N,) bool, True where clear. All True without regions.
        """
        position = np.asarray(position, float).reshape(-1, 3)
        velocity = np.asarray(velocity, float).reshape(-1, 3)
        clear = np.ones(len(position), dtype=bool)
        if not self.regions or not len(position):
            return clear
        if self._boxes is None:
            boxes = self.obstacles
            self._boxes = (
                np.array([b.center for b in boxes]),
                np.array([b.rotation() for b in boxes]),
                np.array([b.half_extents for b in boxes]),
            )
        centers, rotations, halves = self._boxes
        radius, gravity = self.model.ball_radius, self.model.config.gravity
        # Time to fall to z = r: the larger root of z0 + vz t − g t²/2 = r.
        vz, drop = velocity[:, 2], position[:, 2] - radius
        landing = (vz + np.sqrt(np.maximum(vz**2 + 2.0 * gravity * drop, 0.0))) / gravity
        # A state that is not finite has no flight to screen: the retimer refuses it.
        rows = np.flatnonzero(
            np.isfinite(landing) & np.isfinite(position).all(axis=1) & np.isfinite(velocity).all(1)
        )
        if not len(rows):
            return clear
        steps = np.arange(0.0, float(landing[rows].max()) + SCREEN_PERIOD_S, SCREEN_PERIOD_S)
        path = position[rows, None] + velocity[rows, None] * steps[None, :, None]  # (n, T, 3)
        path[..., 2] -= 0.5 * gravity * steps**2
        flying = steps[None] <= landing[rows, None]  # (n, T)
        first = np.full(len(rows), len(steps))  # when each flight first touches a region
        first_region = np.full(len(rows), -1)
        for k in range(len(centers)):
            # The flight in the box's frame, R^T (p(t) − c): a sphere touches the box when its
            # centre is within r of it.
            gap = np.maximum(np.abs((path - centers[k]) @ rotations[k]) - halves[k], 0.0)
            touch = (np.einsum("ntj,ntj->nt", gap, gap) <= radius**2) & flying
            when = np.where(touch.any(axis=1), touch.argmax(axis=1), len(steps))
            earlier = when < first
            first[earlier], first_region[earlier] = when[earlier], k
        screened = first_region >= 0
        clear[rows[screened]] = False
        if charge is not None:
            screened &= np.asarray(charge, bool)[rows]
        for k in first_region[screened].tolist():
            self.excluded[self.regions[k].box.name] += 1
        return clear

    def charge(self, obstacle: str) -> bool:
        """Count a candidate python-fcl refused for touching `obstacle` ('obstacle/<name>');
        True if that is one of the regions."""
        name = obstacle.removeprefix("obstacle/")
        if name in self.excluded:
            self.excluded[name] += 1
            return True
        return False

    def report(self, request_id: str, attempt: int, kept: bool = False) -> EvidenceReport:
        """The wire form (planner/evidence) of the regions as they stand after `attempt`."""
        return EvidenceReport(
            request_id,
            attempt,
            ObstacleMap(self.obstacles, "regions inferred from failed attempts"),
            tuple(
                replace(r.record, excluded=self.excluded.get(r.box.name, 0)) for r in self.regions
            ),
            kept,
            tuple(self.notes),
        )
