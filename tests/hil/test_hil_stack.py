"""The whole stack as real processes on loopback zenoh: router, arm driver (emulator), tracker,
planner. A retry-until-hit round trip around a wall, bad requests, and a driver killed
mid-throw."""

from __future__ import annotations

import contextlib
import functools
import json
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.cli.demo import WALL
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.planner_daemon import load_live_sampler
from gpn_hil.hil.stack import (
    DaemonError,
    free_port,
    local_stack,
    running,
    wait_for,
    wait_until_matched,
)
from gpn_hil.interface import messages
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.requests import AttemptOutcome, RequestStatus
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import ObstacleMap
from gpn_hil.planning.planner import CandidatePlanner, Plan, RetryLoop
from gpn_hil.robot.baxter import BaxterModel

pytestmark = pytest.mark.stack

BEHIND_THE_WALL = (1.2, -1.0)


@pytest.fixture(scope="module")
def stack_logs(tmp_path_factory) -> Path:
    """Where the module's stack writes each daemon's log (for a failing test's message)."""
    return tmp_path_factory.mktemp("stack_logs")


@pytest.fixture(scope="module")
def stack(stack_logs):
    # local_stack returns once the router routes to every daemon; the operator waits for a
    # matching subscriber before each put. The wall reaches the driver and the tracker before
    # the first request (one link, in order), so nothing needs a pause. The candidates go as
    # sampled: these tests pin the loop's answer to a wall it does not know (blocked, then
    # around it). Refined onto the target, the first throw's ball is lost by the tracker
    # behind this wall instead of reported blocked (issue #16); the refined planner is tested
    # end to end in tests/drivers/test_real_arm_drivers.py and by the demo test.
    with (
        local_stack(fast=True, refine=False, log_dir=stack_logs) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        operator = Operator(session)
        operator.place_obstacles(ObstacleMap((WALL,)))
        yield session, operator, endpoint
        operator.close()


@functools.cache
def first_seed_whose_first_throw_meets_the_wall() -> int:
    """The smallest request seed for which the planner's first throw at BEHIND_THE_WALL flies
    its ball into WALL and keeps the arm clear of it (python-fcl, the wall known here): the
    same planner, sampler and seed as the daemon's, so the stack's first attempt is that throw.
    Which seeds do depends on the model and its sampling; the test is about what the loop does
    next."""
    model = BaxterModel()
    planner = CandidatePlanner(load_live_sampler(str(shipped.PLANNER_MODEL)), model, refine=False)
    checker = CollisionChecker(model, (WALL,))
    plans: list[Plan] = []

    def execute(number: int, plan: Plan):
        plans.append(plan)
        return 0, AttemptOutcome.MISS, plan.predicted, ""

    for seed in range(50):
        RetryLoop(planner, execute, np.array(BEHIND_THE_WALL), 0.1, 1, seed=seed).run()
        # The ball meets the wall and the arm never does (the driver reports an arm's touch,
        # even one after the ball's, as the attempt's outcome).
        events = checker.check_many([plans[-1].throw], stop_at_first=False)[0].events
        kinds = {event.kind for event in events}
        if "ball-obstacle" in kinds and "robot-obstacle" not in kinds:
            return seed
    raise AssertionError("no seed below 50 throws the ball, and not the arm, into the wall first")


def test_retry_until_hit_around_an_unknown_wall(stack) -> None:
    _, operator, _ = stack
    seen = []
    seed = first_seed_whose_first_throw_meets_the_wall()
    result, attempts = operator.throw(BEHIND_THE_WALL, 0.1, 10, seed=seed, on_attempt=seen.append)
    assert result.status == RequestStatus.HIT, (result, attempts)
    outcomes = [a.outcome for a in attempts]
    blocked = AttemptOutcome.BALL_BLOCKED
    assert blocked in outcomes[:-1] and outcomes[-1] == AttemptOutcome.HIT, [
        (a.outcome, a.reason) for a in attempts
    ]
    assert seen == attempts  # reported as they happened, in order
    policies = {tuple(a.policy) for a in attempts}
    assert len(policies) == len(attempts)  # never the same candidate twice
    final = attempts[-1]
    assert final.error_m <= 0.1
    assert np.linalg.norm(np.subtract(final.observed, BEHIND_THE_WALL)) == pytest.approx(
        final.error_m
    )


def test_a_known_wall_is_avoided_before_throwing(stack) -> None:
    _, operator, _ = stack
    result, attempts = operator.throw(BEHIND_THE_WALL, 0.1, 10, ObstacleMap((WALL,)), seed=0)
    assert result.status == RequestStatus.HIT
    assert AttemptOutcome.BALL_BLOCKED not in [a.outcome for a in attempts]


def _request(**changes: object) -> bytes:
    """A valid request with `changes` (None removes a field)."""
    request = {"version": 1, "request_id": "bad", "target": [1.0, -1.0], **changes}
    return json.dumps({k: v for k, v in request.items() if v is not None}).encode()


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"{not json", "not JSON"),
        (_request(version=7), "unsupported version"),
        (_request(target=[1, "x"]), "target must be a finite number"),
        (_request(target=[float("nan"), 0]), "target must be a finite number"),
        (_request(tolerance=-1), "tolerance"),
        (_request(adapt="false"), "adapt must be true or false"),
        (_request(target=[9.0, 9.0]), "outside the area"),
        # On the pedestal's back face: the planner aims 6.6 cm behind it, beyond τ.
        (
            _request(target=[-0.4996, -0.1965], tolerance=0.05),
            "the planner aims no throw within τ = 0.05 m",
        ),
        (_request(request_id=None), "missing field(s) ['request_id']"),
        (_request(colour="red"), "unknown field(s) ['colour']"),
    ],
)
def test_bad_requests_get_an_error_result(stack, payload: bytes, reason: str) -> None:
    session, _, _ = stack
    results = []
    subscriber = session.declare_subscriber(
        messages.RESULTS_KEY, lambda s: results.append(json.loads(s.payload.to_bytes()))
    )
    # The subscriber was declared before the request goes out on the same link: the router
    # knows it before the planner can answer.
    requests = session.declare_publisher(messages.REQUESTS_KEY)
    assert wait_until_matched(requests)
    requests.put(payload)
    assert wait_for(lambda: results, 30)
    requests.undeclare()
    subscriber.undeclare()
    assert results[0]["status"] == "error" and reason in results[0]["reason"], results


def test_killing_the_driver_mid_throw_is_reported_and_a_restart_recovers() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("tracking.daemon", *connect),
        running("gpn_hil.hil.planner_daemon", *connect),
        open_session(connect=[endpoint]) as session,
    ):
        operator = Operator(session)
        statuses = []
        session.declare_subscriber(
            messages.DRIVER_STATUS_KEY,
            lambda s: statuses.append(
                messages.decode(s.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus").state
            ),
        )
        # The planner's status subscriber (declared before its request subscriber) is at the
        # router before any driver runs: every status we see from now on reached the planner's
        # session too, before any request we send after seeing it.
        assert wait_until_matched(session, messages.REQUESTS_KEY, 60)
        with (
            pytest.raises(DaemonError, match="exited -9"),  # killed, on purpose
            running("gpn_hil.drivers.daemon", *connect) as driver,  # real time: 2-3 s a throw
        ):
            assert wait_for(lambda: "idle" in statuses, 60)
            done = {}

            def throw() -> None:
                done["result"] = operator.throw((1.5, 0.0), 0.1, 3, seed=1, timeout_s=60)

            worker = threading.Thread(target=throw)
            worker.start()
            assert wait_for(lambda: "executing" in statuses, 60)
            driver.kill()
            worker.join(timeout=120)
        result, attempts = done["result"]
        assert result.status == RequestStatus.MISS, attempts
        assert attempts[-1].outcome == AttemptOutcome.DRIVER_LOST, attempts
        seen = len(statuses)
        with running("gpn_hil.drivers.daemon", *connect, "--fast"):
            # A status of the new driver: the planner has it before the request below.
            assert wait_for(lambda: "idle" in statuses[seen:], 60)
            result, _ = operator.throw((1.5, 0.0), 0.1, 5, seed=1, timeout_s=120)
        assert result.status == RequestStatus.HIT
        operator.close()


def throw_cli(endpoint: str, out: Path, *target: str) -> subprocess.CompletedProcess:
    """`gpn-hil throw --target X Y --out OUT` against the stack at `endpoint`."""
    command = [sys.executable, "-m", "gpn_hil.cli", "throw", "--target", *target]
    return subprocess.run(
        [*command, "--out", str(out), "--connect", endpoint],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_throw_command_prints_attempts_and_writes_a_png(stack, tmp_path) -> None:
    _, _, endpoint = stack
    out = tmp_path / "throw.png"
    result = throw_cli(endpoint, out, "1.5", "0.0")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "attempt  1:" in result.stdout and "HIT on attempt" in result.stdout
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_refused_throw_writes_no_png(stack, tmp_path) -> None:
    _, _, endpoint = stack
    out = tmp_path / "throw.png"
    out.write_bytes(b"an earlier throw's picture")
    result = throw_cli(endpoint, out, "10", "0")
    assert result.returncode == 1, result.stdout + result.stderr
    assert "outside the area" in result.stdout and "no PNG written" in result.stdout, result.stdout
    assert out.read_bytes() == b"an earlier throw's picture"


def first_throw(target: tuple[float, float], seed: int, robust: bool) -> np.ndarray:
    """The policy the stack's planner sends first for a one-target request at `seed`: the same
    planner, sampler and seed in-process."""
    planner = CandidatePlanner(
        load_live_sampler(str(shipped.PLANNER_MODEL)), BaxterModel(), robust=robust
    )
    plans: list[Plan] = []

    def execute(number: int, plan: Plan):
        plans.append(plan)
        return 0, AttemptOutcome.MISS, plan.predicted, ""

    RetryLoop(planner, execute, np.array(target), 0.1, 1, seed=seed).run()
    return plans[0].throw.policy


def test_up_brings_the_stack_up_and_shuts_it_down_on_ctrl_c() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up_robust = ("up", "--endpoint", endpoint, "--fast", "--robust")
    with running("gpn_hil.cli", *up_robust, ready="stack up") as up:
        with open_session(connect=[endpoint]) as session:
            operator = Operator(session)  # "stack up" comes after local_stack's checks
            result, attempts = operator.throw((1.5, 0.0), 0.1, 5, seed=0, timeout_s=120)
            operator.close()
        assert result.status == RequestStatus.HIT
        assert any("gpn-hil-planner (robust)" in line for line in up.log), up.log
    assert up.returncode == 0 and "stack stopped" in up.log[-1]
    # --robust reached the planner: its first throw is the robust order's, not the default's
    # (at this target and seed, 4.3 cm against 8.1 cm root-mean-square landing shift for joint
    # speeds 10 % off, `speed_sensitivity`).
    robust, default = (first_throw((1.5, 0.0), 0, robust) for robust in (True, False))
    np.testing.assert_allclose(attempts[0].policy, robust, rtol=0, atol=1e-9)
    assert not np.allclose(robust, default)


def test_up_places_the_world_file_and_the_world_key_replaces_it(tmp_path: Path) -> None:
    from gpn_hil.motion.obstacles import BoxObstacle

    on_the_base = ObstacleMap((BoxObstacle("crate", (0.1, 0.0, 0.2), (0.2, 0.2, 0.2)),))
    wall, other = (
        ObstacleMap((WALL,)),
        ObstacleMap((BoxObstacle("box", (1.5, 0.8, 0.2), (0.2,) * 3),)),
    )
    bad, good = on_the_base.save(tmp_path / "bad.json"), wall.save(tmp_path / "wall.json")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    refused = [
        (["--world", str(bad)], "overlaps the robot base"),
        (["--world", str(good), "--backend", "baxter"], "whose obstacles are physical"),
        (["--world", str(tmp_path / "missing.json")], "cannot read"),
    ]
    for arguments, reason in refused:  # before anything starts: exit 2, no stack
        command = [sys.executable, "-m", "gpn_hil.cli", "up", "--endpoint", endpoint, *arguments]
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
        assert result.returncode == 2 and reason in result.stderr, result
        assert "stack up" not in result.stdout
    up_args = ("up", "--endpoint", endpoint, "--fast", "--world", str(good))
    with (
        running("gpn_hil.cli", *up_args, ready="stack up") as up,
        open_session(connect=[endpoint]) as session,
    ):
        operator = Operator(session, ready_timeout_s=20.0)
        assert operator.world() == wall  # placed before "stack up"
        operator.place_obstacles(other)  # world/obstacles replaces the world's boxes
        assert operator.world() == other
        with pytest.raises(ConnectionError, match=r"refused the obstacle map.*overlaps the robot"):
            operator.place_obstacles(on_the_base)  # the driver refuses it, and keeps the other
        assert operator.world() == other
        operator.close()
    assert f"world: 1 boxes from {good} placed" in "\n".join(up.log)


def test_a_session_is_recorded_to_mcap_and_replayed(stack, stack_logs, tmp_path) -> None:
    import subprocess
    import sys

    from mcap.reader import make_reader

    session, operator, endpoint = stack
    path = tmp_path / "session.mcap"
    cli = [sys.executable, "-m", "gpn_hil.cli"]
    expected = (
        "/robot/right_arm/throw",
        "/robot/joint_states",
        "/tracking/frames",
        "/tracking/landing",
        "/planner/results",
    )
    record = subprocess.Popen(
        [*cli, "record", "--out", str(path), "--connect", endpoint],
        stdout=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []

    def follow() -> None:
        assert record.stdout is not None  # stdout=PIPE
        for line in record.stdout:
            lines.append(line.rstrip("\n"))

    reader = threading.Thread(target=follow, daemon=True)
    reader.start()
    try:
        assert wait_for(lambda: any("recording every contract key" in x for x in lines), 60)
        # The recorder declares its subscribers in KEY_TYPES order, planner/results last, and
        # it is the only other session here that subscribes to results: once a publisher of
        # ours matches, the router knows all its subscriptions (one link, in order).
        assert list(messages.KEY_TYPES)[-1] == messages.RESULTS_KEY
        assert wait_until_matched(session, messages.RESULTS_KEY, 60)
        result, _ = operator.throw((1.5, 0.0), 0.1, 5, seed=3)
        assert result.status == RequestStatus.HIT

        # Stop it once it has written a message on each topic (it says so), not after a time.
        def missing() -> list[str]:
            return [t for t in expected if f"first message on {t}" not in lines]

        if not wait_for(lambda: not missing(), 60):
            lost = missing()
            # Two loaded CI runs recorded every key but joint states, the second after the
            # driver's joint states became plain puts, which a client never filters. Whether
            # they reach a fresh subscriber now, and the driver's log, tell which side lost them.
            heard = threading.Event()
            probe = session.declare_subscriber(messages.JOINT_STATES_KEY, lambda _: heard.set())
            streaming = heard.wait(5.0)
            probe.undeclare()
            driver = (stack_logs / "driver.log").read_text().splitlines()[-20:]
            raise AssertionError(
                f"not recorded: {lost}; joint states reach a fresh subscriber on the test's "
                f"session: {streaming}; recorder: {lines}; driver: {driver}"
            )
    finally:
        if record.poll() is None:
            record.send_signal(signal.SIGINT)
        record.wait(timeout=60)
        reader.join(timeout=60)
    assert record.returncode == 0 and any("wrote" in x for x in lines), lines
    with open(path, "rb") as handle:
        topics = {channel.topic for _, channel, _ in make_reader(handle).iter_messages()}
    for topic in expected:
        assert topic in topics, topics
    replayed = subprocess.run(
        [*cli, "replay", str(path), "--speed", "50", "--connect", endpoint],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert replayed.returncode == 0 and "replayed" in replayed.stdout


def test_ctrl_c_on_throw_cancels_the_request(stack) -> None:
    """SIGINT once the first attempt is printed: the client exits 130 saying CANCELLED after
    at most the throw in flight, and the planner serves the next request."""
    import subprocess
    import sys

    _, operator, endpoint = stack
    # A tolerance no throw meets: without the cancel the planner would go on for 100 attempts.
    command = [sys.executable, "-m", "gpn_hil.cli", "throw", "--target", "1.5", "0.0"]
    command += ["--tol", "0.000001", "--max-attempts", "100", "--connect", endpoint]
    # As from a terminal: a suite started in the background (a shell's `&`) runs with SIGINT
    # ignored, which a child inherits, and Python then raises no KeyboardInterrupt at all.
    with subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    ) as client:
        assert client.stdout is not None
        lines = []
        for line in client.stdout:
            lines.append(line)
            if "attempt  1:" in line:
                client.send_signal(signal.SIGINT)
                break
        lines += client.stdout.readlines()
        assert client.wait(timeout=120) == 130, "".join(lines[-6:])
    attempts = [line for line in lines if line.startswith("  attempt")]
    assert 1 <= len(attempts) <= 2 and any("CANCELLED" in line for line in lines), lines
    result, _ = operator.throw((1.5, 0.0), 0.1, 5, seed=4, timeout_s=120)
    assert result.status == RequestStatus.HIT


def test_the_client_notices_a_planner_that_went_away() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("gpn_hil.drivers.daemon", *connect, "--fast"),
        running("tracking.daemon", *connect),
        open_session(connect=[endpoint]) as session,
    ):
        operator = Operator(session)
        first = threading.Event()
        done = {}
        with (
            pytest.raises(DaemonError, match="exited -9"),  # killed, on purpose
            running("gpn_hil.hil.planner_daemon", *connect) as planner,
        ):

            def throw() -> None:
                done["result"] = operator.throw(
                    (1.5, 0.0), 0.000001, 100, on_attempt=lambda _: first.set(), timeout_s=600
                )

            worker = threading.Thread(target=throw)
            worker.start()
            assert first.wait(120)
            planner.kill()
            worker.join(timeout=120)
        result, _ = done["result"]
        operator.close()
    assert result.status == RequestStatus.ERROR and "went away" in result.reason, result


def test_a_second_planner_refuses_to_start(stack) -> None:
    import subprocess
    import sys

    _, operator, endpoint = stack
    command = [sys.executable, "-m", "gpn_hil.hil.planner_daemon", "--connect", endpoint]
    second = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert second.returncode == 2, second
    assert "another planner serves this stack" in second.stderr, second
    # The stack's own planner still answers, alone.
    result, attempts = operator.throw((1.5, 0.0), 0.1, 3, seed=6, timeout_s=120)
    assert result.status == RequestStatus.HIT and len(attempts) >= 1, result


def test_estop_command_engages_and_a_release_clears_it(stack) -> None:
    import subprocess
    import sys

    _, operator, endpoint = stack
    command = [sys.executable, "-m", "gpn_hil.cli", "estop", "--connect", endpoint]
    try:
        engaged = subprocess.run(command, capture_output=True, text=True, timeout=120)
        assert engaged.returncode == 0 and "e-stop engaged" in engaged.stdout, engaged
        result, attempts = operator.throw((1.5, 0.0), 0.1, 1, seed=5, timeout_s=120)
        assert [a.outcome for a in attempts] == [AttemptOutcome.REFUSED], attempts
        assert "estop" in attempts[0].reason
    finally:
        released = subprocess.run(
            [*command, "--release"], capture_output=True, text=True, timeout=120
        )
    assert released.returncode == 0 and "released" in released.stdout, released
    result, _ = operator.throw((1.5, 0.0), 0.1, 5, seed=5, timeout_s=120)
    assert result.status == RequestStatus.HIT


@contextlib.contextmanager
def _taken_endpoint() -> Iterator[str]:
    """A loopback tcp endpoint that something else listens on for the block."""
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        yield f"tcp/127.0.0.1:{taken.getsockname()[1]}"


def test_up_refuses_a_taken_port_before_starting_anything() -> None:
    import subprocess
    import sys

    with _taken_endpoint() as endpoint:
        result = subprocess.run(
            [sys.executable, "-m", "gpn_hil.cli", "up", "--endpoint", endpoint, "--fast"],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert result.returncode == 1 and "already in use" in result.stderr, result
    assert "stack up" not in result.stdout


# Measured on this stack (candidates as sampled): with evidence the hit came on attempt 2, 2, 2,
# 3, 1, 1, 2 for seeds 1-7, and on 4 for seed 0, two of them watchdog stops on a loaded host.
# Without, in-process, the same seeds take 3, 4, 2, 3, 1, 1, 2 (benchmarks/unknown_wall.py). A
# ball the tracker loses behind the wall ("not observed") shows no obstacle: no region.
EVIDENCE_SEEDS = range(1, 8)
INFERRED_FROM = (AttemptOutcome.BALL_BLOCKED, AttemptOutcome.ROBOT_COLLISION)


def _flies_through(forward, policy: list[float], box) -> bool:
    """Whether the forward model's drag-free flight of `policy` touches `box`."""
    position, velocity = forward.release_state(np.asarray(policy)[None])
    radius, t = forward.model.ball_radius, np.arange(0.0, 5.0, 0.001)
    path = position[0] + velocity[0] * t[:, None]
    path[:, 2] -= 0.5 * forward.model.config.gravity * t**2
    path = path[path[:, 2] >= radius]
    gap = np.maximum(np.abs((path - box.center) @ box.rotation()) - box.half_extents, 0.0)
    return bool((np.einsum("tj,tj->t", gap, gap) <= radius**2).any())


def test_an_unknown_wall_is_found_and_avoided_through_evidence(stack) -> None:
    from gpn_hil.planning.evidence import PREFIX
    from gpn_hil.robot.baxter import BaxterModel
    from gpn_hil.throw.forward_model import ForwardModel

    _, operator, _ = stack
    forward = ForwardModel(BaxterModel())
    hit_attempts = []
    for seed in EVIDENCE_SEEDS:
        reports = []
        result, attempts = operator.throw(
            BEHIND_THE_WALL, 0.1, 10, seed=seed, on_evidence=reports.append
        )
        assert result.status == RequestStatus.HIT, (result, attempts)
        # A throw the driver's watchdog stopped (the heartbeat late on a loaded host) says
        # nothing about the planner's choices: not counted.
        stopped = sum(a.outcome == AttemptOutcome.STOPPED for a in attempts)
        hit_attempts.append(result.hit_attempt - stopped)
        # One evidence report per attempt; the operator keeps the last.
        assert sorted(r.attempt for r in reports) == [a.number for a in attempts]
        evidence = operator.evidence
        assert evidence is not None and evidence.attempt == len(attempts)
        assert evidence.request_id == result.request_id and not evidence.kept
        # Every blocked ball and every robot collision is a region, inferred from that attempt
        # (a blocked one where the ball stopped); the wall itself (which nobody told the
        # planner of) is not among them.
        failed = [a for a in attempts if a.outcome in INFERRED_FROM]
        assert [r.attempt for r in evidence.regions] == [a.number for a in failed]
        for region, attempt in zip(evidence.regions, failed, strict=True):
            assert region.source == attempt.outcome and region.throw_id
            if attempt.outcome == AttemptOutcome.BALL_BLOCKED:
                assert region.point[:2] == pytest.approx(attempt.observed)
        boxes = evidence.obstacles.obstacles
        assert all(box.name.startswith(PREFIX) for box in boxes)
        # No throw after a region was inferred flies (as predicted) through it.
        for attempt in attempts:
            for box, region in zip(boxes, evidence.regions, strict=True):
                if region.attempt < attempt.number:
                    assert not _flies_through(forward, attempt.policy, box), (attempt, region)
    # The aim: a median of at most 2 attempts to hit behind the unknown wall.
    assert np.median(hit_attempts) <= 2, hit_attempts


def test_kept_evidence_outlives_its_request_until_cleared(stack) -> None:
    _, operator, _ = stack
    seed = first_seed_whose_first_throw_meets_the_wall()
    assert operator.clear_evidence(timeout_s=60)
    first, first_attempts = operator.throw(BEHIND_THE_WALL, 0.1, 10, seed=seed, keep_evidence=True)
    assert first.status == RequestStatus.HIT, first_attempts
    # Attempt 1, unless a watchdog stop on a loaded host came first.
    blocked = [a for a in first_attempts if a.outcome == AttemptOutcome.BALL_BLOCKED]
    assert blocked, first_attempts
    kept = operator.evidence
    assert kept is not None and kept.kept and kept.regions
    blocked_policy = blocked[0].policy
    # The same request again starts from the kept regions (a report before its first attempt),
    # so the throw that was blocked is screened out before anything moves.
    starts = []
    again, attempts = operator.throw(
        BEHIND_THE_WALL, 0.1, 10, seed=seed, keep_evidence=True, on_evidence=starts.append
    )
    assert again.status == RequestStatus.HIT, attempts
    assert starts[0].attempt == 0 and len(starts[0].regions) == len(kept.regions)
    assert attempts[0].policy != blocked_policy
    # Cleared: the same request starts with the same first throw as before the evidence.
    assert operator.clear_evidence(timeout_s=60)
    _, attempts = operator.throw(BEHIND_THE_WALL, 0.1, 10, seed=seed, keep_evidence=True)
    assert attempts[0].policy == first_attempts[0].policy, attempts
    assert operator.clear_evidence(timeout_s=60)  # leave the planner as the other tests expect


def test_throw_clears_and_keeps_evidence_on_request(stack) -> None:
    import subprocess
    import sys

    _, _, endpoint = stack
    command = [sys.executable, "-m", "gpn_hil.cli", "throw", "--target", "1.5", "0.0"]
    command += ["--clear-evidence", "--keep-evidence", "--connect", endpoint]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "cleared the obstacle evidence the planner kept" in result.stdout
    assert "HIT on attempt" in result.stdout


def test_a_router_on_a_taken_port_exits_instead_of_serving_nothing() -> None:
    import subprocess
    import sys

    with _taken_endpoint() as endpoint:
        result = subprocess.run(
            [sys.executable, "-m", "gpn_hil.interface.router", "--listen", endpoint],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert result.returncode == 2 and "the router cannot listen" in result.stderr, result
    assert "ready" not in result.stdout
