"""End-to-end tracker latency over zenoh: the ball touches the floor → the landing event arrives.

A real `gpn-hil-tracker` subprocess listens on loopback. Ground truth of real emulator throws is
published in real time, in 10 ms batches, each sent when its last sample has happened (as the
emulator daemon does), so the tracker sees the throw unfold at the speed it would in the lab. The
latency is the wall time from the true touchdown instant to the final landing event's arrival.
It includes the frames the estimator must wait for to see that the ball stopped (two frames
after touchdown), the emulated capture latency, and zenoh both ways.

    python benchmarks/tracker_latency.py [--throws 10] [--rate 120 360]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gpn_hil import shipped
from gpn_hil.hil.stack import free_port, running, wait_for
from gpn_hil.interface import messages
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.landing import landing_from_msg
from gpn_hil.learning.collect import clean_throws
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.kinematics import ArmKinematics
from robot_emulator.world import BaxterEmulator
from tracking.ground_truth import GroundTruth
from tracking.wire import ground_truth_to_msgs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--throws", type=int, default=10)
    parser.add_argument("--rate", type=float, nargs="+", default=[120.0, 360.0])
    args = parser.parse_args()
    model = BaxterModel()
    kinematics = ArmKinematics(model)
    with np.load(shipped.REPERTOIRE) as data, BaxterEmulator(model=model) as emulator:
        results = [r for _, r in clean_throws(emulator, data["policies"], args.throws)]
    for rate in args.rate:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        arrivals: dict[int, float] = {}

        def on_landing(sample, arrivals: dict[int, float] = arrivals) -> None:
            event = landing_from_msg(
                messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/LandingEvent")
            )
            if event.final:
                arrivals.setdefault(event.throw_id, time.monotonic())

        latencies = []
        with (
            running("tracking.daemon", "--listen", endpoint, "--rate", str(rate)),
            open_session(connect=[endpoint]) as session,
        ):
            subscriber = session.declare_subscriber(messages.LANDING_KEY, on_landing)
            publisher = session.declare_publisher(messages.GROUND_TRUTH_KEY)
            time.sleep(0.5)
            clock = 0.0
            for throw_id, result in enumerate(results, start=1):
                truth = GroundTruth.from_throw(
                    result, kinematics, throw_id=throw_id, start_time=clock
                )
                touchdown_clock = clock + result.landing_time
                clock = truth.times[-1] + 1.0
                start_wall = time.monotonic() - truth.times[0]
                for msg in ground_truth_to_msgs(truth, batch_s=0.01):
                    delay = start_wall + msg.times[-1] - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    publisher.put(messages.encode(msg))
                wait_for(lambda t=throw_id, seen=arrivals: t in seen, timeout=5.0)
                if throw_id in arrivals:
                    latencies.append(arrivals[throw_id] - (start_wall + touchdown_clock))
            subscriber.undeclare()
        latencies_ms = np.array(latencies) * 1e3
        print(
            f"{rate:.0f} Hz: {len(latencies)}/{len(results)} landing events; touchdown → event "
            f"median {np.median(latencies_ms):.1f} ms, p95 {np.percentile(latencies_ms, 95):.1f} "
            f"ms, max {latencies_ms.max():.1f} ms"
        )


if __name__ == "__main__":
    main()
