"""Tracking in-process: cameras, triangulation, the emulated rig and landing estimation, all on
real pybullet throws from the shipped repertoire."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.interface.landing import LandingOutcome
from gpn_hil.learning.collect import clean_throws
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.retiming import ThrowRetimer
from gpn_hil.robot.kinematics import ArmKinematics
from tracking.cameras import ring_rig
from tracking.frames import BALL_LABEL, Marker, MocapFrame
from tracking.ground_truth import FLYING, HELD, GroundTruth
from tracking.landing import LandingEstimator, LandingSettings
from tracking.mocap import EmulatedMocap, MocapSettings
from tracking.tracker import BallTracker
from tracking.triangulation import triangulate


@pytest.fixture(scope="module")
def throws(emulator) -> list:
    with np.load(shipped.REPERTOIRE) as data:
        return clean_throws(emulator, data["policies"], 6, seed=3)


def _final(tracker: BallTracker, frames: list[MocapFrame]):
    for frame in frames:
        finals = [e for e in tracker.process(frame) if e.final]
        if finals:
            return finals[0]
    return tracker.check_timeout(frames[-1].capture_time + 10.0)


def test_projection_and_rays_are_inverse(rng) -> None:
    points = rng.uniform([-1.0, -2.0, 0.0], [2.0, 1.0, 2.0], size=(50, 3))
    for camera in ring_rig():
        pixels = camera.project(points)
        rays = camera.rays(pixels)
        toward = points - np.asarray(camera.position)
        toward /= np.linalg.norm(toward, axis=1, keepdims=True)
        front = camera.depth(points) > 0
        np.testing.assert_allclose(rays[front], toward[front], atol=1e-6)


def test_triangulation_gates_a_bad_ray() -> None:
    cameras = ring_rig()
    point = np.array([0.8, -0.5, 1.0])
    origins = np.array([c.position for c in cameras])
    directions = (point - origins) / np.linalg.norm(point - origins, axis=1, keepdims=True)
    directions[0] = np.array([0.0, 0.0, -1.0])  # a reflection somewhere else
    result = triangulate(origins, directions, gate_m=0.01)
    assert result is not None and result.rays == len(cameras) - 1
    np.testing.assert_allclose(result.position, point, atol=1e-9)
    assert triangulate(origins[:1], directions[:1]) is None


def test_a_ray_is_the_same_alone_and_in_a_batch(rng) -> None:
    # The rig undistorts a batch's frames at once; a frame's ray must not depend on the batch.
    pixels = rng.uniform([0.0, 0.0], [1280.0, 1024.0], size=(50, 2))
    for camera in ring_rig():
        alone = np.concatenate([camera.rays(pixel[None]) for pixel in pixels])
        np.testing.assert_array_equal(camera.rays(pixels), alone)


def test_ground_truth_covers_hand_flight_and_rest(model, throws) -> None:
    _, result = throws[0]
    truth = GroundTruth.from_throw(result, ArmKinematics(model))
    assert truth.phase[0] == HELD and (truth.phase == FLYING).sum() == len(result.ball_times)
    released = np.flatnonzero(truth.phase == FLYING)[0]
    # The held ball meets the recorded flight without a jump (1 ms at ≤ 3.3 m/s).
    assert np.linalg.norm(truth.ball[released] - truth.ball[released - 1]) < 0.005


def test_capturing_piece_by_piece_equals_capturing_whole(model, throws) -> None:
    _, result = throws[0]
    truth = GroundTruth.from_throw(result, ArmKinematics(model))
    settings = MocapSettings()
    with EmulatedMocap(model, settings) as whole:
        expected = whole.capture(truth)
    pieces, last = [], -np.inf
    with EmulatedMocap(model, settings) as piecewise:
        for end in np.linspace(truth.times[1], truth.times[-1], 7):
            part = GroundTruth(
                *(a[truth.times <= end] for a in (truth.times, truth.ball, truth.arm, truth.phase))
            )
            frames = piecewise.capture(part, after=last)
            last = max((f.capture_time for f in frames), default=last)
            pieces.extend(frames)
    assert [f.capture_time for f in pieces] == [f.capture_time for f in expected]
    # Noise is drawn per frame, so the pieces see exactly what the whole sees.
    for piece, whole_frame in zip(pieces, expected, strict=True):
        assert (piece.ball() is None) == (whole_frame.ball() is None)
        if piece.ball() is not None:
            np.testing.assert_array_equal(piece.ball().position, whole_frame.ball().position)


@pytest.mark.slow
@pytest.mark.parametrize(
    "settings",
    [MocapSettings(), MocapSettings(dropout=0.2, seed=5), MocapSettings(rate_hz=360.0)],
    ids=["120Hz", "120Hz-dropout20", "360Hz"],
)
def test_landing_is_estimated_within_a_centimetre(model, throws, settings) -> None:
    kinematics = ArmKinematics(model)
    errors = []
    for _, result in throws:
        with EmulatedMocap(model, settings) as mocap:
            frames = mocap.capture(GroundTruth.from_throw(result, kinematics, throw_id=1))
        event = _final(BallTracker(), frames)
        assert event.outcome == LandingOutcome.LANDED and event.observations >= 8
        errors.append(np.linalg.norm(event.point - result.landing_point))
        assert abs(event.time - result.landing_time) < 0.01
        assert 0 < event.uncertainty_m < 0.01
    assert np.median(errors) < 0.01 and max(errors) < 0.03, errors


def test_mocap_frames_are_realistic(model, throws) -> None:
    _, result = throws[1]
    truth = GroundTruth.from_throw(result, ArmKinematics(model))
    with EmulatedMocap(model, MocapSettings(bunching=0.2, seed=2)) as mocap:
        frames = mocap.capture(truth)
    measured = [(f.capture_time, f.ball()) for f in frames if f.ball() is not None]
    times = np.array([t for t, _ in measured])
    positions = np.array([m.position for _, m in measured])
    error = np.linalg.norm(positions - truth.at(times)[0], axis=1)
    assert 1e-5 < np.median(error) < 0.002  # noisy, but sub-millimetre-to-millimetre like Motive
    assert all(m.residual < 0.01 and m.rays >= 2 for _, m in measured)
    delivery = np.array([f.delivery_time for f in frames])
    assert (np.diff(delivery) >= 0).all() and (delivery > [f.capture_time for f in frames]).all()
    assert (np.diff(delivery) == 0).sum() > 10  # bunched frames arrive together


def test_a_ball_that_hits_a_wall_is_reported_blocked(model, throws) -> None:
    from robot_emulator.world import BaxterEmulator

    throw, free = throws[2]
    start, landing = free.release_position[:2], free.landing_point
    heading = landing - start
    # A tall wall across the flight, 70 % of the way from release to landing.
    center = start + 0.7 * heading
    wall = BoxObstacle(
        "wall",
        (float(center[0]), float(center[1]), 1.5),
        (0.05, 2.0, 3.0),
        yaw=float(np.arctan2(heading[1], heading[0])),
    )
    with BaxterEmulator(model=model) as emulator:
        emulator.set_obstacles([wall])
        result = emulator.execute(throw.trajectory, throw.release_time)
    assert result.landed_on == "obstacle/wall", result.landed_on
    truth = GroundTruth.from_throw(result, ArmKinematics(model), throw_id=1)
    with EmulatedMocap(model, obstacles=(wall,)) as mocap:
        frames = mocap.capture(truth)
    event = _final(BallTracker(), frames)
    assert event.outcome == LandingOutcome.BLOCKED
    assert event.height > 0.1 and np.linalg.norm(event.point - result.landing_point) < 0.03
    assert np.linalg.norm(event.point - start) < np.linalg.norm(heading)


def test_no_landing_from_too_few_points_and_timeout_says_not_observed(model, throws) -> None:
    _, result = throws[3]
    truth = GroundTruth.from_throw(result, ArmKinematics(model), throw_id=1)
    with EmulatedMocap(model) as mocap:
        frames = mocap.capture(truth)
    release = result.ball_times[0]
    # The cameras lose the ball 5 frames into its flight.
    cut = [f for f in frames if f.capture_time < release + 5 / 120]
    tracker = BallTracker()
    events = [e for f in cut for e in tracker.process(f)]
    assert not any(e.final for e in events)
    event = tracker.check_timeout(cut[-1].capture_time + 2.0)
    assert event.outcome == LandingOutcome.NOT_OBSERVED and event.final


def test_bad_frames_are_counted_and_change_nothing(model, throws) -> None:
    _, result = throws[4]
    with EmulatedMocap(model) as mocap:
        frames = mocap.capture(GroundTruth.from_throw(result, ArmKinematics(model), throw_id=1))
    reference = _final(BallTracker(), frames)
    tracker = BallTracker()
    middle = len(frames) // 2
    noisy = list(frames[:middle])
    last = frames[middle - 1]
    bad_position = Marker(1, BALL_LABEL, np.array([np.nan, 0.0, 1.0]), 0.001)
    noisy += [
        MocapFrame(last.frame_number + 1, last.capture_time + 1e-4, (bad_position,), 0.0, 1),
        MocapFrame(last.frame_number, last.capture_time + 2e-4, (), 0.0, 1),  # repeated number
        MocapFrame(last.frame_number + 2, last.capture_time - 0.5, (), 0.0, 1),  # time backwards
        MocapFrame(
            last.frame_number + 3,
            last.capture_time + 3e-4,
            (Marker(7, "wand", np.zeros(3), 0.0),),
            0.0,
            1,
        ),
    ]
    noisy += frames[middle:]
    event = _final(tracker, noisy)
    assert dict(tracker.dropped) == {
        "non-finite marker position": 1,
        "non-monotonic frame number": 1,
        "non-monotonic timestamp": 1,
        "unknown marker 'wand'": 1,
    }
    np.testing.assert_array_equal(event.point, reference.point)


def test_a_frame_stamped_a_day_ahead_does_not_blind_the_tracker(model, throws) -> None:
    """One frame a day in the future, then a whole throw on the true clock: the tracker drops
    `resync_frames` of them as going back, re-bases on the source's clock and still reports
    the throw's landing."""
    _, result = throws[4]
    with EmulatedMocap(model) as mocap:
        frames = mocap.capture(GroundTruth.from_throw(result, ArmKinematics(model), throw_id=1))
    reference = _final(BallTracker(), frames)
    tracker = BallTracker(resync_frames=24)
    future = dataclasses.replace(frames[0], frame_number=10**6, capture_time=86400.0)
    assert not tracker.process(future)
    event = _final(tracker, frames)
    assert tracker.dropped["non-monotonic frame number"] == 23
    assert tracker.dropped["clock re-synchronised"] == 1
    assert event.outcome == reference.outcome
    assert np.linalg.norm(event.point - reference.point) < 0.02


def test_impossible_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="dropout"):
        MocapSettings(dropout=1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        MocapSettings(rate_hz=0)
    with pytest.raises(ValueError, match="at least 2 cameras"):
        ring_rig(count=1)


def test_landing_estimator_ignores_a_still_ball() -> None:
    estimator = LandingEstimator()
    for k in range(200):
        assert estimator.update(k / 120, np.array([0.5, 0.2, 1.2])) is None


@pytest.mark.parametrize("noise_m", [0.0007, 0.001])
def test_a_ball_rolling_on_the_floor_is_no_flight(noise_m: float) -> None:
    # Through the Baxter wire a ball that had landed rolled on at 1 m/s (no rolling friction),
    # and far from the cameras (0.7 mm marker noise there) a parabola fitted its straight path
    # over one start window: the re-armed tracker reported it "landed" 2.5-3.3 m from where it
    # had touched down. Before the rule that a flight starts off the floor, 17 of these 20
    # rolls at 0.7 mm, and all 20 at 1 mm, gave a landing.
    settings = LandingSettings()
    for seed in range(20):
        rng = np.random.default_rng(seed)
        estimator = LandingEstimator(settings)
        for t in np.arange(0.0, 3.0, 1 / 120):
            rolling = np.array([-1.4 - 0.3 * t, 3.0 + 1.0 * t, settings.ball_radius])
            event = estimator.update(t, rolling + rng.normal(0.0, noise_m, 3))
            assert event is None or not event.final, (seed, t, event)


def test_a_slow_swing_before_a_drop_is_not_a_blocked_ball(model, emulator) -> None:
    # Repertoire throw 12901 swings slowly and lets go at 4 cm/s: for 175 ms its swing passes
    # the start-of-flight and gravity checks, then stops "in the air". Watching on shows the
    # ball still moving with the arm, so the tracker keeps looking and finds the real drop.
    with np.load(shipped.REPERTOIRE) as data:
        policy = data["policies"][12901]
    throw = ThrowRetimer(model).retime(policy)
    result = emulator.execute(throw.trajectory, throw.release_time)
    assert result.landed_on == "floor" and np.linalg.norm(result.release_velocity) < 0.1
    with EmulatedMocap(model, MocapSettings(seed=12901)) as mocap:
        frames = mocap.capture(GroundTruth.from_throw(result, ArmKinematics(model), throw_id=1))
    event = _final(BallTracker(), frames)
    assert event.outcome == LandingOutcome.LANDED
    assert np.linalg.norm(event.point - result.landing_point) < 0.01


def test_a_ball_bent_by_air_drag_is_tracked_to_its_landing(model) -> None:
    """With quadratic air drag (the reality gap's, a tennis ball), a throw's path leaves any
    one parabola by centimetres: a fit of the whole flight put later points outside its 5 mm
    gate and called the ball blocked in the air. The fit of the recent flight (`memory_s`)
    follows it to the floor, within a centimetre."""
    from robot_emulator.reality_gap import RealityGap
    from robot_emulator.world import BaxterEmulator, EmulatorConfig

    kinematics = ArmKinematics(model)
    config = EmulatorConfig(reality_gap=RealityGap.only(drag=True))
    with BaxterEmulator(config, model) as dragged, np.load(shipped.REPERTOIRE) as data:
        throws = clean_throws(dragged, data["policies"], 6, seed=3)
    recent_fit, whole_flight_fit = [], []
    for k, (_, result) in enumerate(throws):
        with EmulatedMocap(model, MocapSettings(seed=k)) as mocap:
            frames = mocap.capture(GroundTruth.from_throw(result, kinematics, throw_id=1))
        recent_fit.append(_final(BallTracker(), frames))
        whole_flight = LandingSettings(memory_s=None)
        whole_flight_fit.append(_final(BallTracker(whole_flight), frames).outcome)
    assert whole_flight_fit.count(LandingOutcome.LANDED) < len(throws)  # what it fixes
    for event, (_, result) in zip(recent_fit, throws, strict=True):
        assert event.outcome == LandingOutcome.LANDED, event
        assert np.linalg.norm(event.point - result.landing_point) < 0.01
