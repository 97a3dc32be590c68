"""The tracker daemon as a real subprocess on loopback zenoh, fed by real emulator throws."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh

from gpn_hil import shipped
from gpn_hil.hil.stack import free_port, running, wait_for, wait_until_matched
from gpn_hil.interface import messages
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.landing import LandingOutcome, landing_from_msg
from gpn_hil.learning.collect import clean_throws
from gpn_hil.robot.kinematics import ArmKinematics
from tracking.ground_truth import GroundTruth
from tracking.mocap import EmulatedMocap
from tracking.wire import ground_truth_to_msgs

pytestmark = pytest.mark.stack

TRACKER = "tracking.daemon"


@pytest.fixture(scope="module")
def floor_throws(emulator) -> list:
    with np.load(shipped.REPERTOIRE) as data:
        return [result for _, result in clean_throws(emulator, data["policies"], 2, seed=11)]


class Listener:
    """Collects landing events and status messages from the bus."""

    def __init__(self, session) -> None:
        self.events, self.status = [], []
        self._subscribers = [
            session.declare_subscriber(messages.LANDING_KEY, self._on_landing),
            session.declare_subscriber(messages.TRACKER_STATUS_KEY, self._on_status),
        ]

    def _on_landing(self, sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/LandingEvent")
        self.events.append(landing_from_msg(msg))

    def _on_status(self, sample) -> None:
        self.status.append(json.loads(sample.payload.to_bytes()))

    def final(self, throw_id: int):
        finals = [e for e in self.events if e.final and e.throw_id == throw_id]
        return finals[0] if finals else None


def _publish(session, truth: GroundTruth) -> None:
    publisher = session.declare_publisher(messages.GROUND_TRUTH_KEY)
    for msg in ground_truth_to_msgs(truth, batch_s=0.05):
        publisher.put(messages.encode(msg))
        time.sleep(0.002)


def truth_publisher(session):
    """A ground-truth publisher that blocks rather than drops, once the daemon subscribes."""
    publisher = session.declare_publisher(
        messages.GROUND_TRUTH_KEY, congestion_control=zenoh.CongestionControl.BLOCK
    )
    assert wait_until_matched(publisher, timeout=30)
    return publisher


def test_landing_over_zenoh_survives_bad_input(model, floor_throws) -> None:
    from tracking.natnet import NatNetClient

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    natnet_port = free_port()
    kinematics = ArmKinematics(model)
    with (
        running(
            TRACKER, "--listen", endpoint, "--serve-natnet", "--natnet-port", str(natnet_port)
        ) as daemon,
        open_session(connect=[endpoint]) as session,
        NatNetClient("127.0.0.1", natnet_port) as natnet,
    ):
        # Our subscribers reach the daemon before our first put (one link, in order); its
        # subscriber of ground truth has reached us once a publisher matches.
        listener = Listener(session)
        bad = session.declare_publisher(messages.GROUND_TRUTH_KEY)
        assert wait_until_matched(bad, timeout=30)
        bad.put(b"not cdr at all")
        wrong_length = ground_truth_to_msgs(GroundTruth.from_throw(floor_throws[0], kinematics))[0]
        wrong_length.ball_positions = wrong_length.ball_positions[:-1]
        bad.put(messages.encode(wrong_length))
        with_nan = ground_truth_to_msgs(GroundTruth.from_throw(floor_throws[0], kinematics))[0]
        with_nan.arm_positions[3] = np.nan
        bad.put(messages.encode(with_nan))
        session.put(messages.OBSTACLES_KEY, b'{"format": "nonsense"}')
        clock = 0.0
        for throw_id, result in enumerate(floor_throws, start=1):
            truth = GroundTruth.from_throw(result, kinematics, throw_id=throw_id, start_time=clock)
            clock = truth.times[-1] + 1.0
            _publish(session, truth)
            assert wait_for(lambda t=throw_id: listener.final(t) is not None, 60), "\n".join(
                daemon.log
            )
            event = listener.final(throw_id)
            assert event.outcome == LandingOutcome.LANDED
            assert np.linalg.norm(event.point - result.landing_point) < 0.01
            assert event.time == pytest.approx(truth.times[0] + result.landing_time, abs=0.01)
        assert any(not e.final for e in listener.events)  # forecasts in flight
        # A throw whose ground truth stops right after release, before the ball is at rest (an
        # emulator that died mid-throw): "not observed", once the silence is past a stall.
        lost = GroundTruth.from_throw(floor_throws[0], kinematics, throw_id=9, start_time=clock)
        seen = lost.times <= lost.times[0] + floor_throws[0].ball_times[0] + 0.03
        _publish(
            session,
            GroundTruth(*(a[seen] for a in (lost.times, lost.ball, lost.arm, lost.phase)), 9),
        )
        assert wait_for(lambda: listener.final(9) is not None, timeout=60)
        assert listener.final(9).outcome == LandingOutcome.NOT_OBSERVED
        assert wait_for(
            lambda: listener.status and listener.status[-1]["dropped"].get("bad ground truth") == 3,
            60,
        )
        assert listener.status[-1]["dropped"]["bad obstacle map"] == 1
        # The emulated frames were also streamed as NatNet.
        frames = [natnet.receive() for _ in range(20)]
        assert any(f is not None and f.ball() is not None for f in frames)


def test_an_emulator_that_stalls_mid_flight_does_not_lose_the_ball(model, floor_throws) -> None:
    """A fast-mode emulator denied the CPU for longer than the landing timeout mid-flight: its
    clock stood still, so the ball it throws on afterwards is still in flight and lands."""
    from tracking.landing import LandingSettings

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = floor_throws[0]
    truth = GroundTruth.from_throw(result, ArmKinematics(model), throw_id=5, start_time=0.0)
    batches = ground_truth_to_msgs(truth, batch_s=0.01)
    mid_flight = truth.times[0] + result.ball_times[0] + 0.3  # 0.3 s after release
    stall_at = next(i for i, m in enumerate(batches) if m.times[0] >= mid_flight)
    with (
        running(TRACKER, "--listen", endpoint) as daemon,
        open_session(connect=[endpoint]) as session,
    ):
        listener = Listener(session)
        publisher = truth_publisher(session)
        for msg in batches[:stall_at]:
            publisher.put(messages.encode(msg))
        # The stall: longer than the timeout by half of it, and known to have passed in the
        # daemon (its status, once a second, comes after it).
        time.sleep(1.5 * LandingSettings().timeout_s)
        statuses = len(listener.status)
        assert wait_for(lambda: len(listener.status) > statuses, 60)
        for msg in batches[stall_at:]:
            publisher.put(messages.encode(msg))
        assert wait_for(lambda: listener.final(5) is not None, 60), "\n".join(daemon.log)
        event = listener.final(5)
        assert event.outcome == LandingOutcome.LANDED, "\n".join(daemon.log)
        assert np.linalg.norm(event.point - result.landing_point) < 0.01


def test_a_batch_stamped_a_day_ahead_does_not_blind_the_tracker(model, floor_throws) -> None:
    """A source that numbers no throws (id 0, as the wire robots) sends one batch a day ahead,
    then throws on its true clock: the daemon re-bases on that clock and the second throw's
    landing is reported where it landed."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    kinematics = ArmKinematics(model)
    with (
        running(TRACKER, "--listen", endpoint) as daemon,
        open_session(connect=[endpoint]) as session,
    ):
        listener = Listener(session)
        publisher = truth_publisher(session)
        first = GroundTruth.from_throw(floor_throws[0], kinematics, throw_id=0, start_time=0.0)
        ahead = ground_truth_to_msgs(
            GroundTruth.from_throw(floor_throws[0], kinematics, throw_id=0, start_time=86400.0)
        )[0]
        publisher.put(messages.encode(ahead))
        second = GroundTruth.from_throw(
            floor_throws[1], kinematics, throw_id=0, start_time=first.times[-1] + 2.0
        )
        for truth in (first, second):
            for msg in ground_truth_to_msgs(truth, batch_s=0.01):
                publisher.put(messages.encode(msg))
        expected = floor_throws[1].landing_point

        def landed_second():
            return [
                e
                for e in listener.events
                if e.final
                and e.outcome == LandingOutcome.LANDED
                and e.time > second.times[0]
                and e.time < second.times[-1]
            ]

        assert wait_for(landed_second, 60), "\n".join(daemon.log)
        assert np.linalg.norm(landed_second()[0].point - expected) < 0.01
        assert wait_for(
            lambda: (
                listener.status
                and listener.status[-1]["dropped"].get("ground truth clock re-synchronised") == 1
            ),
            60,
        )


def test_a_throw_has_one_final_event_however_often_its_ball_is_seen_again(
    model, floor_throws
) -> None:
    """A source that numbers no throws (id 0, as the wire robots) while the driver reports
    throw 7: its ball lands, and two seconds later the tracker, re-armed, sees a ball fly again
    (a bounce; here another throw's flight): no second final event for 7, and the drop is
    counted. Once the driver reports throw 8, the same kind of flight is 8's landing."""
    from tracking.daemon import AFTER_FINAL

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    kinematics = ArmKinematics(model)
    with (
        running(TRACKER, "--listen", endpoint, "-v") as daemon,
        open_session(connect=[endpoint]) as session,
    ):
        listener = Listener(session)
        publisher = truth_publisher(session)
        driver = session.declare_publisher(
            messages.DRIVER_STATUS_KEY, congestion_control=zenoh.CongestionControl.BLOCK
        )
        assert wait_until_matched(driver, timeout=30)

        def driver_reports(throw_id: int) -> None:
            status = messages.message_type("gpn_hil_msgs/msg/DriverStatus")(
                header=messages.header(time.time(), "base"),
                backend="test",
                state="executing",
                reason="",
                throw_id=throw_id,
                rejected=0,
            )
            driver.put(messages.encode(status))

        def send(truth: GroundTruth) -> None:
            for msg in ground_truth_to_msgs(truth, batch_s=0.01):
                publisher.put(messages.encode(msg))

        driver_reports(7)
        first = GroundTruth.from_throw(floor_throws[0], kinematics, throw_id=0, start_time=0.0)
        again = GroundTruth.from_throw(
            floor_throws[1], kinematics, throw_id=0, start_time=first.times[-1] + 2.0
        )
        send(first)
        send(again)
        log = "\n".join
        assert wait_for(
            lambda: any("throw 7: dropped a second final event" in line for line in daemon.log),
            60,
        ), log(daemon.log)
        finals = [e for e in listener.events if e.final and e.throw_id == 7]
        assert len(finals) == 1 and finals[0].outcome == LandingOutcome.LANDED, finals
        assert np.linalg.norm(finals[0].point - floor_throws[0].landing_point) < 0.01
        late = [e for e in listener.events if e.throw_id == 7 and (e.time or 0) > again.times[0]]
        assert not late, late
        driver_reports(8)
        third = GroundTruth.from_throw(
            floor_throws[1], kinematics, throw_id=0, start_time=again.times[-1] + 2.0
        )
        send(third)
        assert wait_for(lambda: listener.final(8) is not None, 60), log(daemon.log)
        assert listener.final(8).outcome == LandingOutcome.LANDED
        assert np.linalg.norm(listener.final(8).point - floor_throws[1].landing_point) < 0.01
        assert wait_for(
            lambda: listener.status and listener.status[-1]["dropped"].get(AFTER_FINAL, 0) >= 1,
            60,
        )


def test_natnet_source_republishes_a_motive_stream(model, floor_throws) -> None:
    from tracking.natnet import NatNetServer

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = floor_throws[0]
    with EmulatedMocap(model) as mocap:
        frames = mocap.capture(GroundTruth.from_throw(result, ArmKinematics(model)))
    with (
        NatNetServer(address="127.0.0.1", command_port=0, data_port=0) as motive,
        running(
            TRACKER,
            "--source",
            "natnet",
            "--natnet-port",
            str(motive.command_port),
            "--listen",
            endpoint,
        ),
        open_session(connect=[endpoint]) as session,
    ):
        received = []
        session.declare_subscriber(messages.FRAMES_KEY, lambda s: received.append(s))
        # Declared after the frames subscriber: a status from the daemon (it publishes one a
        # second, to sessions it knows to subscribe) shows it knows all our subscribers.
        listener = Listener(session)
        assert wait_for(lambda: listener.status, 60)
        assert wait_for(lambda: motive.clients, 60)
        # In batches the daemon is waited for (not at a rate it must keep up with): UDP drops
        # what a busy reader leaves in its buffer, so a fixed pace would count frames lost to load.
        for start in range(0, len(frames), 20):
            for frame in frames[start : start + 20]:
                motive.send(frame)
            sent = min(start + 20, len(frames))
            assert wait_for(lambda n=sent: len(received) >= n, 60), (len(received), sent)
        assert wait_for(lambda: listener.final(0) is not None, 60), listener.events
        event = listener.final(0)
        assert event.outcome == LandingOutcome.LANDED
        assert np.linalg.norm(event.point - result.landing_point) < 0.01
        assert len(received) == len(frames)
