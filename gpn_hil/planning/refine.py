"""Refinement of sampled throw candidates: onto the target, in range, and away from known boxes.

A generative model's candidates land near, not at, the condition they were sampled for (by the
forward model, a median 0.16 m off for the shipped flow model and 0.45 m for the GPN). The
landing is a smooth function f: R¹⁵ → R² of the policy, so a few damped Gauss–Newton steps put
each candidate onto the target. The step of least norm in policy coordinates scaled by the box
widths,

    Δ = Jᵀ (J Jᵀ + λI)⁻¹ (target − f(π)),

changes a candidate as little as any step can, so refined candidates stay where the model put
them: distinct from each other and on the data manifold. Steps are projected into the policy box
(`policy_lower_upper`) with a small margin inside the limits; a component held at the box by a
step is frozen for that step, so that the others take up its share.

What else must hold is then reduced, each shortfall a squared hinge Σ (margin − clearance)², by
Gauss–Newton steps in the null space of the landing Jacobian (the landing does not move to
first order), each taken with the least-norm landing correction (task priority: the landing
first) and shorter than the landing steps; last, Gauss–Newton steps put back on the target what
still moved:

- the joint range beyond θ_T, which ruckig refuses to leave, narrowed where a joint folds the
  arm onto itself (`fold_limits`: e1 past 1.97 rad): the approach's run-up, θ_T − θ̇_T T_i / 2
  for joint i's jerk-limited stop time T_i (ruckig reaches θ̇_T from rest that far back), the
  interior extremum of the Eq. 3 cubic from the start pose (`CubicPlan`), and the end of the
  follow-through, θ_T + θ̇_T T / 2 for ruckig's time-synchronised stop of duration T (to
  < 0.5 mrad);
- with known obstacles, the ball's closed-form flight as a polyline of `flight_segments` chords
  (the parabola's sagitta over one chord is a few mm) against each box, by the separating-axis
  test of a segment and a box. On a thin wall a point's distance fails: points beside the wall
  are pushed through it, not over it; the axes e_k × u (box edge × chord direction) measure the
  way over the top or round the side;
- and the arm: spheres covering the collision shapes of the moving links and the held ball, on
  the link frames at a few times of the Eq. 3 cubic, of ruckig's run-up and of the
  follow-through;
- unless `avoid_body=False`, and whether or not obstacles are known, the robot's own torso and
  pedestal, against the arm's spheres (the pairs the collision check reports) and the ball's
  flight: each hull as a few supporting planes (`supporting_planes`), whose largest distance is a
  lower bound of the true one. The GPN's raw samples swing the upper elbow into the torso and
  throw the ball into the pedestal; refined with this, 78.8 % of the projected GPN's grid samples
  were fcl-free, against 64.0 % without, and 86.4 % with the touchdown point below as well
  (`benchmarks/gpn_feasibility.py --refine`). It costs time: refining 64 flow samples with no
  obstacles took 12.9 ms median, against 4.7 ms without it, in one session of
  `benchmarks/refine_speed.py` on this tree and the one before; so the live planner, whose
  candidates python-fcl filters anyway, leaves it off (`CandidatePlanner`). The arm's links
  against each other are left to the range: on every repertoire throw (all fcl-free) some sphere
  of a link overlaps one of a link two joints away (the upper elbow's and the upper forearm's), so
  sphere pairs cannot tell a folded elbow from a contact, and the fold limit of e1 can.

A gradient step cannot take a flight from one side of a thin wall to the other: the clearance
of a path through the wall grows as the path moves over it, but the landing, held fixed, keeps
it low. So a throw whose flight those steps leave in a known box is *lifted*: the
drag-free throws from its release point to the target are the family v*(t) = ((c − p_xy) / t,
g t / 2 − h / t) in the flight time t (`gpn_hil.throw.landing_projection`), and the nearest t of
`LIFT_FACTORS` × its own whose arc clears every box, with joint velocities inside the limits by
the least change J Δθ̇ = v*(t) − v (weighted by each joint's limit), replaces it; the landing
steps then put it back on the target. Most such arcs need more joint speed than Baxter's
limits give from the throw's own release pose (1.5 rad/s at the shoulder and elbow); clamped,
they land short, and the landing steps move the release pose, so lift and landing alternate for
`lift_rounds` rounds, then the null-space steps run again; a lifted candidate is kept where it
ends clearer than it was, no farther off the target and in range if it was. On Experiment 4's
wall (1.84 m tall, between the robot and the target), of 192 GPN samples refined, 42 pass
ruckig and python-fcl on the target with 5 rounds, against 5 without the lift, at 264 against
86 ms (`python benchmarks/wall_lift.py`).

A target where no ball can touch down (its centre within `touchdown_clearance` of the robot's
pedestal, as at three of Experiment 1's grid targets) is refined toward the nearest point where
one can (`TouchdownPoints.aim`); `Refinement.error` stays the distance to the target
asked for.

These are proxies that only steer: python-fcl on ruckig's retimed trajectory stays the check
(`gpn_hil.planning.planner.CandidatePlanner`).

Jacobians are analytic, from one forward-kinematics pass (the chain of
`ArmKinematics.joint_steps`): dp/dθ_j = a_j × (p − o_j) = c_j; v = Σ_i θ̇_i c_i, so
dv/dθ̇_j = c_j and dv/dθ_j = a_j × Σ_{i>j} θ̇_i c_i + (Σ_{i≤j} θ̇_i a_i) × c_j; then the
closed-form flight. They agree with torch autograd in float64 to 3e-15. For 64 candidates
(`benchmarks/refine_speed.py`, 2 busy cores) the numpy form took 0.43 ms median, against
3.9 ms for forward differences on the numpy model (16 × 64 policies in one call), 4.3–4.8 ms
for torch autograd (float32, float64) and 8.5 / 37 ms for torch.func vmap of jacrev / jacfwd:
each Gauss–Newton step needs one, so the method sets the cost of refining. Most of those
0.43 ms was numpy's dispatch of some sixty small operations, whatever the number of
candidates, so the chain, the landing step and the range check run compiled
(`gpn_hil.planning.refine_kernels`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from gpn_hil.motion.collision import BALL
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.planning.refine_kernels import landing_steps, range_shortfalls, release_chain
from gpn_hil.robot.baxter import TOOL_LINK, BaxterModel
from gpn_hil.robot.geometry import fold_limits, robot_geometry, supporting_planes
from gpn_hil.robot.kinematics import ArmKinematics
from gpn_hil.throw.ballistics import flight_to_floor
from gpn_hil.throw.policy import (
    POLICY_DIM,
    POSITIONS,
    RELEASE_TIME,
    VELOCITIES,
    policy_lower_upper,
)
from gpn_hil.throw.touchdown import DEFAULT_CLEARANCE, TouchdownPoints

# Chord directions closer than this (sine of the angle) to a box axis give no cross axis: the
# box's face normals already separate such a chord.
_PARALLEL = 1e-6
# Below this √(v_z² + 2 g h), m/s, the flight time has no useful derivative (a ball released
# at touchdown height).
_MIN_ROOT = 1e-9
# The robot's own hulls (torso, pedestal) are proxied by `supporting_planes` merged within this
# angle. Measured on 300 repertoire throws (all fcl-free): the torso's 1,252 triangles become 22
# planes, its median smallest clearance to the arm's spheres 1.72 cm (1.98 cm with every face),
# and the check is 2-3 times faster than with 58 planes at 15 degrees.
_HULL_MERGE_DEG = 25.0
# Points of the ball's flight checked against the robot's own hulls.
_BODY_FLIGHT_POINTS = 33
# Flight times the arc lift tries (`CandidateRefiner._lift`), as multiples of a blocked throw's
# own, nearest first: higher arcs mostly (a wall stands on the floor), flatter ones for a box
# overhead.
LIFT_FACTORS = (1.15, 0.87, 1.3, 1.5, 0.75, 1.75, 2.0, 2.3, 2.6, 3.0)
# Follow-through samples, as θ_T + k T θ̇_T: a linear deceleration to rest over T is at
# θ_T + 3/8 T θ̇_T halfway and at θ_T + 1/2 T θ̇_T at the end.
_FOLLOW_THROUGH = (0.375, 0.5)
# Run-up samples, as θ_T − k T_i θ̇_T (T_i joint i's own stop time): ruckig's approach reaches θ̇_T
# from rest over about ½ T_i θ̇_T, and the cubic does not swing back there.
_RUN_UP = (0.25, 0.5)


@dataclass(frozen=True)
class Refinement:
    """Candidates after refinement, row for row with the input.

    Attributes:
        policies: (N, 15) refined policies, inside the policy box.
        landing: (N, 2) their drag-free forward-model landing, m.
        error: (N,) distance from `landing` to the target, m.
        start_error: (N,) that distance before refinement, m.
        touchdown: (2,) where refinement aimed the landing, m: the target, unless a ball could
            not touch down there clear of the robot's own body (`TouchdownPoints.aim`).
        clearance: (N,) smallest proxy distance between the ball (in flight or held) or the
            arm's spheres and any known box, m; negative where the proxy penetrates; +inf
            without obstacles. Refinement aims for at least the refiner's `margin`.
        body_clearance: (N,) smallest proxy distance between the arm's spheres (at the places
            of the approach and the follow-through) or the ball's flight and the robot's own
            torso and pedestal, m, for the pairs the collision check reports; a lower bound of
            the spheres' true distance; +inf when the refiner does not `avoid_body`.
            Refinement aims for at least `body_margin`.
        in_range: (N,) whether the approach's run-up, the Eq. 3 approach and the
            follow-through stay inside the joint range (the proxy of ruckig's range check) and
            inside the `fold_limits` (the elbow not folded onto the forearm).
        change: (N,) root-mean-square change of the 15 components, each divided by the width
            of its box (0: untouched).
    """

    policies: np.ndarray
    landing: np.ndarray
    error: np.ndarray
    start_error: np.ndarray
    touchdown: np.ndarray
    clearance: np.ndarray
    body_clearance: np.ndarray
    in_range: np.ndarray
    change: np.ndarray


@dataclass
class _State:
    """Release state and landing of n policies, and their derivatives by the 15 components.

    Attributes:
        position: (n, 3) ball centre at release, m. velocity: (n, 3) m/s.
        flight: (n,) s. landing: (n, 2) m.
        d_position, d_velocity: (n, 3, 15). d_flight: (n, 15). jacobian: (n, 2, 15) landing.
    """

    position: np.ndarray
    velocity: np.ndarray
    flight: np.ndarray
    landing: np.ndarray
    d_position: np.ndarray
    d_velocity: np.ndarray
    d_flight: np.ndarray
    jacobian: np.ndarray

    def take(self, rows: np.ndarray) -> _State:
        """The state of `rows` (indices or a boolean mask)."""
        return _State(*(getattr(self, f.name)[rows] for f in fields(self)))

    def put(self, rows: np.ndarray, part: _State) -> None:
        """Overwrite `rows` with `part`."""
        for f in fields(self):
            getattr(self, f.name)[rows] = getattr(part, f.name)


@dataclass(frozen=True)
class _Boxes:
    """Known boxes as arrays: centre (B, 3), rotation (B, 3, 3), half extents (B, 3), AABB low
    and high (B, 3), and the indices of those the arm can reach (B_r,)."""

    center: np.ndarray
    rotation: np.ndarray
    half: np.ndarray
    low: np.ndarray
    high: np.ndarray
    reachable: np.ndarray


@dataclass(frozen=True)
class _Hull:
    """One of the robot's own static hulls as its supporting planes (`supporting_planes`).

    Attributes:
        name: the link. normals: (K, 3) unit normals. offsets: (K,) supports, m: a point x is
            inside where normals x ≤ offsets. arm: (S,) whether the arm's sphere s may not touch
            it (the pairs the collision check reports). low, high: (3,) its bounding box, m.
    """

    name: str
    normals: np.ndarray
    offsets: np.ndarray
    arm: np.ndarray
    low: np.ndarray
    high: np.ndarray

    def box_distance(self, points: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
        """(...) distance of spheres (centres (..., 3), radii broadcastable to (...)) from the
        hull's bounding box, m: a lower bound of their distance from the hull."""
        outside = np.maximum(np.maximum(self.low - points, points - self.high), 0.0)
        return np.linalg.norm(outside, axis=-1) - radius

    def plane_distance(
        self, points: np.ndarray, radius: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(Q,) the largest distance of spheres (centres (Q, 3), radii (Q,) or scalar) beyond
        the planes, m (a lower bound of their distance from the hull), and (Q,) that plane."""
        faces = points @ self.normals.T - self.offsets  # (Q, K)
        best = faces.argmax(axis=-1)
        return faces[np.arange(len(best)), best] - radius, best

    def distance(
        self, points: np.ndarray, radius: float, near: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Lower bounds of the distance of spheres of one radius from the hull: by the box,
        and by the planes where the box's is under `near`.

        Args:
            points: (..., 3) sphere centres, m. radius: m. near: m.

        Returns:
            (...) distance, m, and (...) the index of the plane measured (-1: the box's).
        """
        distance = self.box_distance(points, radius)
        face = np.full(distance.shape, -1)
        close = distance < near
        if close.any():
            distance[close], face[close] = self.plane_distance(points[close], radius)
        return distance, face


def _robot_body(model: BaxterModel, sphere_links: tuple[str, ...]) -> tuple[_Hull, ...]:
    """The static convex hulls of the robot's collision model (torso, pedestal)."""
    geometry = robot_geometry(model)
    hulls = []
    for name, world in geometry.static_hulls():
        normals, offsets = supporting_planes(world, _HULL_MERGE_DEG)
        checked = np.array([not geometry.is_allowed(link, name) for link in sphere_links])
        hulls.append(
            _Hull(
                name,
                normals,
                offsets,
                checked,
                world.min(axis=0),
                world.max(axis=0),
            )
        )
    return tuple(hulls)


@dataclass(frozen=True)
class _ArmPlaces:
    """The arm's spheres at the places checked: a few points of the Eq. 3 cubic, the run-up and
    the follow-through, for n policies at P places each.

    Attributes:
        blend: (n, P, 7) each place is θ_0 + blend (θ_T − θ_0) + lead θ̇_T, per joint.
        lead_rate: (n, P, 7) the place's derivative by θ̇_T (lead, and where lead depends on
            θ̇_T, as the run-up's does, that too; the follow-through's shared stop time is
            held, so its cross-joint terms are left out).
        lead_time: (n, P) lead_time θ̇_T is the place's derivative by t_T.
        rate: (n, 7) the policies' release velocities θ̇_T, rad/s.
        frames: (n·P, 7, 4, 4) joint frames, row-major by (policy, place).
        centers: (n·P, S, 3) the spheres' centres, m.
    """

    blend: np.ndarray
    lead_rate: np.ndarray
    lead_time: np.ndarray
    rate: np.ndarray
    frames: np.ndarray
    centers: np.ndarray

    @property
    def places(self) -> int:
        return self.blend.shape[1]


@dataclass(frozen=True)
class _Residuals:
    """Shortfalls, one per (candidate, what falls short).

    Attributes:
        row: (R,) index of the candidate among those evaluated.
        deficit: (R,) how far short, m or rad, > 0.
        gradient: (R, 15) of the clearance (or range slack) by the policy components.
    """

    row: np.ndarray
    deficit: np.ndarray
    gradient: np.ndarray

    @classmethod
    def none(cls) -> _Residuals:
        return cls(np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, POLICY_DIM)))

    @classmethod
    def join(cls, parts: list[_Residuals]) -> _Residuals:
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))

    def of(self, keep: np.ndarray) -> _Residuals:
        """Those of the rows in the boolean mask `keep`, renumbered among them."""
        index = np.cumsum(keep) - 1
        taken = keep[self.row]
        return _Residuals(index[self.row[taken]], self.deficit[taken], self.gradient[taken])


def _skew(axis: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix K of `axis`, K v = axis × v."""
    x, y, z = axis
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (half the time of np.cross on (64, 7, 3) stacks)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _arm_spheres(
    model: BaxterModel,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
    """Spheres covering the moving collision shapes and the held ball.

    A cylinder (or box) of length L along its longest axis and cross-section radius r becomes
    k = ⌈L / 2r⌉ (at most 3) spheres of radius √(r² + (L / 2k)²) along it: each covers its
    slice, and a long link is not one sphere twice as wide as the link.

    Returns:
        driver (S,) the arm joint each sphere moves with, centre (S, 3) in that joint's frame
        (after its rotation), m, radius (S,), m, and the link each covers ('ball' for the ball).
    """
    geometry = robot_geometry(model)
    kinematics = geometry.kinematics
    drivers: list[int] = []
    centers: list[np.ndarray] = []
    radii: list[float] = []
    links: list[str] = []
    for shape in geometry.shapes:
        driver = kinematics.driver[shape.link]
        if driver < 0:
            continue
        before = len(drivers)
        to_driver = kinematics.offset[shape.link] @ shape.origin
        if shape.kind == "cylinder":
            cross, length, axis = shape.size[0], shape.size[1], np.array([0.0, 0.0, 1.0])
        elif shape.kind == "box":
            size = np.asarray(shape.size)
            longest = int(np.argmax(size))
            length, axis = float(size[longest]), np.eye(3)[longest]
            cross = float(np.linalg.norm(np.delete(size, longest)) / 2)
        else:  # spheres and hulls: their bounding sphere
            drivers.append(driver)
            centers.append((kinematics.offset[shape.link] @ np.r_[shape.center, 1.0])[:3])
            radii.append(shape.radius)
            links.append(shape.link)
            continue
        pieces = int(min(3, max(1, np.ceil(length / (2 * cross)))))
        for offset in (np.arange(pieces) + 0.5) / pieces * length - length / 2:
            drivers.append(driver)
            centers.append((to_driver @ np.r_[offset * axis, 1.0])[:3])
            radii.append(float(np.hypot(cross, length / (2 * pieces))))
        links += [shape.link] * (len(drivers) - before)
    ball = np.asarray(model.config.ball.offset_in_gripper, float)
    drivers.append(kinematics.driver[TOOL_LINK])
    centers.append((kinematics.offset[TOOL_LINK] @ np.r_[ball, 1.0])[:3])
    radii.append(model.ball_radius)
    links.append(BALL)
    return np.array(drivers), np.array(centers), np.array(radii), tuple(links)


class CandidateRefiner:
    """Moves sampled policies onto a target, into range, away from known boxes and (by default)
    off the robot's own torso and pedestal.

    Args:
        model: the Baxter model (kinematics, limits, start pose, ball, gravity).
        iterations: Gauss–Newton steps toward the target at most. Most candidates need 3 or 4;
            a throw backward, whose landing is far more sensitive, up to 8 (the steps run only on
            the candidates still off the target).
        tolerance: landing error at which a candidate needs no more steps, m.
        damping: λ of the damped least-norm step, relative to the mean of diag(J Jᵀ).
        max_step: largest step toward the target, as the norm of the change divided by the box
            widths.
        box_margin: share of each component's box width kept clear at both limits.
        margin: clearance from the boxes the null-space steps aim for, m, beyond the ball's or a
            sphere's radius.
        body_margin: clearance from the robot's own torso and pedestal the null-space steps aim
            for, m: smaller than `margin`, as the start pose holds the upper elbow 1.7 cm from
            the torso by the proxy (and 14 % of 300 repertoire throws, all fcl-free, come
            within 1 cm). Raw projected-GPN samples refined (`benchmarks/gpn_feasibility.py
            --refine`): 0.005 m left 78.8 % fcl-free, 0.01 m 78.0 %, 0 m 77.6 %.
        range_margin: slack to the joint limits the null-space steps aim for, rad. ruckig's
            approach swings up to a few hundredths of a rad farther than the Eq. 3 cubic; at
            0.01 rad 7 % of refined far throws were refused, at 0.05 rad 2 %.
        clearance_iterations: null-space steps at most.
        clearance_step: largest null-space step, as `max_step`: the clearance is far less
            linear than the landing: of 6 candidates through a wall, steps of 0.3 left 2 short
            of the margin after 8 steps, steps of 0.1 one.
        flight_segments: chords of the ball's flight checked against the boxes.
        arm_phases: fractions s of t_T at which the Eq. 3 cubic places the arm's spheres (the
            run-up and the follow-through add two places each).
        avoid_body: steer clear of the robot's own torso and pedestal as well (else
            `Refinement.body_clearance` is +inf and the body is left to python-fcl).
        touchdown_clearance: how far beyond the ball's radius its centre must be from the
            robot's own torso and pedestal when it touches down, m: a target nearer is moved
            out to that distance (`gpn_hil.throw.touchdown`). Two of Experiment 1's grid
            targets lie on the line of the pedestal's back face: no refined GPN sample thrown
            at them was fcl-free, and 9 and 10 of 10 were when thrown 6 cm out (a probe);
            `benchmarks/gpn_feasibility.py --refine` measures the whole grid.
        lift_rounds: rounds of the arc lift and the landing steps for flights the null-space
            steps leave in a known box (0: none). On Experiment 4's wall, of 192 GPN samples
            refined, 19 pass ruckig and python-fcl after 1 round, 35 after 3, 42 after 5 and
            44 after 8 (`python benchmarks/wall_lift.py`).

    Raises:
        ValueError: a setting out of its range.
    """

    def __init__(
        self,
        model: BaxterModel,
        iterations: int = 8,
        tolerance: float = 1e-3,
        damping: float = 1e-6,
        max_step: float = 0.3,
        box_margin: float = 1e-3,
        margin: float = 0.03,
        body_margin: float = 0.005,
        range_margin: float = 0.05,
        clearance_iterations: int = 4,
        clearance_step: float = 0.1,
        flight_segments: int = 16,
        arm_phases: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0),
        avoid_body: bool = True,
        lift_rounds: int = 5,
        touchdown_clearance: float = DEFAULT_CLEARANCE,
    ) -> None:
        if iterations < 1 or clearance_iterations < 0 or flight_segments < 1 or lift_rounds < 0:
            raise ValueError(
                "iterations and flight_segments must be ≥ 1, clearance steps and lift rounds ≥ 0"
            )
        if not (tolerance > 0 and max_step > 0 and clearance_step > 0):
            raise ValueError("tolerance, max_step and clearance_step must be > 0")
        if not (damping >= 0 and 0 <= box_margin < 0.5):
            raise ValueError("damping must be ≥ 0 and box_margin in [0, 0.5)")
        if min(margin, body_margin, range_margin, touchdown_clearance) < 0 or not all(
            0 < s <= 1 for s in arm_phases
        ):
            raise ValueError("margins must be ≥ 0 and arm phases in (0, 1]")
        self.model = model
        self.iterations, self.tolerance, self.damping = iterations, tolerance, damping
        self.max_step, self.margin, self.range_margin = max_step, margin, range_margin
        self.body_margin = body_margin
        self.lift_rounds = lift_rounds
        self.clearance_iterations, self.clearance_step = clearance_iterations, clearance_step
        # The chain of `ArmKinematics.joint_steps` with each joint's Rodrigues terms folded into
        # constants, as `gpn_hil.throw.torch_model` does: T_i Rot(a_i, q) = F_i + sin q F_i K_i
        # + (1 − cos q) F_i K_i², one 3×3 product per joint (`refine_kernels.release_chain`).
        kinematics = ArmKinematics(model)
        fixed = [step[:3, :3] for step, _ in kinematics.joint_steps]
        skews = [_skew(axis) for _, axis in kinematics.joint_steps]
        self._fixed = np.array(fixed)  # (7, 3, 3)
        self._sines = np.array([f @ k for f, k in zip(fixed, skews, strict=True)])
        self._versines = np.array([f @ k @ k for f, k in zip(fixed, skews, strict=True)])
        self._translations = np.array([step[:3, 3] for step, _ in kinematics.joint_steps])
        # Rot(a_i, q) a_i = a_i: joint i's axis in the frame before it is F_i a_i.
        self._axes = np.array([step[:3, :3] @ axis for step, axis in kinematics.joint_steps])
        tool = kinematics.tool_offset
        ball = np.asarray(model.config.ball.offset_in_gripper, float)
        self._ball_in_last = tool[:3, :3] @ ball + tool[:3, 3]  # in w2's moving frame, m
        self.gravity = float(model.config.gravity)
        self.ball_radius = float(model.ball_radius)
        self._limits = model.limits
        # The joint range, narrowed where a joint folds its own links together (e1).
        self._fold_lower, self._fold_upper = fold_limits(model)
        self._start = np.asarray(model.start_pose, float)
        lower, upper = policy_lower_upper(model)
        self.width = upper - lower  # (15,)
        self.lower = lower + box_margin * self.width
        self.upper = upper - box_margin * self.width
        self._fractions = np.linspace(0.0, 1.0, flight_segments + 1)  # of the flight time
        s = np.asarray(arm_phases, float)
        # θ(s) = θ_0 + (3s² − 2s³)(θ_T − θ_0) + (s³ − s²) t_T θ̇_T: Eq. 3 from rest.
        self._blend, self._lead = 3 * s**2 - 2 * s**3, s**3 - s**2
        self._links = robot_geometry(model).kinematics
        self._link_axes = self._links.joint_axes  # (7, 3), each in its joint's frame
        self._sphere_driver, self._sphere_center, self._sphere_radius, covered = _arm_spheres(model)
        self._body = _robot_body(model, covered) if avoid_body else ()
        # No ball touches down at the hulls, whether or not they are steered by.
        self.touchdown_points = TouchdownPoints(model, touchdown_clearance)
        # Per joint, a sphere bounding the spheres it moves (in its frame): a cheap first look.
        members = [self._sphere_driver == joint for joint in range(7)]
        group_center = np.array([self._sphere_center[m].mean(axis=0) for m in members])
        self._group_homogeneous = np.c_[group_center, np.ones(7)]
        self._group_radius = np.array(
            [
                np.max(np.linalg.norm(self._sphere_center[m] - c, axis=1) + self._sphere_radius[m])
                for m, c in zip(members, group_center, strict=True)
            ]
        )
        self._body_fractions = np.linspace(0.0, 1.0, _BODY_FLIGHT_POINTS)
        self._sphere_homogeneous = np.c_[self._sphere_center, np.ones(len(self._sphere_center))]
        # Nothing on the arm gets farther from joint 0 (s0), which stays put, than its chain.
        frames = self._links.joint_frames(self._start[None])[0]
        links = np.linalg.norm(np.diff(frames[:, :3, 3], axis=0), axis=1)
        chain = np.concatenate([[0.0], np.cumsum(links)])
        self._s0 = frames[0, :3, 3]
        self._reach = float(
            np.max(
                chain[self._sphere_driver]
                + np.linalg.norm(self._sphere_center, axis=1)
                + self._sphere_radius
            )
        )
        self._boxes_cache: tuple[tuple[BoxObstacle, ...], _Boxes] | None = None

    # -- the forward model and its derivatives -----------------------------------------------

    def _evaluate(self, policies: np.ndarray) -> _State:
        """Release state, landing and their analytic derivatives for (n, 15) policies."""
        n = len(policies)
        position, velocity, columns, dv_dq = release_chain(
            np.ascontiguousarray(policies[:, POSITIONS]),
            np.ascontiguousarray(policies[:, VELOCITIES]),
            self._fixed,
            self._sines,
            self._versines,
            self._translations,
            self._axes,
            self._ball_in_last,
        )
        landing, flight = flight_to_floor(position, velocity, self.ball_radius, self.gravity)
        # t = (v_z + root) / g with root = √(v_z² + 2 g h), so dt = (dp_z + t dv_z) / root.
        root = np.maximum(self.gravity * flight - velocity[:, 2], _MIN_ROOT)
        d_position = np.zeros((n, 3, POLICY_DIM))
        d_position[:, :, POSITIONS] = np.swapaxes(columns, 1, 2)
        d_velocity = np.zeros((n, 3, POLICY_DIM))
        d_velocity[:, :, POSITIONS] = np.swapaxes(dv_dq, 1, 2)
        d_velocity[:, :, VELOCITIES] = np.swapaxes(columns, 1, 2)
        d_flight = (d_position[:, 2] + flight[:, None] * d_velocity[:, 2]) / root[:, None]
        jacobian = (
            d_position[:, :2]
            + flight[:, None, None] * d_velocity[:, :2]
            + velocity[:, :2, None] * d_flight[:, None, :]
        )
        return _State(
            position, velocity, flight, landing, d_position, d_velocity, d_flight, jacobian
        )

    def landing_jacobian(self, policies: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Drag-free landing points and their analytic Jacobian.

        Args:
            policies: (N, 15) or (15,) policies.

        Returns:
            landing (N, 2) m, as `ForwardModel.predict`; jacobian (N, 2, 15), m per unit of each
            component (rad, rad/s, s); the t_T column is zero.
        """
        state = self._evaluate(np.atleast_2d(np.asarray(policies, float)))
        return state.landing, state.jacobian

    # -- steps -------------------------------------------------------------------------------

    @staticmethod
    def _capped(step: np.ndarray, cap: float) -> np.ndarray:
        """(n, 15) scaled steps shortened to a norm of at most `cap` each."""
        norm = np.linalg.norm(step, axis=1)
        return step * np.minimum(1.0, cap / np.maximum(norm, 1e-300))[:, None]

    def _landing_step(self, policies: np.ndarray, state: _State, target: np.ndarray) -> np.ndarray:
        """Policies after one damped least-norm step toward `target`, (n, 15): a component at a
        limit that the step pushes beyond it is frozen and the step taken again without it, so
        that the clip does not eat part of the step (`landing_steps`)."""
        return landing_steps(
            policies,
            state.jacobian,
            state.landing,
            target,
            self.width,
            self.lower,
            self.upper,
            self.damping,
            self.max_step,
        )

    def _held(self, policies: np.ndarray, step: np.ndarray) -> np.ndarray:
        """(n, 15) components at a limit that `step` pushes beyond it."""
        return ((policies <= self.lower) & (step < 0)) | ((policies >= self.upper) & (step > 0))

    def _constrained_step(
        self, policies: np.ndarray, state: _State, target: np.ndarray, residuals: _Residuals
    ) -> np.ndarray:
        """Policies after one Gauss–Newton step on Σ deficit² in the null space of the landing
        Jacobian, plus the least-norm landing correction, (n, 15).

        The landing comes first (a task-priority step): Δ = J⁺ r + P w with P = I − J⁺ J, and w
        minimises ‖G (J⁺ r + P w) − deficit‖² + μ ‖w‖² for the shortfalls' gradients G. Taking
        the correction in the same step keeps the landing near the target while the deficits
        shrink, so that every linearisation is taken near where the next step starts.
        """
        n = len(policies)
        gradient = residuals.gradient * self.width  # (R, 15): per box width
        normal = np.zeros((n, POLICY_DIM, POLICY_DIM))
        rhs = np.zeros((n, POLICY_DIM))
        np.add.at(normal, residuals.row, gradient[:, :, None] * gradient[:, None, :])
        np.add.at(rhs, residuals.row, gradient * residuals.deficit[:, None])
        scaled = state.jacobian * self.width
        residual = (target - state.landing)[..., None]  # (n, 2, 1)
        free = np.ones(policies.shape, dtype=bool)
        for _ in range(2):
            jac = scaled * free[:, None, :]
            jac_t = np.swapaxes(jac, 1, 2)
            pinv = jac_t @ np.linalg.inv(jac @ jac_t + 1e-12 * np.eye(2))  # (n, 15, 2)
            landing = (pinv @ residual)[..., 0]
            mask = free[:, :, None] & free[:, None, :]
            projector = free[:, :, None] * np.eye(POLICY_DIM) - pinv @ jac
            reduced = projector @ (normal * mask) @ projector
            scale = np.trace(reduced, axis1=1, axis2=2) / POLICY_DIM
            reduced += (1e-3 * scale + 1e-12)[:, None, None] * np.eye(POLICY_DIM)
            # G (J⁺ r) is what the landing correction already does to the deficits.
            pull = ((rhs - (normal @ landing[..., None])[..., 0]) * free)[..., None]
            away = (projector @ np.linalg.solve(reduced, projector @ pull))[..., 0]
            step = self._capped(landing + away, self.clearance_step)
            held = self._held(policies, step)
            if not (held & free).any():
                break
            free &= ~held
        return np.clip(policies + step * self.width, self.lower, self.upper)

    def _land(
        self, policies: np.ndarray, target: np.ndarray, iterations: int
    ) -> tuple[np.ndarray, _State, _State]:
        """Gauss–Newton toward `target` until within `tolerance` or after `iterations` steps.

        Returns:
            the policies (n, 15), their state, and the state they started from.
        """
        policies = policies.copy()
        state = self._evaluate(policies)
        start = state.take(np.arange(len(policies)))
        rows, sub = np.arange(len(policies)), state
        error = np.linalg.norm(state.landing - target, axis=1)
        for _ in range(iterations):
            moving = np.isfinite(error) & (error > self.tolerance)
            if not moving.any():
                break
            rows, sub = rows[moving], sub.take(moving)
            policies[rows] = self._landing_step(policies[rows], sub, target)
            sub = self._evaluate(policies[rows])
            state.put(rows, sub)
            error = np.linalg.norm(sub.landing - target, axis=1)
        return policies, state, start

    # -- the joint range ---------------------------------------------------------------------

    def jerk_limited_stop(
        self, velocities: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each joint's jerk-limited stop from (θ̇_T, θ̈ = 0), all (n, 7): its duration T, s
        (|v|/a + a/j, or 2√(|v|/j) where it never reaches full deceleration); d(½ T v)/dv, the
        derivative of the distance it covers (|v|/a + a/2j, or 1.5√(|v|/j)); and dT/dv (sign(v)
        over a, or over √(|v| j))."""
        v, a, j = np.abs(velocities), self._limits.acceleration, self._limits.jerk
        full = v >= a**2 / j
        stop = np.where(full, v / a + a / j, 2 * np.sqrt(v / j))
        distance_rate = np.where(full, v / a + a / (2 * j), 1.5 * np.sqrt(v / j))
        with np.errstate(divide="ignore", invalid="ignore"):  # v = 0: sign 0 × inf, masked
            slope = np.sign(velocities) * np.where(full, 1 / a, 1 / np.sqrt(v * j))
        return stop, distance_rate, np.where(v > 0, slope, 0.0)

    def _range(self, policies: np.ndarray, gradients: bool) -> tuple[np.ndarray, _Residuals]:
        """How far the approach's run-up, the Eq. 3 approach's interior extremum and the
        follow-through's end stay inside the joint range (`TorchRangeCheck`'s places), narrowed
        to the `fold_limits` beyond which the arm meets itself.

        ruckig reaches θ̇_T from rest with the jerk-limited profile, which takes each joint
        about ½ T v back from θ_T (T its stop time from v): the run-up. Without it the check
        passed 98.8 % of mode-seeking GPN samples refined, which ruckig then retimed 89.2 %
        of; with it the two agree (`benchmarks/gpn_feasibility.py`).

        Returns:
            (n,) the smallest slack, rad (negative: out of range), and, when `gradients`, the
            shortfalls below `range_margin` (else none).
        """
        own_stop, run_up_rate, stop_slope = self.jerk_limited_stop(policies[:, VELOCITIES])
        slack, row, deficit, gradient = range_shortfalls(
            np.ascontiguousarray(policies),
            self._start,
            own_stop,
            run_up_rate,
            stop_slope,
            self._fold_lower,
            self._fold_upper,
            self.range_margin,
            gradients,
        )
        return slack, (_Residuals(row, deficit, gradient) if gradients else _Residuals.none())

    # -- obstacles ---------------------------------------------------------------------------

    def _boxes(self, obstacles: tuple[BoxObstacle, ...]) -> _Boxes:
        if self._boxes_cache is None or self._boxes_cache[0] != obstacles:
            corners = np.array([b.aabb() for b in obstacles]).reshape(-1, 2, 3)
            low, high = corners[:, 0], corners[:, 1]
            gap = np.maximum(low - self._s0, 0.0) + np.maximum(self._s0 - high, 0.0)
            boxes = _Boxes(
                np.array([b.center for b in obstacles], float).reshape(-1, 3),
                np.array([b.rotation() for b in obstacles]).reshape(-1, 3, 3),
                np.array([b.half_extents for b in obstacles], float).reshape(-1, 3),
                low,
                high,
                np.flatnonzero(np.linalg.norm(gap, axis=1) <= self._reach + self.margin),
            )
            self._boxes_cache = (obstacles, boxes)
        return self._boxes_cache[1]

    def _flight_point_gradient(
        self, state: _State, rows: np.ndarray, fraction: np.ndarray
    ) -> np.ndarray:
        """(R, 3, 15) derivative of the ball centre at `fraction` (R,) of the flight time."""
        t = state.flight[rows] * fraction
        # P = p + v σT + ½ g⃗ (σT)², so dP = dp + σT dv + σ (v + g⃗ σT) dT.
        along = state.velocity[rows] + np.array([0.0, 0.0, -self.gravity]) * t[:, None]
        return (
            state.d_position[rows]
            + t[:, None, None] * state.d_velocity[rows]
            + (fraction[:, None] * along)[:, :, None] * state.d_flight[rows][:, None, :]
        )

    def _ball_clearance(
        self, state: _State, boxes: _Boxes, gradients: bool
    ) -> tuple[np.ndarray, _Residuals]:
        """Clearance of each flight polyline from the boxes, by the segment–box separating-axis
        test, less the ball radius.

        Returns:
            (n,) the smallest clearance per candidate, m (+inf far from every box), and, when
            `gradients`, the shortfalls below `margin` (else none).
        """
        t = state.flight[:, None, None] * self._fractions[:, None]  # (n, K + 1, 1)
        gravity = np.array([0.0, 0.0, -0.5 * self.gravity])
        points = state.position[:, None] + state.velocity[:, None] * t + gravity * t**2
        clearance = np.full(len(points), np.inf)
        reach = self.ball_radius + self.margin
        low, high = points.min(axis=1) - reach, points.max(axis=1) + reach
        near = ((low[:, None] <= boxes.high) & (high[:, None] >= boxes.low)).all(axis=-1)
        row, box = np.nonzero(near)  # (M,) candidate and box of each pair worth a look
        if not len(row):
            return clearance, _Residuals.none()
        rotation, half = boxes.rotation[box], boxes.half[box]  # (M, 3, 3), (M, 3)
        local = np.einsum("mkj,mji->mki", points[row] - boxes.center[box, None], rotation)
        middle = 0.5 * (local[:, 1:] + local[:, :-1])  # (M, K, 3), box frame
        half_chord = 0.5 * (local[:, 1:] - local[:, :-1])
        # Face normal e_i: the separation is |m_i| − |e_i| − h_i.
        faces = np.abs(middle) - np.abs(half_chord) - half[:, None, :]
        # Axis n_i ∝ e_i × e, ⊥ the chord: the separation is |n·m| − Σ_j h_j |n_j|.
        ex, ey, ez = half_chord[..., 0], half_chord[..., 1], half_chord[..., 2]
        zero = np.zeros_like(ex)
        normals = np.stack(
            [
                np.stack([zero, -ez, ey], axis=-1),
                np.stack([ez, zero, -ex], axis=-1),
                np.stack([-ey, ex, zero], axis=-1),
            ],
            axis=2,
        )  # (M, K, 3, 3): axis i, component
        length = np.linalg.norm(normals, axis=-1)
        usable = length > _PARALLEL * np.linalg.norm(half_chord, axis=-1)[..., None]
        normals = normals / np.where(usable, length, 1.0)[..., None]
        edges = np.abs(np.einsum("mkai,mki->mka", normals, middle)) - np.einsum(
            "mkai,mi->mka", np.abs(normals), half
        )
        separation = np.concatenate([faces, np.where(usable, edges, -np.inf)], axis=-1)
        axis = separation.argmax(axis=-1)  # (M, K) the best separating axis per chord
        per_chord = np.take_along_axis(separation, axis[..., None], axis=-1)[..., 0]
        chord = per_chord.argmin(axis=1)  # (M,) the chord nearest the box
        pick = np.arange(len(row))
        pair = per_chord[pick, chord] - self.ball_radius
        np.minimum.at(clearance, row, pair)
        if not gradients:
            return clearance, _Residuals.none()
        short = pair < self.margin
        row, pick, chord, best = row[short], pick[short], chord[short], axis[short, chord[short]]
        face = best < 3
        unit = np.where(
            face[:, None],
            np.eye(3)[np.minimum(best, 2)],
            normals[pick, chord, np.maximum(best - 3, 0)],
        )  # (R, 3) the separating axis in the box frame
        side = np.sign(np.einsum("ri,ri->r", unit, middle[pick, chord]))
        spread = np.where(face, np.sign(np.einsum("ri,ri->r", unit, half_chord[pick, chord])), 0.0)
        world = np.einsum("rij,rj->ri", rotation[pick], unit)
        # separation = side n·m − spread n·e − ..., with m = (A + B)/2 and e = (B − A)/2.
        d_start = 0.5 * (side + spread)[:, None] * world
        d_end = 0.5 * (side - spread)[:, None] * world
        gradient = np.einsum(
            "ri,rij->rj", d_start, self._flight_point_gradient(state, row, self._fractions[chord])
        ) + np.einsum(
            "ri,rij->rj", d_end, self._flight_point_gradient(state, row, self._fractions[chord + 1])
        )
        return clearance, _Residuals(row, self.margin - pair[short], gradient)

    def _lift(
        self, policies: np.ndarray, state: _State, target: np.ndarray, boxes: _Boxes
    ) -> np.ndarray:
        """Give throws whose flight runs into a box the nearest arc to `target` that clears it.

        For each candidate whose ball flight (the polyline of `_ball_clearance`) comes closer
        than `margin` to a box, the flight times `LIFT_FACTORS` × its own are tried in order:
        the release point p stays, the velocity becomes v*(t) (drag-free onto the target), and
        the joint velocities take the least change that gives it, J Δθ̇ = v*(t) − v with J the
        (3, 7) release-velocity Jacobian and each joint weighted by its limit squared. The first
        t whose arc clears every box by `margin` with every θ̇ inside the box is taken; where
        none is inside, the clear one needing the least overshoot, clamped at the limits.
        `policies` is changed in place.

        Args:
            policies: (n, 15) candidates; state: their `_State`; target: (2,) m.

        Returns:
            (L,) indices of the lifted candidates (their state is stale: re-evaluate them).
        """
        clearance, _ = self._ball_clearance(state, boxes, False)
        blocked = np.flatnonzero(clearance < self.margin)
        if not len(blocked):
            return blocked
        factors = np.asarray(LIFT_FACTORS)
        count, tries = len(blocked), len(factors)
        position = state.position[blocked]  # (L, 3)
        velocity = state.velocity[blocked]
        height = np.maximum(position[:, 2] - self.ball_radius, 1e-3)
        flight = state.flight[blocked, None] * factors  # (L, F)
        goal = np.concatenate(
            [
                (target - position[:, None, :2]) / flight[..., None],
                (self.gravity * flight / 2 - height[:, None] / flight)[..., None],
            ],
            axis=-1,
        )  # (L, F, 3)
        # Without gradients `_ball_clearance` reads only the release position, velocity and
        # flight time: the derivative fields of these repeated states are left as they were.
        arcs = replace(
            state.take(np.repeat(blocked, tries)),
            velocity=goal.reshape(-1, 3),
            flight=flight.reshape(-1),
        )
        clear = (self._ball_clearance(arcs, boxes, False)[0] >= self.margin).reshape(count, tries)
        jacobian = state.d_velocity[blocked][:, :, VELOCITIES]  # (L, 3, 7): v = J θ̇
        low, high = self.lower[VELOCITIES], self.upper[VELOCITIES]
        start = policies[blocked][:, VELOCITIES]
        rate = start[:, None] + self._velocity_change(
            jacobian[:, None], goal - velocity[:, None], np.ones((count, tries, 7))
        )  # (L, F, 7)
        overshoot = np.maximum(rate / high, rate / low).max(axis=-1)  # ≤ 1: inside the box
        inside = clear & (overshoot <= 1.0)
        first = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
        fallback = np.where(clear, overshoot, np.inf).argmin(axis=1)
        choice = np.where(first >= 0, first, fallback)
        chosen = clear[np.arange(count), choice]
        rows, goal = blocked[chosen], goal[np.arange(count), choice][chosen]
        jacobian, rate = jacobian[chosen], start[chosen]
        # Joints the arc needs past their limit are held there and the others make up the rest.
        free = np.ones_like(rate)
        for _ in range(3):
            residual = goal - (jacobian @ rate[..., None])[..., 0]
            rate = rate + self._velocity_change(jacobian, residual, free)
            free = free * ((rate > low) & (rate < high))
            rate = np.clip(rate, low, high)
        policies[rows, VELOCITIES] = rate
        return rows

    def _velocity_change(
        self, jacobian: np.ndarray, residual: np.ndarray, free: np.ndarray
    ) -> np.ndarray:
        """(..., 7) least change of the joint velocities, each weighted by its limit squared (a
        joint with `free` 0 held), that changes J θ̇ by `residual` (..., 3); J (..., 3, 7)."""
        limit = np.maximum(np.abs(self.lower[VELOCITIES]), np.abs(self.upper[VELOCITIES]))
        weighted = jacobian * (free * limit**2)[..., None, :]  # J W
        gram = weighted @ np.swapaxes(jacobian, -1, -2) + 1e-9 * np.eye(3)
        return (np.swapaxes(weighted, -1, -2) @ np.linalg.solve(gram, residual[..., None]))[..., 0]

    def _arm_places(self, policies: np.ndarray) -> _ArmPlaces:
        """The arm's spheres at the places of the Eq. 3 cubic, the run-up and the
        follow-through."""
        n = len(policies)
        theta, rate = policies[:, POSITIONS], policies[:, VELOCITIES]
        t_T = policies[:, RELEASE_TIME]
        own_stop, run_up_rate, _ = self.jerk_limited_stop(rate)
        # Each place is θ_0 + A (θ_T − θ_0) + B θ̇_T per joint, D its derivative by θ̇_T and
        # C θ̇_T by t_T. The run-up (ruckig's approach starts about ½ T_i θ̇_T back from θ_T,
        # T_i each joint's stop time; halfway there too) is where its path leaves the cubic's.
        cubic = np.broadcast_to(self._blend[None, :, None], (n, len(self._blend), 7))
        cubic_lead = self._lead[None, :, None] * t_T[:, None, None] * np.ones(7)
        follow = np.array(_FOLLOW_THROUGH)[None, :, None] * own_stop.max(axis=1)[:, None, None]
        follow = np.broadcast_to(follow, (n, len(_FOLLOW_THROUGH), 7))
        back = np.array(_RUN_UP)[None, :, None]
        ones = np.ones((n, len(_FOLLOW_THROUGH) + len(_RUN_UP), 7))
        A = np.concatenate([cubic, ones], axis=1)
        B = np.concatenate([cubic_lead, follow, -back * own_stop[:, None]], axis=1)
        D = np.concatenate([cubic_lead, follow, -2 * back * run_up_rate[:, None]], axis=1)
        C = np.concatenate(
            [
                np.broadcast_to(self._lead, (n, len(self._blend))),
                np.zeros((n, len(_FOLLOW_THROUGH) + len(_RUN_UP))),
            ],
            axis=1,
        )
        q = self._start + A * (theta - self._start)[:, None] + B * rate[:, None]
        frames = self._links.joint_frames(q.reshape(-1, 7))  # (M = n·places, 7, 4, 4)
        # Sphere centres in homogeneous coordinates through their joints' frames. (One BLAS
        # product over all frames is faster alone but stalls for ms when the cores are busy.)
        centers = np.einsum(
            "msij,sj->msi", frames[:, self._sphere_driver, :3], self._sphere_homogeneous
        )  # (M, S, 3)
        return _ArmPlaces(A, D, C, rate, frames, centers)

    def _sphere_gradient(
        self, arm: _ArmPlaces, config: np.ndarray, sphere: np.ndarray, world: np.ndarray
    ) -> np.ndarray:
        """(R, 15) derivative of a distance by the policy, for spheres `sphere` (R,) at places
        `config` (R,) (as row · places + place) whose distances change by `world` (R, 3) per
        metre the sphere's centre moves."""
        row, place = np.divmod(config, arm.places)
        # d centre / d θ_j = a_j × (c − o_j) for the joints up to the sphere's driver.
        f = arm.frames[config]  # (R, 7, 4, 4)
        axes = np.einsum("rkij,kj->rki", f[:, :, :3, :3], self._link_axes)
        d_center = _cross(axes, arm.centers[config, sphere][:, None, :] - f[:, :, :3, 3])
        moved = np.arange(7) <= self._sphere_driver[sphere][:, None]  # (R, 7)
        d_q = np.einsum("ri,rji->rj", world, d_center) * moved  # (R, 7) by θ at that place
        gradient = np.zeros((len(row), POLICY_DIM))
        gradient[:, POSITIONS] = arm.blend[row, place] * d_q
        gradient[:, VELOCITIES] = arm.lead_rate[row, place] * d_q
        gradient[:, RELEASE_TIME] = arm.lead_time[row, place] * np.einsum(
            "rj,rj->r", d_q, arm.rate[row]
        )
        return gradient

    def _arm_clearance(
        self, arm: _ArmPlaces, boxes: _Boxes, gradients: bool
    ) -> tuple[np.ndarray, _Residuals]:
        """Clearance of the arm's spheres, along the Eq. 3 cubic, the run-up and the
        follow-through, from the boxes within the arm's reach.

        Returns:
            (n,) the smallest clearance per candidate, m (+inf with no box near), and, when
            `gradients`, the shortfalls below `margin` (else none).
        """
        clearance = np.full(len(arm.rate), np.inf)
        reachable = boxes.reachable
        if not len(reachable):
            return clearance, _Residuals.none()
        centers = arm.centers
        # Only (place, box) pairs whose bounding boxes meet are measured sphere by sphere.
        reach = self._sphere_radius.max() + self.margin
        low, high = centers.min(axis=1) - reach, centers.max(axis=1) + reach
        near = (
            (low[:, None] <= boxes.high[reachable]) & (high[:, None] >= boxes.low[reachable])
        ).all(axis=-1)
        config, column = np.nonzero(near)
        if not len(config):
            return clearance, _Residuals.none()
        box = reachable[column]
        local = (centers[config] - boxes.center[box, None]) @ boxes.rotation[box]  # (P, S, 3)
        excess = np.abs(local) - boxes.half[box, None]
        outside = np.maximum(excess, 0.0)
        distance = (
            np.sqrt(np.einsum("psi,psi->ps", outside, outside))
            + np.minimum(excess.max(axis=-1), 0.0)
            - self._sphere_radius
        )  # (P, S)
        sphere = distance.argmin(axis=1)
        pair = distance[np.arange(len(config)), sphere]
        row = config // arm.places
        np.minimum.at(clearance, row, pair)
        if not gradients:
            return clearance, _Residuals.none()
        # One shortfall per (candidate, box): its nearest place.
        order = np.lexsort((pair, column, row))
        first = np.ones(len(order), dtype=bool)
        first[1:] = (np.diff(row[order]) != 0) | (np.diff(column[order]) != 0)
        pick = order[first]
        pick = pick[pair[pick] < self.margin]
        sphere, box = sphere[pick], box[pick]
        over = np.maximum(excess[pick, sphere], 0.0)
        norm = np.linalg.norm(over, axis=-1)
        direction = np.where(
            (norm > 0)[:, None],
            over / np.maximum(norm, 1e-300)[:, None],
            np.eye(3)[excess[pick, sphere].argmax(axis=-1)],
        ) * np.sign(local[pick, sphere])
        world = np.einsum("rij,rj->ri", boxes.rotation[box], direction)  # d distance / d centre
        gradient = self._sphere_gradient(arm, config[pick], sphere, world)
        return clearance, _Residuals(row[pick], self.margin - pair[pick], gradient)

    def _body_clearance(
        self, arm: _ArmPlaces, state: _State, gradients: bool
    ) -> tuple[np.ndarray, _Residuals]:
        """Clearance of the arm's spheres (at their places) and of the ball's flight from the
        robot's own hulls: the largest supporting-plane distance, less the radius (`_Hull`).

        Returns:
            (n,) the smallest clearance per candidate, m, and, when `gradients`, the shortfalls
            below `body_margin`: per (candidate, hull) one for the arm and one for the ball.
            A sphere whose joint's bounding sphere (`_group_radius`) is farther than
            `body_margin` from a hull's box is given that distance, a lower bound of its own.
        """
        n, places = len(arm.rate), arm.places
        clearance = np.full(n, np.inf)
        t = state.flight[:, None, None] * self._body_fractions[:, None]  # (n, F, 1)
        gravity = np.array([0.0, 0.0, -0.5 * self.gravity])
        points = state.position[:, None] + state.velocity[:, None] * t + gravity * t**2
        group_centers = np.einsum(
            "mgij,gj->mgi", arm.frames[:, :, :3], self._group_homogeneous
        )  # (M, 7, 3): the bounding sphere of each joint's spheres
        spheres = len(self._sphere_radius)
        parts = []
        for hull in self._body:
            # Arm: (M, S) distance of each sphere it may not touch, at each place; a sphere
            # whose joint's bounding sphere is beyond `body_margin` from the hull's box is
            # measured by that (a lower bound of its own distance, and not short).
            by_group = hull.box_distance(group_centers, self._group_radius)  # (M, 7)
            distance = np.where(hull.arm, by_group[:, self._sphere_driver], np.inf)
            face = np.full(distance.shape, -1)
            config, sphere = np.nonzero(
                (by_group < self.body_margin)[:, self._sphere_driver] & hull.arm
            )
            distance[config, sphere], face[config, sphere] = hull.plane_distance(
                arm.centers[config, sphere], self._sphere_radius[sphere]
            )
            distance = distance.reshape(n, -1)  # (n, P·S)
            worst = distance.argmin(axis=1)
            arm_pair = distance[np.arange(n), worst]
            # Ball: (n, F) distance of each point of its flight.
            ball_distance, flight_face = hull.distance(points, self.ball_radius, self.body_margin)
            point = ball_distance.argmin(axis=1)
            ball_pair = ball_distance[np.arange(n), point]
            clearance = np.minimum(clearance, np.minimum(arm_pair, ball_pair))
            if not gradients:
                continue
            # Short of `body_margin` (< `near`): measured by a plane, whose normal is the
            # distance's gradient by the centre.
            row = np.flatnonzero(arm_pair < self.body_margin)
            place, sphere = np.divmod(worst[row], spheres)
            config = row * places + place
            normal = hull.normals[face[config, sphere]]  # (R, 3)
            gradient = self._sphere_gradient(arm, config, sphere, normal)
            parts.append(_Residuals(row, self.body_margin - arm_pair[row], gradient))
            row = np.flatnonzero(ball_pair < self.body_margin)
            normal = hull.normals[flight_face[row, point[row]]]
            d_point = self._flight_point_gradient(state, row, self._body_fractions[point[row]])
            gradient = np.einsum("ri,rij->rj", normal, d_point)
            parts.append(_Residuals(row, self.body_margin - ball_pair[row], gradient))
        return clearance, _Residuals.join(parts) if parts else _Residuals.none()

    def _clearance(
        self, policies: np.ndarray, state: _State, boxes: _Boxes | None, gradients: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, _Residuals]:
        """Clearance from the known boxes (n,) m, from the robot's own hulls (n,) m, the range
        slack (n,) rad, and the shortfalls when `gradients`."""
        slack, residuals = self._range(policies, gradients)
        if boxes is None and not self._body:
            clear = np.full(len(policies), np.inf)
            return clear, clear, slack, residuals
        arm = self._arm_places(policies)
        if self._body:
            body, body_short = self._body_clearance(arm, state, gradients)
        else:
            body, body_short = np.full(len(policies), np.inf), _Residuals.none()
        if boxes is None:
            clear = np.full(len(policies), np.inf)
            return clear, body, slack, _Residuals.join([residuals, body_short])
        ball, ball_short = self._ball_clearance(state, boxes, gradients)
        arm_boxes, arm_short = self._arm_clearance(arm, boxes, gradients)
        return (
            np.minimum(ball, arm_boxes),
            body,
            slack,
            _Residuals.join([residuals, body_short, ball_short, arm_short]),
        )

    def _short(self, clearance: np.ndarray, body: np.ndarray, slack: np.ndarray) -> np.ndarray:
        """(n,) whether a candidate falls short of a margin the null-space steps aim for."""
        return (clearance < self.margin) | (body < self.body_margin) | (slack < self.range_margin)

    def _steer(
        self, refined: np.ndarray, state: _State, target: np.ndarray, boxes: _Boxes | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The null-space steps toward the margins, then the landing steps on what moved;
        `refined` and `state` are changed in place.

        Returns:
            (n,) clearance from the boxes, m, (n,) from the robot's own hulls, m, and (n,) the
            range slack, rad, as `_clearance`, after the steps.
        """
        clearance, body, slack, residuals = self._clearance(
            refined, state, boxes, self.clearance_iterations > 0
        )
        short = self._short(clearance, body, slack)
        rows, sub = np.arange(len(refined)), state
        moved = np.flatnonzero(short) if self.clearance_iterations else rows[:0]
        for iteration in range(self.clearance_iterations):
            if not short.any():
                break
            rows, sub, residuals = rows[short], sub.take(short), residuals.of(short)
            refined[rows] = self._constrained_step(refined[rows], sub, target, residuals)
            if iteration + 1 == self.clearance_iterations:
                break  # the moved rows are checked again after the landing correction
            sub = self._evaluate(refined[rows])
            clear, own, room, residuals = self._clearance(refined[rows], sub, boxes, True)
            clearance[rows], body[rows], slack[rows] = clear, own, room
            short = self._short(clear, own, room)
        if len(moved):
            # What the constrained steps left off the target goes back on.
            again, sub, _ = self._land(refined[moved], target, self.iterations)
            refined[moved] = again
            state.put(moved, sub)
            clearance[moved], body[moved], slack[moved], _ = self._clearance(
                again, sub, boxes, False
            )
        return clearance, body, slack

    def clearance(
        self, policies: np.ndarray, obstacles: tuple[BoxObstacle, ...] | list[BoxObstacle]
    ) -> np.ndarray:
        """The proxy clearance of policies from known boxes (see `Refinement.clearance`).

        Args:
            policies: (N, 15) or (15,) policies.
            obstacles: the known boxes.

        Returns:
            (N,) m; +inf without obstacles.
        """
        policies = np.atleast_2d(np.asarray(policies, float))
        if not obstacles:
            return np.full(len(policies), np.inf)
        state = self._evaluate(policies)
        return self._clearance(policies, state, self._boxes(tuple(obstacles)), False)[0]

    def body_clearance(self, policies: np.ndarray) -> np.ndarray:
        """The proxy clearance of policies from the robot's own torso and pedestal (see
        `Refinement.body_clearance`).

        Args:
            policies: (N, 15) or (15,) policies.

        Returns:
            (N,) m; +inf when the refiner does not `avoid_body`.
        """
        policies = np.atleast_2d(np.asarray(policies, float))
        if not self._body:
            return np.full(len(policies), np.inf)
        state = self._evaluate(policies)
        return self._body_clearance(self._arm_places(policies), state, False)[0]

    def feasibility_shortfall(self, policies: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """How far policies fall short of the range and body margins, with its gradient: the
        penalty a generator can be trained on to keep its throws retimable and off the robot's
        own torso and pedestal (`GPNConfig.feasibility_weight`).

        The penalty is Σ deficit over the shortfalls the null-space steps reduce: each joint's
        run-up, approach extremum and follow-through end within `range_margin` of its range,
        and the worst sphere and flight point per hull within `body_margin` of it (rad and m
        added, as the steps weigh them). It is 0 for a policy clear of both margins.

        Args:
            policies: (N, 15) policies (rad, rad/s, s).

        Returns:
            (N,) the penalty, and (N, 15) its gradient by the policy components.
        """
        policies = np.atleast_2d(np.asarray(policies, float))
        state = self._evaluate(policies)
        _, _, _, shortfalls = self._clearance(policies, state, None, True)
        penalty = np.zeros(len(policies))
        gradient = np.zeros(policies.shape)
        np.add.at(penalty, shortfalls.row, shortfalls.deficit)
        # A deficit is the margin less a clearance, so it falls as the clearance grows.
        np.add.at(gradient, shortfalls.row, -shortfalls.gradient)
        return penalty, gradient

    # -- the whole ---------------------------------------------------------------------------

    def refine(
        self,
        policies: np.ndarray,
        target: np.ndarray,
        obstacles: tuple[BoxObstacle, ...] | list[BoxObstacle] = (),
    ) -> Refinement:
        """Refine candidates toward `target`, into range and away from `obstacles`.

        Args:
            policies: (N, 15) candidates (rad, rad/s, s), e.g. a sampler's for one condition.
            target: (2,) where they should land, m.
            obstacles: the known boxes.

        Returns:
            `Refinement`, row for row. A candidate comes back as it came, clipped into the box,
            where its refinement would be non-finite, land farther from its touchdown point than it
            started (beyond `tolerance`), or leave the joint range, touch a box or touch the
            robot's own body by the proxies where the start did not.

        Raises:
            ValueError: policies not of shape (N, 15) or target not of shape (2,).
        """
        start = np.asarray(policies, float)
        target = np.asarray(target, float)
        if start.ndim != 2 or start.shape[1] != POLICY_DIM or target.shape != (2,):
            raise ValueError(
                f"policies must be (N, {POLICY_DIM}) and target (2,), got {start.shape} and "
                f"{target.shape}"
            )
        boxes = self._boxes(tuple(obstacles)) if obstacles else None
        point = self.touchdown_points.aim(target)
        clipped = np.clip(start, self.lower, self.upper)
        refined, state, initial = self._land(clipped, point, self.iterations)
        start_off = np.linalg.norm(initial.landing - point, axis=1)
        clearance, body, slack = self._steer(refined, state, point, boxes)
        if boxes is not None and self.lift_rounds:
            # Flights the null-space steps left in a box: over it by a higher arc, then the
            # same steps again; taken where that ends clearer.
            blocked = np.flatnonzero(self._ball_clearance(state, boxes, False)[0] < 0)
            if len(blocked):
                lifted, sub = refined[blocked], state.take(blocked)
                moved = np.zeros(len(blocked), dtype=bool)
                for _ in range(self.lift_rounds):
                    rows = self._lift(lifted, sub, point, boxes)
                    if not len(rows):
                        break
                    moved[rows] = True
                    again, part, _ = self._land(lifted[rows], point, self.iterations)
                    lifted[rows] = again
                    sub.put(rows, part)
                clear, own, room = self._steer(lifted, sub, point, boxes)
                # Kept where it ends clearer, no farther off the touchdown point (beyond the
                # tolerance) and in range wherever it was before.
                before_off = np.linalg.norm(state.landing[blocked] - point, axis=1)
                after_off = np.linalg.norm(sub.landing - point, axis=1)
                better = (
                    moved
                    & (np.minimum(clear, own) > np.minimum(clearance, body)[blocked])
                    & (after_off <= np.maximum(before_off, self.tolerance))
                    & ((room >= 0) | (slack[blocked] < 0))
                )
                rows = blocked[better]
                refined[rows] = lifted[better]
                state.put(rows, sub.take(better))
                clearance[rows], body[rows], slack[rows] = clear[better], own[better], room[better]
        off = np.linalg.norm(state.landing - point, axis=1)
        bad = ~np.isfinite(refined).all(axis=1) | ~(off <= np.maximum(start_off, self.tolerance))
        check = np.flatnonzero(bad | (slack < 0) | (clearance < 0) | (body < 0))
        if len(check):
            before = initial.take(check)
            clear, own, room, _ = self._clearance(clipped[check], before, boxes, False)
            # Back to the start where refining lost what the start had: finite, on the target
            # as near, in range or clear by the proxies.
            revert = (
                bad[check]
                | ((slack[check] < 0) & (room >= 0))
                | ((clearance[check] < 0) & (clear >= 0))
                | ((body[check] < 0) & (own >= 0))
            )
            rows = check[revert]
            refined[rows] = clipped[rows]
            state.put(rows, before.take(revert))
            clearance[rows], body[rows], slack[rows] = clear[revert], own[revert], room[revert]
        change = np.sqrt(np.mean(((refined - start) / self.width) ** 2, axis=1))
        return Refinement(
            refined,
            state.landing.copy(),
            np.linalg.norm(state.landing - target, axis=1),
            np.linalg.norm(initial.landing - target, axis=1),
            point,
            clearance,
            body,
            slack >= 0,
            change,
        )
