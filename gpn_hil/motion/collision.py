"""Collision checking of whole throws with python-fcl: the arm's sweep and the ball's flight.

One check covers, along the whole trajectory (approach, release, follow-through, flight):
robot self-collision, robot vs obstacles, robot vs floor, the held ball vs robot/obstacles/floor,
and the ball in flight vs robot and obstacles until it touches the floor. It reports which pair
collides and when, using the same geometry and allowed pairs as the emulator
(`gpn_hil.robot.geometry`).

How: the arm is sampled every `check_period` s (ruckig's profiles evaluated exactly there). A
numpy broadphase bounds each moving shape by a sphere swept over a window of samples and tests it
against the world boxes of static shapes and the swept spheres of other moving shapes; a whole-arm
box per window culls far static shapes first. Surviving (sample, pair) candidates go to fcl with
conservative advancement: a distance d at one sample skips the samples before the pair could have
moved d (world motion for a static partner, motion relative to each other for two arm links).
The flying ball, fast and small, is checked against static shapes on its own 1 ms grid.
`check_many` runs the numpy stages once for a planner's whole batch of candidates.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import fcl
import numpy as np

from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.retiming import RetimedThrow
from gpn_hil.motion.trajectory import JointTrajectory
from gpn_hil.robot.baxter import TOOL_LINK, BaxterModel
from gpn_hil.robot.geometry import RobotGeometry, robot_geometry
from gpn_hil.throw.ballistics import flight_to_floor
from gpn_hil.throw.policy import VELOCITIES

BALL = "ball"
# Motion between samples is bounded from the samples themselves; this factor covers the part of
# the motion between two samples that a straight line between them does not.
_ADVANCE_SAFETY = 1.0
# Sample spacing of the ball's flight against static shapes, s.
_BALL_PERIOD = 0.001


@dataclass(frozen=True)
class CollisionEvent:
    """The first moment two things touch.

    Attributes:
        kind: 'robot-self', 'robot-obstacle', 'robot-floor', 'ball-robot', 'ball-obstacle' or
            'ball-floor' (the held ball touching the floor before release).
        first, second: 'ball', 'floor', 'robot/<link>' or 'obstacle/<name>' (same names as the
            emulator's contact report).
        time: s from the start of motion (a sample time of the check).
    """

    kind: str
    first: str
    second: str
    time: float


@dataclass(frozen=True)
class CollisionReport:
    """Result of checking one throw.

    Attributes:
        events: collisions found, in time order (only the first if the check stopped there).
        landing_time: when the ball touches the floor, s from the start of motion.
        samples: how many trajectory samples were checked.
    """

    events: tuple[CollisionEvent, ...]
    landing_time: float
    samples: int

    @property
    def collision_free(self) -> bool:
        """True when nothing but the landing touches anything."""
        return not self.events

    @property
    def first(self) -> CollisionEvent | None:
        """The earliest collision, or None."""
        return self.events[0] if self.events else None


@dataclass
class _Shapes:
    names: list[str]
    objects: list[fcl.CollisionObject]


class _ShapePoses:
    """World poses of moving shapes, (M, 4, 4) each, computed on first use.

    Only the few shapes that reach the narrowphase need them.
    """

    def __init__(self, driven: np.ndarray, origins: np.ndarray, ball: np.ndarray) -> None:
        self._driven, self._origins, self._ball = driven, origins, ball
        self._cache: dict[int, np.ndarray] = {}

    def __getitem__(self, shape: int) -> np.ndarray:
        if shape not in self._cache:
            if shape == len(self._origins) - 1:  # the ball: a translation only
                pose = np.broadcast_to(np.eye(4), (len(self._ball), 4, 4)).copy()
                pose[:, :3, 3] = self._ball
            else:
                pose = _stacked_matmul(self._driven[:, shape], self._origins[shape])
            self._cache[shape] = pose
        return self._cache[shape]


def _stacked_matmul(stack: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """stack (M, n, n) @ matrix (n, n) as one BLAS call (much faster than a batched matmul)."""
    m, n, _ = stack.shape
    return (stack.reshape(m * n, n) @ matrix).reshape(m, n, n)


class CollisionChecker:
    """Checks throws against self-collision, known obstacles and the floor.

    Args:
        model: the Baxter model.
        obstacles: known boxes in the world.
        check_period: spacing of the arm's checked samples, s (the ball's flight is checked
            every 1 ms). At 12.5 ms the verdict agrees with the emulator's 1 kHz contact report
            on 99.4 % of 1,000 random plans, as at 10 ms (`benchmarks/collision_agreement.py`).
        window: samples per broadphase window.
    """

    def __init__(
        self,
        model: BaxterModel,
        obstacles: tuple[BoxObstacle, ...] | list[BoxObstacle] = (),
        check_period: float = 0.0125,
        window: int = 6,
    ) -> None:
        self.model = model
        self.check_period = check_period
        self.window = window
        self.geometry: RobotGeometry = robot_geometry(model)
        kin = self.geometry.kinematics
        self._kin = kin
        self._tool_driver = kin.driver[TOOL_LINK]
        self._axes = kin.joint_axes
        ball_offset = np.asarray(model.config.ball.offset_in_gripper, float)
        self._ball_local = (kin.offset[TOOL_LINK] @ np.r_[ball_offset, 1.0])[:3]
        self._ball_radius = model.ball_radius
        self._request = fcl.CollisionRequest()

        moving = [s for s in self.geometry.shapes if kin.driver[s.link] >= 0]
        static = [s for s in self.geometry.shapes if kin.driver[s.link] < 0]
        # Moving shapes: robot shapes on the arm, then the ball (index -1).
        self._m_driver = np.array([kin.driver[s.link] for s in moving] + [self._tool_driver])
        self._m_center = np.array(
            [(kin.offset[s.link] @ np.r_[s.center, 1.0])[:3] for s in moving] + [self._ball_local]
        )
        self._m_radius = np.array([s.radius for s in moving] + [self._ball_radius])
        self._m_links = [s.link for s in moving] + [BALL]
        self._moving = _Shapes(
            names=[f"robot/{s.link}" for s in moving] + [BALL],
            objects=[fcl.CollisionObject(s.fcl_geometry(), fcl.Transform()) for s in moving]
            + [fcl.CollisionObject(fcl.Sphere(self._ball_radius), fcl.Transform())],
        )
        # Shape pose in its driving joint's frame; the ball's is set per sample.
        self._m_origin = np.array([kin.offset[s.link] @ s.origin for s in moving] + [np.eye(4)])
        # Bounding-sphere centre in each shape's own frame.
        self._m_center_in_shape = np.array(
            [(np.linalg.inv(s.origin) @ np.r_[s.center, 1.0])[:3] for s in moving] + [np.zeros(3)]
        )
        self._floor = fcl.CollisionObject(fcl.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0))
        self._static_robot = static
        self.set_obstacles(obstacles)

    def set_obstacles(self, obstacles: tuple[BoxObstacle, ...] | list[BoxObstacle]) -> None:
        """Replace the known obstacles."""
        kin = self._kin
        lows: list[np.ndarray] = []
        highs: list[np.ndarray] = []
        names: list[str] = []
        objects: list[fcl.CollisionObject] = []
        links: list[str | None] = []  # None for an obstacle
        for shape in self._static_robot:
            pose = kin.link_pose(shape.link) @ shape.origin
            obj = fcl.CollisionObject(
                shape.fcl_geometry(), fcl.Transform(pose[:3, :3], pose[:3, 3])
            )
            center = (kin.link_pose(shape.link) @ np.r_[shape.center, 1.0])[:3]
            if shape.kind == "convex":
                world = shape.vertices @ pose[:3, :3].T + pose[:3, 3]
                low, high = world.min(axis=0), world.max(axis=0)
            else:
                low, high = center - shape.radius, center + shape.radius
            lows.append(low)
            highs.append(high)
            names.append(f"robot/{shape.link}")
            objects.append(obj)
            links.append(shape.link)
        for box in obstacles:
            low, high = box.aabb()
            obj = fcl.CollisionObject(
                fcl.Box(*(2 * np.asarray(box.half_extents))),
                fcl.Transform(box.rotation(), np.asarray(box.center)),
            )
            lows.append(low)
            highs.append(high)
            names.append(f"obstacle/{box.name}")
            objects.append(obj)
            links.append(None)
        self.obstacles = tuple(obstacles)
        self._s_low = np.array(lows).reshape(-1, 3)
        self._s_high = np.array(highs).reshape(-1, 3)
        self._static = _Shapes(names, objects)
        self._s_links = links
        # Which static shapes are axis-aligned boxes (their AABB test is exact).
        self._s_exact = [False] * len(self._static_robot) + [b.yaw == 0.0 for b in obstacles]
        # Which moving × static pairs can collide at all.
        gripper = self.geometry.gripper_links
        allowed = np.zeros((len(self._m_links), len(links)), dtype=bool)
        for i, a in enumerate(self._m_links):
            for j, b in enumerate(links):
                if b is None:
                    continue
                if a == BALL:
                    allowed[i, j] = b in gripper
                else:
                    allowed[i, j] = self.geometry.is_allowed(a, b)
        self._ms_check = ~allowed
        pairs = []
        for i, a in enumerate(self._m_links):
            for j in range(i + 1, len(self._m_links)):
                b = self._m_links[j]
                if b == BALL:
                    if a not in gripper:
                        pairs.append((i, j))
                elif not self.geometry.is_allowed(a, b):
                    pairs.append((i, j))
        self._mm_pairs = np.array(pairs, dtype=int).reshape(-1, 2)

    # -- helpers --------------------------------------------------------------------------------

    def _kind(self, a: str, b: str) -> str:
        roles = sorted(
            (n.split("/")[0] for n in (a, b)), key=["ball", "robot", "floor", "obstacle"].index
        )
        return "robot-self" if roles == ["robot", "robot"] else "-".join(roles)

    # -- checking -------------------------------------------------------------------------------

    def check(
        self,
        throw: RetimedThrow | tuple[JointTrajectory, float],
        stop_at_first: bool = True,
    ) -> CollisionReport:
        """Check one throw from start to the ball's touchdown.

        Args:
            throw: a `RetimedThrow`, or (trajectory, release_time).
            stop_at_first: return as soon as the earliest collision is known.

        Returns:
            `CollisionReport`.
        """
        return self.check_many([throw], stop_at_first)[0]

    def check_many(
        self,
        throws: list[RetimedThrow | tuple[JointTrajectory, float]],
        stop_at_first: bool = True,
    ) -> list[CollisionReport]:
        """Check several throws at once (a planner's candidates); same result as `check` each.

        The numpy stages run once over the samples of all throws, which is what makes a batch
        cheaper than the sum of single checks.

        Args:
            throws: `RetimedThrow`s, or (trajectory, release_time) pairs.
            stop_at_first: per throw, stop at its earliest collision.

        Returns:
            One `CollisionReport` per throw, in order.
        """
        h = self.check_period
        gravity = self.model.config.gravity
        arm_q: list[np.ndarray] = []
        arm_times: list[np.ndarray] = []
        release_times: list[float] = []
        release_velocity: list[np.ndarray] = []
        durations: list[float] = []
        for throw in throws:
            if isinstance(throw, RetimedThrow):
                release_time, duration = throw.release_time, throw.duration
            else:
                trajectory, release_time = throw
                duration = trajectory.duration
            times = np.unique(
                np.concatenate([np.arange(0.0, duration, h), [release_time, duration]])
            )
            if isinstance(throw, RetimedThrow):
                # ruckig's profiles sampled exactly at the check times; no control-rate samples.
                q, qd_r = throw.sample(times)[0], throw.policy[VELOCITIES]
            else:
                q = trajectory.interpolate(times)[0]
                qd_r = trajectory.interpolate(np.array([release_time]))[1][0]
            arm_q.append(q)
            arm_times.append(times)
            release_times.append(release_time)
            release_velocity.append(qd_r)
            durations.append(duration)
        arm_frames = self._kin.joint_frames(np.concatenate(arm_q))  # (ΣM_arm, 7, 4, 4)
        arm_start = np.concatenate([[0], np.cumsum([len(t) for t in arm_times])])
        releases = np.array(release_times)

        # Release state of each throw: ball centre, and the Jacobian times θ̇ at release.
        release_rows = arm_start[:-1] + [
            int(np.searchsorted(t, r)) for t, r in zip(arm_times, releases, strict=True)
        ]
        frames_r = arm_frames[release_rows]  # (P, 7, 4, 4)
        tool_r = frames_r[:, self._tool_driver]
        ball_r = (tool_r[:, :3, :3] @ self._ball_local) + tool_r[:, :3, 3]  # (P, 3)
        lever = ball_r[:, None, :] - frames_r[:, :, :3, 3]
        axes = np.einsum("pkij,kj->pki", frames_r[:, :, :3, :3], self._axes)
        ball_v = np.einsum("pki,pk->pi", np.cross(axes, lever), np.array(release_velocity))
        _, flight = flight_to_floor(ball_r, ball_v, self._ball_radius, gravity)
        landing = releases + flight

        # Each throw's samples: the arm's, then the arm at rest while the ball still flies.
        row_parts: list[np.ndarray] = []
        time_parts: list[np.ndarray] = []
        plan_parts: list[np.ndarray] = []
        for p, (t_arm, duration) in enumerate(zip(arm_times, durations, strict=True)):
            extra = np.zeros(0)
            if landing[p] > duration:
                extra = np.append(np.arange(duration + h, landing[p], h), landing[p])
            row_parts.append(
                np.r_[
                    np.arange(arm_start[p], arm_start[p + 1]),
                    np.full(len(extra), arm_start[p + 1] - 1),
                ]
            )
            time_parts.append(np.concatenate([t_arm, extra]))
            plan_parts.append(np.full(len(t_arm) + len(extra), p))
        start = np.concatenate([[0], np.cumsum([len(t) for t in time_parts])])
        frames = arm_frames[np.concatenate(row_parts)]
        times, plan = np.concatenate(time_parts), np.concatenate(plan_parts)

        # Ball centre: held until release, ballistic after, gone after touchdown.
        tool = frames[:, self._tool_driver]
        ball = (tool[:, :3, :3] @ self._ball_local) + tool[:, :3, 3]
        free = times > releases[plan]
        dt = (times - releases[plan])[free]
        ball[free] = ball_r[plan[free]] + ball_v[plan[free]] * dt[:, None]
        ball[free, 2] -= 0.5 * gravity * dt**2
        active = np.ones((len(times), len(self._m_links)), dtype=bool)
        active[times >= landing[plan] - 1e-9, -1] = False

        driven = frames[:, self._m_driver]  # (M, S, 4, 4)
        centers = (driven[..., :3, :3] @ self._m_center[:, :, None])[..., 0] + driven[..., :3, 3]
        centers[:, -1] = ball
        radii = self._m_radius

        # Motion bound per shape between samples: |Δc| + r·Δθ (Δθ: rotation of its link). The
        # jumps between one throw's last sample and the next throw's first are never used.
        rotations = frames[..., :3, :3]
        cos_angle = ((rotations[:-1] * rotations[1:]).sum(axis=(-1, -2)) - 1.0) / 2.0
        turn = np.arccos(np.clip(cos_angle, -1.0, 1.0))[:, self._m_driver]
        step_motion = np.linalg.norm(np.diff(centers, axis=0), axis=-1) + radii * turn
        step_motion[:, -1] = np.linalg.norm(np.diff(ball, axis=0), axis=-1)
        travel = np.vstack([np.zeros((1, len(radii))), np.cumsum(step_motion, axis=0)])

        # Broadphase windows may straddle two throws: their bounds cover both, still safe.
        candidates = self._broadphase(centers, radii, active)
        poses = _ShapePoses(driven, self._m_origin, ball)
        events = self._narrowphase(
            candidates, times, plan, start, poses, free, travel, stop_at_first, len(throws)
        )
        for p, found in enumerate(self._ball_flight(ball_r, ball_v, releases, landing)):
            events[p].extend(found)
        reports = []
        for p in range(len(throws)):
            found = sorted(events[p], key=lambda e: e.time)
            reports.append(
                CollisionReport(
                    tuple(found[:1] if stop_at_first else found),
                    float(landing[p]),
                    int(start[p + 1] - start[p]),
                )
            )
        return reports

    def _ball_flight(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        release: np.ndarray,
        landing: np.ndarray,
    ) -> list[list[CollisionEvent]]:
        """First contact of each throw's flying ball with each static shape, on a 1 ms grid.

        The ball is fast (several m/s) and small, so it can clip a box edge between two arm
        samples; one sphere on a fine grid is cheap.

        Args:
            position, velocity: (P, 3) ball state at release. release, landing: (P,) s.
        """
        grids = [np.arange(0.0, landing[p] - release[p], _BALL_PERIOD) for p in range(len(release))]
        plan = np.concatenate([np.full(len(g), p) for p, g in enumerate(grids)])
        t = np.concatenate(grids)
        centers = position[plan] + velocity[plan] * t[:, None]
        centers[:, 2] -= 0.5 * self.model.config.gravity * t**2
        # Chunks of the flights first, then the samples of chunks near a static shape.
        chunk = 25
        pad = (-len(t)) % chunk
        stacked = np.concatenate([centers, np.repeat(centers[-1:], pad, axis=0)])
        stacked = stacked.reshape(-1, chunk, 3)
        low, high = stacked.min(axis=1) - self._ball_radius, stacked.max(axis=1) + self._ball_radius
        overlap = (low[:, None] <= self._s_high[None]) & (high[:, None] >= self._s_low[None])
        chunks, partners = np.nonzero(overlap.all(axis=-1) & self._ms_check[-1])
        steps = (chunks[:, None] * chunk + np.arange(chunk)[None, :]).ravel()
        partners = np.repeat(partners, chunk)
        valid = steps < len(t)
        steps, partners = steps[valid], partners[valid]
        c = centers[steps]
        gap = np.maximum(self._s_low[partners] - c, 0) + np.maximum(c - self._s_high[partners], 0)
        hit = np.linalg.norm(gap, axis=-1) <= self._ball_radius
        steps, partners = steps[hit], partners[hit]
        order = np.lexsort((steps, partners, plan[steps]))
        steps, partners = steps[order], partners[order]
        ball, request, identity = self._moving.objects[-1], fcl.CollisionRequest(), np.eye(3)
        events: list[list[CollisionEvent]] = [[] for _ in grids]
        done: set[tuple[int, int]] = set()
        for step, partner in zip(steps.tolist(), partners.tolist(), strict=True):
            key = (int(plan[step]), partner)
            if key in done:
                continue
            # A sphere touches an axis-aligned box exactly when it touches the box's AABB.
            if not self._s_exact[partner]:
                ball.setTransform(fcl.Transform(identity, centers[step]))
            if self._s_exact[partner] or fcl.collide(
                ball, self._static.objects[partner], request, fcl.CollisionResult()
            ):
                done.add(key)
                other = self._static.names[partner]
                when = float(release[key[0]] + t[step])
                events[key[0]].append(CollisionEvent(self._kind(BALL, other), BALL, other, when))
        return events

    def _broadphase(
        self, centers: np.ndarray, radii: np.ndarray, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Candidate (sample, moving shape, partner, kind) as four int arrays.

        kind: 0 static partner (robot link or obstacle), 1 moving partner, 2 the floor.
        """
        m_count, s_count = centers.shape[:2]
        w = self.window
        pad = (-m_count) % w
        padded = np.concatenate([centers, np.repeat(centers[-1:], pad, axis=0)])
        windows = padded.reshape(-1, w, s_count, 3)
        wc = windows.mean(axis=1)  # (Wn, S, 3)
        spread = windows - wc[:, None]
        wr = radii + np.sqrt(np.einsum("nwsi,nwsi->nws", spread, spread).max(axis=1))  # (Wn, S)
        act = np.concatenate([active, np.repeat(active[-1:], pad, axis=0)])
        wact = np.any(act.reshape(-1, w, s_count), axis=1)
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

        def fine(
            window_index: np.ndarray, shape: np.ndarray, partner: np.ndarray, kind: int
        ) -> None:
            # Expand window candidates to their samples; keep those whose own bound touches.
            steps = (window_index[:, None] * w + np.arange(w)[None, :]).ravel()
            shape, partner = np.repeat(shape, w), np.repeat(partner, w)
            keep = steps < m_count
            steps, shape, partner = steps[keep], shape[keep], partner[keep]
            keep = active[steps, shape]
            steps, shape, partner = steps[keep], shape[keep], partner[keep]
            c = centers[steps, shape]
            if kind == 0:
                gap = np.maximum(self._s_low[partner] - c, 0) + np.maximum(
                    c - self._s_high[partner], 0
                )
                near = np.linalg.norm(gap, axis=1) <= radii[shape]
            elif kind == 1:
                d = np.linalg.norm(c - centers[steps, partner], axis=1)
                near = active[steps, partner] & (d <= radii[shape] + radii[partner])
            else:
                near = c[:, 2] <= radii[shape]
            parts.append((steps[near], shape[near], partner[near], np.full(near.sum(), kind)))

        # Whole-arm box per window first: most static shapes (obstacle cells, the left arm) are
        # far from the right arm most of the time.
        arm_low = np.where(wact[..., None], wc - wr[..., None], np.inf).min(axis=1)  # (Wn, 3)
        arm_high = np.where(wact[..., None], wc + wr[..., None], -np.inf).max(axis=1)
        overlap = (
            (arm_low[:, None] <= self._s_high[None]) & (arm_high[:, None] >= self._s_low[None])
        ).all(axis=-1)
        wi, oi = np.nonzero(overlap)  # (K,) window and static-shape pairs worth a closer look
        c, r = wc[wi], wr[wi]  # (K, S, 3), (K, S)
        gap = np.maximum(self._s_low[oi][:, None] - c, 0) + np.maximum(
            c - self._s_high[oi][:, None], 0
        )
        near = (np.linalg.norm(gap, axis=-1) <= r) & self._ms_check[:, oi].T & wact[wi]
        k, si = np.nonzero(near)
        fine(wi[k], si, oi[k], 0)
        if len(self._mm_pairs):
            a, b = self._mm_pairs[:, 0], self._mm_pairs[:, 1]
            between = wc[:, a] - wc[:, b]
            d2 = np.einsum("npi,npi->np", between, between)
            wi, pi = np.nonzero((d2 <= (wr[:, a] + wr[:, b]) ** 2) & wact[:, a] & wact[:, b])
            fine(wi, a[pi], b[pi], 1)
        wi, si = np.nonzero((wc[:, :, 2] <= wr) & wact)
        fine(wi, si, np.zeros_like(si), 2)
        # `fine` ran at least twice above, so `parts` is never empty.
        steps, shapes, partners, kinds = (
            np.concatenate(column) for column in zip(*parts, strict=True)
        )
        return steps, shapes, partners, kinds

    def _relative_travel(self, poses: _ShapePoses, a: int, b: int, rows: slice) -> np.ndarray:
        """(M,) cumulative bound on how far shape b moves in shape a's frame, over `rows`.

        Shapes on one arm swing together; what brings them into contact is only the joints
        between them, so this bound is far tighter than the sum of their world motions.
        """
        Ra, pa = poses[a][rows, :3, :3], poses[a][rows, :3, 3]
        Rb, pb = poses[b][rows, :3, :3], poses[b][rows, :3, 3]
        Ra_T = np.swapaxes(Ra, 1, 2)
        center_b = (Rb @ self._m_center_in_shape[b][:, None])[..., 0] + pb
        relative = (Ra_T @ (center_b - pa)[..., None])[..., 0]
        step = np.linalg.norm(np.diff(relative, axis=0), axis=-1)
        if self._m_links[b] != BALL:  # a sphere's own rotation moves none of its points
            R_rel = Ra_T @ Rb
            cos_angle = ((R_rel[:-1] * R_rel[1:]).sum(axis=(-1, -2)) - 1.0) / 2.0
            step = step + self._m_radius[b] * np.arccos(np.clip(cos_angle, -1.0, 1.0))
        return np.concatenate([[0.0], np.cumsum(step)])

    def _narrowphase(
        self,
        candidates: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        times: np.ndarray,
        plan: np.ndarray,
        start: np.ndarray,
        poses: _ShapePoses,
        free: np.ndarray,
        travel: np.ndarray,
        stop_at_first: bool,
        count: int,
    ) -> list[list[CollisionEvent]]:
        # Conservative advancement per pair: an fcl distance d at sample m means the pair cannot
        # touch before the shapes together have moved d, so candidate samples up to there are
        # skipped. `travel` (M, S) is each moving shape's cumulative motion bound; two moving
        # shapes use their motion relative to each other instead.
        steps, shapes, partners, kinds = candidates
        ball_index = len(self._m_links) - 1
        # The ball in flight against static shapes and the floor is checked on its own grid.
        keep = ~((kinds != 1) & (shapes == ball_index) & free[steps])
        steps, shapes, partners, kinds = steps[keep], shapes[keep], partners[keep], kinds[keep]
        plans = plan[steps]
        order = np.lexsort((steps, partners, shapes, kinds, plans))
        steps, shapes, partners = steps[order], shapes[order], partners[order]
        kinds, plans = kinds[order], plans[order]
        key = ((plans * 3 + kinds) * len(self._m_links) + shapes) * (
            len(self._static.names) + len(self._m_links)
        ) + partners
        groups = np.split(np.arange(len(key)), np.flatnonzero(np.diff(key)) + 1) if len(key) else []
        events: list[list[CollisionEvent]] = [[] for _ in range(count)]
        best = np.full(count, np.inf)
        request, result_type = fcl.DistanceRequest(), fcl.DistanceResult
        for group in groups:
            first = group[0]
            p, kind = int(plans[first]), kinds[first]
            shape, partner = int(shapes[first]), int(partners[first])
            lo, hi = start[p], start[p + 1]
            group_steps = (steps[group] - lo).tolist()
            if kind == 1:
                moved = self._relative_travel(poses, shape, partner, slice(lo, hi)).tolist()
            else:
                moved = travel[lo:hi, shape].tolist()
            moving_obj = self._moving.objects[shape]
            if kind == 0:
                other, other_name = self._static.objects[partner], self._static.names[partner]
            elif kind == 1:
                other, other_name = self._moving.objects[partner], self._moving.names[partner]
            else:
                other, other_name = self._floor, "floor"
            i = 0
            while i < len(group_steps):
                step = group_steps[i]
                when = float(times[lo + step])
                if stop_at_first and when >= best[p]:
                    break
                pose = poses[shape][lo + step]
                moving_obj.setTransform(fcl.Transform(pose[:3, :3], pose[:3, 3]))
                if kind == 1:
                    pose = poses[partner][lo + step]
                    other.setTransform(fcl.Transform(pose[:3, :3], pose[:3, 3]))
                gap = fcl.distance(moving_obj, other, request, result_type())
                if gap <= 0.0:
                    name = self._moving.names[shape]
                    events[p].append(
                        CollisionEvent(self._kind(name, other_name), name, other_name, when)
                    )
                    best[p] = min(best[p], when)
                    break
                next_step = bisect.bisect_left(moved, moved[step] + gap / _ADVANCE_SAFETY)
                i = bisect.bisect_left(group_steps, max(next_step, step + 1), i + 1)
        return events
