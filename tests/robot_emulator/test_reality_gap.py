"""The emulator's reality gap: off changes nothing; each effect moves the landing as its model
and magnitude say; seeded; refused when misconfigured."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import replace

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.drivers.configs import ConfigError, config_from_dict, load_config
from gpn_hil.hil.stack import wait_for
from gpn_hil.motion.trajectory import JointTrajectory, throw_trajectory
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.ballistics import flight_to_floor
from gpn_hil.throw.forward_model import ForwardModel
from robot_emulator.driver import EmulatorDriver, EmulatorDriverConfig
from robot_emulator.reality_gap import RealityGap
from robot_emulator.world import ArmRun, BaxterEmulator, EmulatorConfig, ThrowResult

# Shipped repertoire throws released at 3–3.3 m/s that touch nothing but the floor.
THROWS = (0, 1, 4)
SEED = 4
BAXTER = RealityGap.preset("baxter", seed=SEED)
# What the first-order models below leave out (the emulator's arm tracks its commands to
# ~1e-3 rad, the physics step is 1 ms): the landing shifts agree with them to this, m.
SHIFT_TOLERANCE = 0.005

Throw = tuple[JointTrajectory, float]


@pytest.fixture(scope="module")
def policies() -> np.ndarray:
    with np.load(shipped.REPERTOIRE) as data:
        return data["policies"][list(THROWS)]


@pytest.fixture(scope="module")
def throws(policies: np.ndarray, model: BaxterModel) -> list[Throw]:
    return [throw_trajectory(policy, model) for policy in policies]


@pytest.fixture(scope="module")
def ideal(emulator: BaxterEmulator, throws: list[Throw]) -> list[ThrowResult]:
    return [emulator.execute(*throw) for throw in throws]


def _replay(gap: RealityGap, throws: list[Throw], model: BaxterModel, rounds: int = 1) -> list:
    """Every throw `rounds` times in one session of `gap` (throw k draws the session's k-th)."""
    with BaxterEmulator(EmulatorConfig(reality_gap=gap), model) as emulator:
        return [emulator.execute(*throw) for _ in range(rounds) for throw in throws]


def _shift(result: ThrowResult, ideal: ThrowResult) -> np.ndarray:
    assert result.landed_on == "floor"
    return result.landing_point - ideal.landing_point


def _commanded_policy(throw: Throw, t: float) -> np.ndarray:
    """(15,) the commanded state at `t` as a policy (θ, θ̇, t), for the forward model."""
    q, qd = throw[0].interpolate(np.array([t]))
    return np.concatenate([q[0], qd[0], [t]])


def test_off_by_default_leaves_every_throw_as_without_a_gap(
    model: BaxterModel, throws: list[Throw], ideal: list[ThrowResult]
) -> None:
    assert EmulatorConfig().reality_gap == RealityGap.off()
    assert EmulatorDriverConfig().reality_gap == RealityGap.off()
    assert config_from_dict(EmulatorDriverConfig, {"reality_gap": False}).reality_gap == (
        RealityGap.off()
    )
    # Magnitudes and seed set but not enabled: still the ideal world, bit for bit.
    disabled = replace(BAXTER, enabled=False)
    for result, before in zip(_replay(disabled, throws, model), ideal, strict=True):
        assert np.array_equal(result.ball_positions, before.ball_positions)
        assert np.array_equal(result.arm_positions, before.arm_positions)
        assert np.array_equal(result.landing_point, before.landing_point)
        assert result.release_time == before.release_time


def test_release_lag_is_the_configured_delay_and_jitter(
    model: BaxterModel, throws: list[Throw], ideal: list[ThrowResult], forward: ForwardModel
) -> None:
    gap = RealityGap.only(seed=SEED, release_delay_s=0.010, release_jitter_s=0.005)
    session = gap.session()
    results = _replay(gap, throws, model, rounds=2)
    dt = 1.0 / EmulatorConfig().physics_hz
    for result, throw, before in zip(results, throws * 2, ideal * 2, strict=True):
        lag = session.next_throw().release_lag_s
        # Both instants are rounded to the physics step.
        assert abs(result.release_time - before.release_time - lag) <= dt + 1e-9
        # Released later on its path: it lands where a release at that commanded state does.
        predicted = forward.predict(_commanded_policy(throw, result.release_time), False).landing
        at_t = forward.predict(_commanded_policy(throw, before.release_time), False).landing
        assert np.linalg.norm(_shift(result, before) - (predicted - at_t)[0]) < SHIFT_TOLERANCE
    # The lags are N(delay, jitter) clipped at 0: their statistics over many throws.
    lags = np.array([session.next_throw().release_lag_s for _ in range(4000)])
    assert lags.min() >= 0.0
    assert abs(lags.mean() - gap.release_delay_s) < 4 * gap.release_jitter_s / np.sqrt(len(lags))
    assert abs(lags.std() / gap.release_jitter_s - 1.0) < 0.1


def test_joint_velocity_error_at_release_is_gain_error_plus_noise(
    model: BaxterModel,
    throws: list[Throw],
    ideal: list[ThrowResult],
    policies: np.ndarray,
    forward: ForwardModel,
) -> None:
    gap = RealityGap.only(seed=SEED, velocity_gain_sd=0.02, velocity_noise_rad_s=0.02)
    session = gap.session()
    assert session.velocity_gain is not None
    for result, throw, before, policy in zip(
        _replay(gap, throws, model), throws, ideal, policies, strict=True
    ):
        commanded = throw[0].interpolate(np.array([throw[1]]))[1][0]
        error = session.release_velocity_error(session.next_throw(), commanded)
        k = int(np.searchsorted(result.arm_times, result.release_time - 1e-9))
        measured = result.arm_velocities[k] - before.arm_velocities[k]
        np.testing.assert_allclose(measured, error, rtol=0.05, atol=2e-3)
        # Positions at release stay as commanded (the error is in velocity only) ...
        np.testing.assert_allclose(result.arm_positions[k], before.arm_positions[k], atol=1e-3)
        # ... so it lands where the forward model throws θ̇_T + error from θ_T.
        perturbed = policy.copy()
        perturbed[7:14] += error
        predicted = forward.predict(perturbed, False).landing - forward.predict(policy).landing
        assert np.linalg.norm(_shift(result, before) - predicted[0]) < SHIFT_TOLERANCE
    # The gain errors are drawn once per session, N(0, velocity_gain_sd) per joint.
    gains = np.concatenate([replace(gap, seed=s).session().velocity_gain for s in range(300)])
    assert abs(gains.std() / gap.velocity_gain_sd - 1.0) < 0.1


def test_ball_slip_changes_the_release_velocity_by_the_configured_fraction(
    model: BaxterModel, throws: list[Throw], ideal: list[ThrowResult]
) -> None:
    gap = RealityGap.only(seed=SEED, slip_sd=0.01)
    session = gap.session()
    for result, before in zip(_replay(gap, throws, model), ideal, strict=True):
        speed = np.linalg.norm(before.release_velocity)
        change = session.next_throw().slip * speed
        np.testing.assert_allclose(
            result.release_velocity - before.release_velocity, change, atol=1e-9
        )
        vacuum = [
            flight_to_floor(before.release_position, v, model.ball_radius)[0][0]
            for v in (before.release_velocity, before.release_velocity + change)
        ]
        assert np.linalg.norm(_shift(result, before) - (vacuum[1] - vacuum[0])) < 2e-3


def test_drag_shortens_the_range_as_quadratic_drag_does(
    model: BaxterModel, throws: list[Throw], ideal: list[ThrowResult]
) -> None:
    k = model.config.ball.drag_constant()
    results = _replay(RealityGap.only(drag=True), throws, model)
    for result, before in zip(results, ideal, strict=True):
        assert np.array_equal(result.release_velocity, before.release_velocity)
        flown = np.linalg.norm(result.landing_point - result.release_position[:2])
        assert flown < np.linalg.norm(before.landing_point - before.release_position[:2]) - 0.01
        p, v = before.release_position, before.release_velocity
        air, vacuum = (flight_to_floor(p, v, model.ball_radius, drag=d)[0][0] for d in (k, 0.0))
        assert np.linalg.norm(_shift(result, before) - (air - vacuum)) < 2e-3


def test_joint_offsets_shift_every_replay_alike(
    model: BaxterModel,
    throws: list[Throw],
    ideal: list[ThrowResult],
    policies: np.ndarray,
    forward: ForwardModel,
) -> None:
    gap = RealityGap.only(seed=SEED, joint_bias_rad=np.radians(0.5))
    bias = gap.session().joint_bias
    assert bias is not None and np.abs(bias).max() <= gap.joint_bias_rad
    results = _replay(gap, throws, model, rounds=2)
    for first, again, before, policy in zip(results[:3], results[3:], ideal, policies, strict=True):
        # Systematic: the same throw lands at the same (wrong) point every time ...
        assert np.array_equal(first.landing_point, again.landing_point)
        # ... while the joint sensors report the commanded motion, as on a miscalibrated arm.
        n = min(len(first.arm_positions), len(before.arm_positions))
        np.testing.assert_allclose(first.arm_positions[:n], before.arm_positions[:n], atol=1e-4)
        # It is where the arm really was: θ_T + offsets.
        biased = policy.copy()
        biased[:7] += bias
        predicted = forward.predict(biased, False).landing - forward.predict(policy).landing
        assert np.linalg.norm(_shift(first, before) - predicted[0]) < SHIFT_TOLERANCE
    other = _replay(replace(gap, seed=SEED + 1), throws[:1], model)[0]
    assert np.linalg.norm(other.landing_point - results[0].landing_point) > 1e-3


def test_baxter_gap_is_seeded_and_spreads_replays(
    model: BaxterModel, throws: list[Throw], ideal: list[ThrowResult]
) -> None:
    first = _replay(BAXTER, throws, model, rounds=2)
    again = _replay(BAXTER, throws, model)
    for a, b in zip(first[: len(throws)], again, strict=True):
        assert np.array_equal(a.landing_point, b.landing_point)
        assert np.array_equal(a.ball_positions, b.ball_positions)
    other = _replay(replace(BAXTER, seed=SEED + 1), throws[:1], model)[0]
    assert not np.array_equal(other.landing_point, first[0].landing_point)
    # The same throw replayed lands elsewhere each time, and off the ideal landing.
    for k, before in enumerate(ideal):
        shifts = [_shift(first[k], before), _shift(first[k + len(ideal)], before)]
        assert min(np.linalg.norm(s) for s in shifts) > 1e-3
        assert np.linalg.norm(shifts[0] - shifts[1]) > 1e-3


@pytest.mark.slow
def test_the_whole_gap_is_the_sum_of_its_effects(
    model: BaxterModel, throws: list[Throw], ideal: list[ThrowResult]
) -> None:
    # Small effects add: the whole gap's shift is the sum of each effect's alone (same seed,
    # same per-throw draws), which the tests above tie to the configured magnitudes.
    effects = [
        ("release_delay_s", "release_jitter_s"),
        ("velocity_gain_sd", "velocity_noise_rad_s"),
        ("slip_sd",),
        ("drag",),
        ("joint_bias_rad",),
    ]
    alone = [
        RealityGap.only(seed=SEED, **{name: getattr(BAXTER, name) for name in names})
        for names in effects
    ]
    whole = _replay(BAXTER, throws[:2], model)
    parts = [_replay(gap, throws[:2], model) for gap in alone]
    for k, before in enumerate(ideal[:2]):
        summed = sum(_shift(part[k], before) for part in parts)
        shift = _shift(whole[k], before)
        assert np.linalg.norm(shift - summed) < 0.1 * np.linalg.norm(shift) + SHIFT_TOLERANCE


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"seed": -1}, "seed must be a non-negative integer"),
        ({"seed": 1.5}, "seed must be a non-negative integer"),
        ({"release_delay_s": -0.01}, "release_delay_s must be a finite number"),
        ({"release_delay_s": 10.0}, "check the unit"),  # ms typed for s
        ({"joint_bias_rad": 0.5 * 57.3}, "check the unit"),  # degrees typed for rad
        ({"slip_sd": float("nan")}, "slip_sd must be a finite number"),
        ({"velocity_gain_sd": "2%"}, "velocity_gain_sd must be a number"),
        ({"drag": 1}, "drag must be true or false"),
        ({"enabled": "yes"}, "enabled must be true or false"),
        ({"jitter": 0.005}, "unknown setting"),
    ],
)
def test_bad_settings_are_refused_naming_the_field(settings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        RealityGap.from_config(settings)
    with pytest.raises(ConfigError, match=message):
        config_from_dict(EmulatorDriverConfig, {"reality_gap": settings}, "driver.json")


def test_presets_and_config_forms() -> None:
    assert RealityGap.from_config(None) == RealityGap.off()
    assert RealityGap.from_config("off") == RealityGap.off()
    assert RealityGap.from_config(True) == RealityGap.preset("baxter")
    assert RealityGap.from_config({"seed": 3}) == RealityGap.preset("baxter", seed=3)
    assert RealityGap.from_config({"enabled": False, "seed": 3}).enabled is False
    assert RealityGap.from_config(BAXTER.to_config()) == BAXTER
    with pytest.raises(ValueError, match="known: \\['baxter', 'off'\\]"):
        RealityGap.from_config("real")
    with pytest.raises(ValueError, match="a reality gap is"):
        RealityGap.from_config(3)
    with pytest.raises(ValueError, match="shorthands"):
        EmulatorConfig(drag=True, reality_gap=BAXTER)
    # The shorthands are a gap with that effect alone.
    assert EmulatorConfig(drag=True).reality_gap == RealityGap.only(drag=True)
    assert "off" in RealityGap.off().describe()
    line = BAXTER.describe()
    assert "'baxter'" in line and f"seed {SEED}" in line and "\n" not in line
    assert "'baxter'" not in replace(BAXTER, slip_sd=0.0).describe()


def test_driver_reads_the_gap_from_its_json_config_and_says_which(
    tmp_path, model: BaxterModel, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "emulator.json"
    path.write_text(json.dumps({"realtime": False, "reality_gap": "baxter"}))
    config = load_config(EmulatorDriverConfig, path)
    assert config.reality_gap == RealityGap.preset("baxter")
    path.write_text(json.dumps({"reality_gap": {"seed": 3, "drag": False}}))
    config = load_config(EmulatorDriverConfig, path)
    assert config.reality_gap == replace(RealityGap.preset("baxter", seed=3), drag=False)
    driver = EmulatorDriver(model, None, replace(config, realtime=False))
    with caplog.at_level(logging.INFO, logger="robot_emulator.driver"):
        driver.connect()
    try:
        assert [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        said = next(r.getMessage() for r in caplog.records if r.levelno == logging.WARNING)
        assert said.startswith(config.reality_gap.describe()) and "joint offsets [" in said
        assert driver.emulator is not None and driver.emulator.gap.joint_bias is not None
    finally:
        driver.close()


def test_up_refuses_a_bad_reality_gap_before_starting_anything(capsys, monkeypatch) -> None:
    import threading

    from gpn_hil.cli.main import main
    from gpn_hil.interface import lifecycle

    # `up` would take over SIGINT for the rest of the test session.
    monkeypatch.setattr(lifecycle, "stop_on_signals", threading.Event)

    assert main(["up", "--reality-gap", '{"seed": -1}']) == 2
    assert "seed must be a non-negative integer" in capsys.readouterr().err
    assert main(["up", "--reality-gap", "{not json"]) == 2
    assert "--reality-gap {not json: Expecting property name" in capsys.readouterr().err
    assert main(["up", "--backend", "baxter", "--reality-gap", "nope"]) == 2
    assert "--reality-gap nope: unknown reality gap preset 'nope'" in capsys.readouterr().err


# -- the impersonated real arms (robot_emulator.wire_robots) ------------------------------------


def test_a_velocity_error_at_release_adds_its_gripper_point_velocity_to_the_ball(
    model: BaxterModel, forward: ForwardModel
) -> None:
    """How a wire robot, which learns of the release only when the gripper command comes,
    applies the joint velocity error: as the ball's velocity change the error gives the
    gripper point (the forward model's release velocity is linear in θ̇)."""
    error = np.array([0.05, -0.03, 0.02, 0.04, -0.05, 0.03, 0.01])
    leaving = []
    with BaxterEmulator(model=model) as emulator:
        for velocity_error in (None, error):
            run = ArmRun(emulator, record=False)
            run.command(model.start_pose, np.zeros(7))
            run.step()
            run.step(release=True, velocity_error=velocity_error)
            assert not run.held
            leaving.append((np.array(run.q), np.array(emulator.ball_state[1])))
    (q, plain), (_, perturbed) = leaving
    policy = np.concatenate([q, np.zeros(7), [0.5]])
    moved = policy.copy()
    moved[7:14] = error
    expected = forward.release_state(moved)[1][0] - forward.release_state(policy)[1][0]
    np.testing.assert_allclose(perturbed - plain, expected, atol=1e-9)


def test_a_wire_robot_opens_its_gripper_the_drawn_lag_after_the_command() -> None:
    """The emulated Baxter with a 0.1 s release delay: the ball leaves no earlier than 0.1 s
    (on the emulator's clock, which its ground truth is stamped on) after the gripper command
    reached it. Only this bound is checked: how much later depends on the host's load."""
    import threading

    from gpn_hil.interface import messages
    from gpn_hil.interface.bus import open_session
    from robot_emulator.wire_robots import EmulatedBaxter

    gap = RealityGap.only(seed=0, release_delay_s=0.1)
    flying: list[float] = []

    def on_truth(sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/BallGroundTruth")
        times = np.asarray(msg.times)[np.asarray(msg.phases) == messages.BALL_FLYING]
        flying.extend(times.tolist())

    stop = threading.Event()
    with open_session() as session:
        session.declare_subscriber(messages.GROUND_TRUTH_KEY, on_truth)
        robot = EmulatedBaxter(session, reality_gap=gap)
        server = threading.Thread(target=robot.serve, args=(stop,), daemon=True)
        server.start()
        try:
            commanded = time.time()
            robot.open_gripper()
            assert wait_for(lambda: bool(flying), 30), "the ball never left"
        finally:
            stop.set()
            server.join(10)
            robot.close()
    assert flying[0] >= commanded + 0.1 - 1e-3, flying[0] - commanded


@pytest.mark.stack
def test_the_stack_runs_on_a_wire_robot_with_a_reality_gap(tmp_path) -> None:
    """planner → Baxter driver → the impersonated Baxter with the 'baxter' gap → tracker: the
    robot says which gap it runs, and the tracker sees its throws land (air drag and all).
    Whether one lands within τ is not asked: on the wire the release follows the gripper
    command's arrival, which a loaded host delays."""
    from gpn_hil.hil.operator import Operator
    from gpn_hil.hil.stack import local_stack
    from gpn_hil.interface.bus import open_session
    from gpn_hil.interface.requests import AttemptOutcome, RequestStatus

    with (
        local_stack(backend="baxter", reality_gap={"seed": 3}, log_dir=tmp_path) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        operator = Operator(session)
        try:
            result, attempts = operator.throw((1.2, -1.0), 0.05, 3, seed=0)
        finally:
            operator.close()
    landed = (AttemptOutcome.HIT, AttemptOutcome.MISS)
    assert result.status in (RequestStatus.HIT, RequestStatus.MISS), result
    assert any(a.outcome in landed for a in attempts), [(a.outcome, a.reason) for a in attempts]
    log = (tmp_path / "wire_robot.log").read_text()
    assert "reality gap 'baxter' (seed 3)" in log and "joint offsets [" in log
