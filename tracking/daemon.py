"""The tracker daemon, `gpn-hil-tracker`: mocap frames in, landing events out, over zenoh.

Sources (`--source`):

- `emulator` (default): films the emulator's ground truth (key emulator/ground_truth) with the
  emulated OptiTrack rig (`tracking.mocap`), frame by frame as the ground truth arrives;
- `natnet`: reads a NatNet 4.1+ stream from a Motive PC (`--natnet-server HOST`).

Either way the same code follows: every frame is republished on tracking/frames
(gpn_hil_msgs/msg/MocapFrame), goes through `BallTracker`, and its landing forecasts and final
events go out on tracking/landing (gpn_hil_msgs/msg/LandingEvent). With `--serve-natnet` the
emulated frames are also streamed as a NatNet server (ports 1510/1511), so standard NatNet
clients can read the emulator. Obstacles (they occlude cameras) come from `--obstacles FILE` and
from world/obstacles. Once a second the daemon publishes its counters on tracking/status (JSON).

A throw nobody sees land ends "not observed" once the tracker has gone `LandingSettings.timeout_s`
without the ball. Time is the frames' clock, and a silent source adds the wall time it is silent,
except the emulator's before its ball is at rest: that is the emulator running behind, and only
`GROUND_TRUTH_STALL_S` of it ends the throw.

A source that does not number throws (NatNet, a robot's own ground truth) gives events throw id
0; the daemon then attributes them to the throw the arm driver last reported executing (its
status on robot/status), which is the throw the planner is waiting for. A throw has one final
event: the first. The tracker re-arms a second after it on such a source, and the same ball, seen
again while the driver still reports that throw (bouncing, or rolling on and taken for a flight,
`tracking.landing`), would look like a second throw; its events are dropped and counted ("event
after its throw's final event"). In a recorded run through the Baxter wire (`python
benchmarks/wild_throws.py --record`, 75 throws), 5 throws got a second final event 2–3.3 s after
their first, 3 of them "landed" 2.5–3.3 m from where the ball had touched down, 2 "not
observed", and the planner, still waiting for the arm to finish, took it for the throw's.

Bad input — a payload that does not decode, ground truth with wrong lengths or NaN, invalid
frames, malformed NatNet packets — is counted by reason, logged and dropped; the daemon keeps
running. SIGINT/SIGTERM close the zenoh session and exit 0.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import logging
import queue
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from gpn_hil.interface import messages
from gpn_hil.interface.bus import (
    DAEMON_LEASE_S,
    add_endpoint_arguments,
    declare_exact_subscriber,
    declare_publisher,
    open_session,
)
from gpn_hil.interface.lifecycle import configure_logging, freeze_startup_heap, stop_on_signals

if TYPE_CHECKING:
    from gpn_hil.interface.landing import LandingEvent
    from tracking.frames import MocapFrame

logger = logging.getLogger("gpn_hil.tracker")
# Ground truth is stamped on the emulator's own clock (in fast mode it runs ahead of the wall
# clock), so it is not compared with this host's. One batch stamped far ahead made every later
# one "stale" until restart; after this many stale batches in a row (0.5 s of 10 ms batches) the
# source's present clock is taken as the new base.
GROUND_TRUTH_RESYNC_BATCHES = 50
# The longest time the cameras are asked to film without a sample, within a batch or from one
# batch to the next of a throw: beyond it the batch is dropped (a clock jump), and a stream that
# goes on from there is re-based as above. Filming 10 s of nothing takes about 0.5 s.
GROUND_TRUTH_MAX_GAP_S = 10.0
# A silent NatNet source is time passing: Motive streams frames whether or not it sees the
# ball, so silence is the Motive PC or the link gone. The emulator's ground truth runs on the
# emulator's clock (in fast mode ahead of the wall), and a pause in it before its ball is at
# rest is that clock standing still (the emulator denied the CPU under load), not the ball out
# of sight: the throw's own frames carry its timeout. Only a silence this long (a source that
# died mid-throw; within the planner's 10 s wait for a landing) ends such a throw.
GROUND_TRUTH_STALL_S = 5.0
# What `status()` counts a dropped event of an already finished throw as.
AFTER_FINAL = "event after its throw's final event"


class TrackerDaemon:
    """Everything the daemon does between its inputs and the bus.

    Args:
        session: an open zenoh session.
        args: the parsed command line.
        clock: the monotonic clock, s, that a source's silence is measured by.
    """

    def __init__(
        self,
        session: zenoh.Session,
        args: argparse.Namespace,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from gpn_hil.motion.obstacles import ObstacleMap
        from gpn_hil.robot.baxter import BaxterModel
        from tracking.landing import LandingSettings
        from tracking.mocap import EmulatedMocap, MocapSettings
        from tracking.tracker import BallTracker

        self.args = args
        self.session = session
        self._clock = clock
        self.errors: Counter[str] = Counter()
        self.inbox: queue.Queue = queue.Queue()
        model = BaxterModel()
        self.tracker = BallTracker(LandingSettings(ball_radius=model.config.ball.radius))
        self.frames_published = 0
        self.events_published = 0
        self.mocap = None
        self.natnet_server = None
        self.natnet_client = None
        obstacles = ObstacleMap.load(args.obstacles).obstacles if args.obstacles else ()
        if args.source == "emulator":
            settings = MocapSettings(rate_hz=args.rate, dropout=args.dropout, seed=args.seed)
            self.mocap = EmulatedMocap(model, settings, obstacles=tuple(obstacles))
            self._truth: dict[str, list] = {}
            self._throw: int | None = None
            self._stale_batches = 0  # ground-truth batches in a row that went back in time
            self._last_frame_time = -np.inf
            self._subscribers = [
                declare_exact_subscriber(
                    session,
                    messages.GROUND_TRUTH_KEY,
                    lambda s: self.inbox.put(("truth", s)),
                    lambda reason: self._count("wildcard ground truth", reason),
                ),
                declare_exact_subscriber(
                    session,
                    messages.OBSTACLES_KEY,
                    lambda s: self.inbox.put(("obstacles", s)),
                    lambda reason: self._count("wildcard obstacle map", reason),
                ),
            ]
            if args.serve_natnet:
                from tracking.natnet import NatNetServer

                self.natnet_server = NatNetServer(
                    command_port=args.natnet_port,
                    data_port=args.natnet_port + 1,
                    multicast=args.natnet_multicast,
                    multicast_interface=args.multicast_interface,
                    frame_rate_hz=args.rate,
                )
        else:
            from tracking.frames import BALL_LABEL
            from tracking.natnet import NatNetClient

            self.natnet_client = NatNetClient(
                args.natnet_server,
                args.natnet_port,
                multicast=args.natnet_multicast,
                labels={args.ball_marker_id: BALL_LABEL},
            )
        self._driver_throw = 0
        # The latest throws with a final event out (ids only grow; a few are plenty).
        self._finished: collections.deque[int] = collections.deque(maxlen=16)
        self._status_subscriber = session.declare_subscriber(
            messages.DRIVER_STATUS_KEY, self._on_driver_status
        )
        self.frames_out = declare_publisher(session, messages.FRAMES_KEY)
        # Final events block rather than drop (an event key); forecasts go out every frame, and a
        # lagging subscriber must not stall the tracker for one: they may drop.
        self.landing_out = declare_publisher(session, messages.LANDING_KEY)
        self.forecast_out = session.declare_publisher(
            messages.LANDING_KEY, congestion_control=zenoh.CongestionControl.DROP
        )
        self.status_out = declare_publisher(session, messages.TRACKER_STATUS_KEY)
        self._last_status = 0.0
        self._last_frame_wall = self._clock()
        self._frames_handled = 0
        self._truth_at_rest = False  # the last ground truth showed the ball at rest

    def _count(self, reason: str, detail: str) -> None:
        self.errors[reason] += 1
        logger.warning("dropped %s: %s [%d so far]", reason, detail, self.errors[reason])

    def _on_driver_status(self, sample: zenoh.Sample) -> None:
        try:
            msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus")
        except messages.MessageError as exc:
            self._count("bad driver status", str(exc))
            return
        self._driver_throw = int(msg.throw_id)

    def _attributed(self, event: LandingEvent) -> LandingEvent:
        """The event with the driver's throw id when its source numbers none."""
        if event.throw_id == 0 and self._driver_throw:
            return dataclasses.replace(event, throw_id=self._driver_throw)
        return event

    def _publish(self, event: LandingEvent) -> bool:
        """Put an attributed event on tracking/landing, unless its throw (a numbered one) has
        had its final event: then it is counted and dropped. Whether it went out."""
        from gpn_hil.interface.landing import landing_to_msg

        if event.throw_id and event.throw_id in self._finished:
            self.errors[AFTER_FINAL] += 1
            if event.final:
                logger.info(
                    "throw %d: dropped a second final event (%s at %s): its ball, seen again "
                    "after its landing [%d events of finished throws dropped so far, forecasts "
                    "too]",
                    event.throw_id,
                    event.outcome,
                    None if event.point is None else np.round(event.point, 3).tolist(),
                    self.errors[AFTER_FINAL],
                )
            return False
        publisher = self.landing_out if event.final else self.forecast_out
        publisher.put(messages.encode(landing_to_msg(event)))
        self.events_published += 1
        if event.final and event.throw_id:
            self._finished.append(event.throw_id)
        return True

    def on_truth(self, payload: bytes) -> None:
        """A batch of ground truth: film whatever frames it completes."""
        from tracking.ground_truth import GroundTruth
        from tracking.wire import ground_truth_from_msg

        try:
            msg = messages.decode(payload, "gpn_hil_msgs/msg/BallGroundTruth")
            throw_id, times, ball, arm, phases = ground_truth_from_msg(msg)
        except messages.MessageError as exc:
            self._count("bad ground truth", str(exc))
            return
        # Frames go out stamped as ROS times (int32 seconds): samples outside that range could
        # not be published, and are nobody's clock.
        if times.min() < 0.0 or times.max() >= 2.0**31:
            self._count(
                "ground truth outside the ROS time range",
                f"t = {times.min():.4g}…{times.max():.4g} s (0…2³¹ s)",
            )
            return
        # The cameras film every frame of whatever time the samples span: a gap of a day took
        # the tracker an hour (issue #17 fuzz). Samples come every millisecond.
        if len(times) > 1 and np.diff(times).max() > GROUND_TRUTH_MAX_GAP_S:
            self._count(
                "ground truth with a gap",
                f"{np.diff(times).max():.1f} s between samples (max {GROUND_TRUTH_MAX_GAP_S} s)",
            )
            return
        last = self._truth["times"][-1][-1] if self._truth.get("times") else None
        stale = last is not None and times[0] <= last
        jump = last is not None and times[0] - last > GROUND_TRUTH_MAX_GAP_S
        self._stale_batches = self._stale_batches + 1 if stale or jump else 0
        resync = self._stale_batches >= GROUND_TRUTH_RESYNC_BATCHES
        if resync:
            self._count("ground truth clock re-synchronised", f"at t = {times[0]:.4f} s")
        if throw_id != self._throw or resync:
            self._stale_batches = 0
            self._throw = throw_id
            self._truth = {"times": [], "ball": [], "arm": [], "phase": []}
            self._last_frame_time = -np.inf
        elif stale or jump:
            what = "stale ground truth" if stale else "ground truth clock jump"
            self._count(what, f"throw {throw_id} batch at t = {times[0]:.4f} s")
            return
        for key, values in zip(
            ("times", "ball", "arm", "phase"), (times, ball, arm, phases), strict=True
        ):
            self._truth[key].append(values)
        self._truth_at_rest = bool(phases[-1] == messages.BALL_AT_REST)
        joined = {k: np.concatenate(v) for k, v in self._truth.items()}
        if len(joined["times"]) < 2:
            return
        truth = GroundTruth(
            joined["times"], joined["ball"], joined["arm"], joined["phase"], throw_id
        )
        assert self.mocap is not None  # only the emulator source subscribes to ground truth
        frames = self.mocap.capture(truth, after=self._last_frame_time)
        if frames:
            self._last_frame_time = max(f.capture_time for f in frames)
        # A source that never changes its throw id (a robot's own ground truth) streams for
        # hours: keep only the batches the next frames can still fall in.
        keep = [
            i for i, t in enumerate(self._truth["times"]) if t[-1] >= self._last_frame_time - 0.5
        ]
        if len(keep) < len(self._truth["times"]):
            first = keep[0] if keep else len(self._truth["times"]) - 1
            self._truth = {k: v[first:] for k, v in self._truth.items()}
        for frame in frames:
            self.handle_frame(frame)

    def on_obstacles(self, payload: bytes) -> None:
        from gpn_hil.motion.obstacles import ObstacleMap, ObstacleMapError, check_world_map

        try:
            obstacles = ObstacleMap.decode(bytes(payload), messages.OBSTACLES_KEY)
            check_world_map(obstacles, messages.OBSTACLES_KEY)
        except ObstacleMapError as exc:
            self._count("bad obstacle map", str(exc))
            return
        assert self.mocap is not None  # only the emulator source subscribes to obstacles
        self.mocap.set_obstacles(tuple(obstacles.obstacles))
        logger.info("obstacles: %d boxes", len(obstacles.obstacles))

    def handle_frame(self, frame: MocapFrame) -> None:
        """Republish a frame and publish what the tracker makes of it."""
        from tracking.wire import frame_to_msg

        if self.natnet_server is not None:
            self.natnet_server.send(frame)
        events = self.tracker.process(frame)
        ball = frame.ball()
        if ball is None or np.isfinite(ball.position).all():
            self.frames_out.put(messages.encode(frame_to_msg(frame)))
            self.frames_published += 1
        self._last_frame_wall = self._clock()
        self._frames_handled += 1
        for event in map(self._attributed, events):
            if self._publish(event) and event.final:
                logger.info(
                    "throw %d: %s at %s (±%.3f m, %d points)",
                    event.throw_id,
                    event.outcome,
                    None if event.point is None else np.round(event.point, 3).tolist(),
                    event.uncertainty_m,
                    event.observations,
                )

    def poll(self) -> None:
        """One turn of the loop: inputs, the silent-source timeout, the status."""
        # The source is silent only while nothing waits for us: a tracker that was itself
        # descheduled finds the frames of that time queued, so the silence it counts ends when
        # it last looked, not when it got the CPU back.
        looked, handled = self._clock(), self._frames_handled
        self._receive()
        # No frame came of it (nothing waited, obstacles, or ground truth that was refused or
        # filmed nothing): the source may be silent.
        if self._frames_handled == handled:
            self._check_silence(looked - self._last_frame_wall)
        if time.monotonic() - self._last_status >= 1.0:
            self._last_status = time.monotonic()
            self.status_out.put(json.dumps(self.status()).encode())

    def _receive(self) -> None:
        """Handle the next input, waiting up to 0.05 s for one (a NatNet source: ~0.1 s)."""
        if self.natnet_client is not None:
            frame = self.natnet_client.receive()
            if frame is not None:
                self.handle_frame(frame)
            return
        try:
            kind, sample = self.inbox.get(timeout=0.05)
        except queue.Empty:
            return
        if kind == "obstacles":
            self.on_obstacles(sample.payload.to_bytes())
        else:
            self.on_truth(sample.payload.to_bytes())

    def _check_silence(self, silent: float) -> None:
        """The "not observed" event of a throw whose source has been `silent` s since its last
        frame, once the tracker's timeout has passed."""
        last_time = self.tracker.last_frame_time
        if last_time is None:
            return
        emulator_behind = self.mocap is not None and not self._truth_at_rest
        if emulator_behind and silent < GROUND_TRUTH_STALL_S:
            silent = 0.0
        event = self.tracker.check_timeout(last_time + silent)
        if event is not None:
            event = self._attributed(event)
            if self._publish(event):
                logger.info("throw %d: no landing observed", event.throw_id)

    def status(self) -> dict:
        dropped = dict(self.errors) | {f"frame: {k}": v for k, v in self.tracker.dropped.items()}
        for source in (self.natnet_server, self.natnet_client):
            if source is not None:
                dropped |= {f"natnet: {k}": v for k, v in source.errors.items()}
        return {
            "version": 1,
            "source": self.args.source,
            "frames_accepted": self.tracker.accepted,
            "frames_published": self.frames_published,
            "events_published": self.events_published,
            "dropped": dropped,
        }

    def close(self) -> None:
        self._status_subscriber.undeclare()
        for closable in (self.mocap, self.natnet_server, self.natnet_client):
            if closable is not None:
                closable.close()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpn-hil-tracker",
        description=(
            "Track the thrown ball and report where it landed. Films the emulator's ground truth "
            "with emulated OptiTrack cameras (--source emulator) or reads a Motive NatNet "
            "stream (--source natnet), publishes mocap frames on tracking/frames and landing "
            "events on tracking/landing."
        ),
    )
    parser.add_argument("--source", choices=("emulator", "natnet"), default="emulator")
    parser.add_argument("--rate", type=float, default=120.0, help="emulated frame rate, Hz (120)")
    parser.add_argument(
        "--dropout", type=float, default=0.0, help="emulated share of lost frames (0)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the emulated noise (0)")
    parser.add_argument("--obstacles", help="obstacle map JSON (they occlude the cameras)")
    parser.add_argument(
        "--serve-natnet", action="store_true", help="also stream emulated frames as NatNet"
    )
    parser.add_argument("--natnet-server", default="127.0.0.1", help="Motive host (natnet source)")
    parser.add_argument(
        "--natnet-port", type=int, default=1510, help="NatNet command port (1510; data: +1)"
    )
    parser.add_argument("--natnet-multicast", action="store_true", help="NatNet multicast mode")
    parser.add_argument(
        "--multicast-interface",
        metavar="IP",
        help="address of the local interface --serve-natnet multicasts frames from (default: "
        "the OS's route, which may not be the network the NatNet clients are on)",
    )
    parser.add_argument(
        "--ball-marker-id",
        type=int,
        default=1,
        help="NatNet id of the ball's labelled marker in the Motive stream (1)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every event")
    add_endpoint_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `gpn-hil-tracker`."""
    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    if not 0 <= args.dropout < 1:
        print(f"error: --dropout must be in [0, 1), got {args.dropout}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    with open_session(args.connect, args.listen, lease_s=DAEMON_LEASE_S) as session:
        try:
            daemon = TrackerDaemon(session, args)
        except (ConnectionError, OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        freeze_startup_heap()
        print("gpn-hil-tracker: ready", flush=True)
        try:
            while not stop.is_set():
                try:
                    daemon.poll()
                except Exception:  # a bug must not take the tracker down mid-session
                    logger.exception("internal error; the tracker goes on")
                    daemon.errors["internal error"] += 1
        finally:
            daemon.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
