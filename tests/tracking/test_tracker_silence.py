"""When the tracker daemon calls a throw "not observed": its source's silence, judged on a clock
the test moves (`TrackerDaemon(clock=...)`), with the daemon's publishers mocked. Ground truth
and frames are real: an emulator throw, filmed by the emulated rig."""

from __future__ import annotations

import dataclasses
from typing import Any
from unittest import mock

import numpy as np
import pytest

from gpn_hil import shipped
from gpn_hil.interface import messages
from gpn_hil.interface.landing import LandingOutcome, landing_from_msg
from gpn_hil.learning.collect import clean_throws
from gpn_hil.robot.kinematics import ArmKinematics
from tracking.daemon import GROUND_TRUTH_STALL_S, TrackerDaemon, build_parser
from tracking.ground_truth import AT_REST, GroundTruth
from tracking.mocap import EmulatedMocap
from tracking.wire import ground_truth_to_msgs


class Clock:
    """A monotonic clock that moves only when told."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@dataclasses.dataclass
class Sample:
    """What a zenoh subscriber hands the daemon's inbox: a payload with `to_bytes`."""

    data: bytes

    @property
    def payload(self) -> Sample:
        return self

    def to_bytes(self) -> bytes:
        return self.data


@pytest.fixture(scope="module")
def cut_flight(emulator, model) -> GroundTruth:
    """A floor throw's ground truth up to 0.3 s after release: the ball still in the air."""
    with np.load(shipped.REPERTOIRE) as data:
        ((_, result),) = clean_throws(emulator, data["policies"], 1, seed=11)
    truth = GroundTruth.from_throw(result, ArmKinematics(model), throw_id=3, start_time=10.0)
    kept = truth.times <= truth.times[0] + result.ball_times[0] + 0.3
    return GroundTruth(*(a[kept] for a in (truth.times, truth.ball, truth.arm, truth.phase)), 3)


def mocked_session() -> mock.MagicMock:
    """A session whose publishers are one mock per key (forecasts and final events share the
    landing key's)."""
    session = mock.MagicMock()
    publishers: dict[str, mock.MagicMock] = {}
    session.declare_publisher.side_effect = lambda key, **_: publishers.setdefault(
        key, mock.MagicMock()
    )
    return session


def finals(daemon: TrackerDaemon) -> list:
    events = [
        landing_from_msg(messages.decode(call.args[0], "gpn_hil_msgs/msg/LandingEvent"))
        for call in daemon.landing_out.put.call_args_list
    ]
    return [e for e in events if e.final]


def fed(clock: Clock, truth: GroundTruth) -> TrackerDaemon:
    daemon = TrackerDaemon(mocked_session(), build_parser().parse_args([]), clock=clock)
    for msg in ground_truth_to_msgs(truth):
        daemon.on_truth(messages.encode(msg))
    assert not finals(daemon)  # in the air, as far as the frames go
    return daemon


def polled_at(daemon: TrackerDaemon, clock: Clock, seconds: float) -> list:
    clock.now += seconds
    daemon.poll()
    return finals(daemon)


def test_an_emulator_silent_mid_flight_is_running_behind(cut_flight) -> None:
    clock = Clock()
    daemon = fed(clock, cut_flight)
    assert not polled_at(daemon, clock, 2.0)  # twice the timeout: not the ball out of sight
    assert not polled_at(daemon, clock, GROUND_TRUTH_STALL_S - 2.1)
    (event,) = polled_at(daemon, clock, 0.2)  # past the stall: an emulator that died
    assert event.outcome == LandingOutcome.NOT_OBSERVED and event.throw_id == 3


def test_an_emulator_silent_with_its_ball_at_rest_has_finished(cut_flight) -> None:
    at_rest = dataclasses.replace(cut_flight, phase=cut_flight.phase.copy())
    at_rest.phase[-5:] = AT_REST
    clock = Clock()
    daemon = fed(clock, at_rest)
    assert not polled_at(daemon, clock, 0.5)
    (event,) = polled_at(daemon, clock, 0.6)  # 1.1 s: the timeout, on the wall's time
    assert event.outcome == LandingOutcome.NOT_OBSERVED


def test_refused_ground_truth_is_silence(cut_flight) -> None:
    """Batches the daemon refuses (stale: before what it has) film nothing: they do not keep a
    throw whose source went quiet open."""
    clock = Clock()
    daemon = fed(clock, cut_flight)
    stale = messages.encode(ground_truth_to_msgs(cut_flight)[0])
    for _ in range(4):
        daemon.inbox.put(("truth", Sample(stale)))
        assert not polled_at(daemon, clock, GROUND_TRUTH_STALL_S / 4 - 0.01)
    daemon.inbox.put(("truth", Sample(stale)))
    (event,) = polled_at(daemon, clock, 0.1)
    assert event.outcome == LandingOutcome.NOT_OBSERVED
    assert daemon.errors["stale ground truth"] == 5


def test_a_silent_natnet_source_is_time_passing(model, cut_flight) -> None:
    """Motive streams frames whether or not it sees the ball: its silence counts at once."""
    with EmulatedMocap(model) as rig:
        frames = rig.capture(cut_flight)
    waiting: list[Any] = list(frames)

    class Motive:
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            self.errors: dict[str, int] = {}

        def receive(self):
            return waiting.pop(0) if waiting else None

        def close(self) -> None:
            pass

    clock = Clock()
    with mock.patch("tracking.natnet.NatNetClient", Motive):
        daemon = TrackerDaemon(
            mocked_session(), build_parser().parse_args(["--source", "natnet"]), clock=clock
        )
    while waiting:
        daemon.poll()
    assert not finals(daemon)
    assert not polled_at(daemon, clock, 0.5)
    (event,) = polled_at(daemon, clock, 0.6)
    assert event.outcome == LandingOutcome.NOT_OBSERVED
