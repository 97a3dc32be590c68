"""Tracking speed per frame at 360 Hz with the default 8-camera rig (target ≤ 2 ms per frame).

Three stages are timed on real throws from the shipped repertoire, each per frame:

- emulated capture: projection with blur, noise, occlusion ray tests, triangulation
  (`EmulatedMocap.capture`);
- the tracker: validation and the online landing estimator (`BallTracker.process`);
- the wire: encoding a frame as CDR and as NatNet, and decoding both.

    python benchmarks/tracking_speed.py [--throws 5] [--rate 360]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gpn_hil import shipped
from gpn_hil.interface import messages
from gpn_hil.learning.collect import clean_throws
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.kinematics import ArmKinematics
from robot_emulator.world import BaxterEmulator
from tracking.frames import BALL_LABEL
from tracking.ground_truth import GroundTruth
from tracking.mocap import EmulatedMocap, MocapSettings
from tracking.natnet import frame_packet, parse_frame, split_packet
from tracking.tracker import BallTracker
from tracking.wire import frame_from_msg, frame_to_msg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--throws", type=int, default=5)
    parser.add_argument("--rate", type=float, default=360.0)
    args = parser.parse_args()
    model = BaxterModel()
    kinematics = ArmKinematics(model)
    with np.load(shipped.REPERTOIRE) as data, BaxterEmulator(model=model) as emulator:
        throws = clean_throws(emulator, data["policies"], args.throws)
    truths = [GroundTruth.from_throw(r, kinematics, throw_id=1) for _, r in throws]
    capture = tracker = wire = 0.0
    count = 0
    with EmulatedMocap(model, MocapSettings(rate_hz=args.rate)) as mocap:
        cameras = len(mocap.cameras)
        for truth in truths:
            start = time.perf_counter()
            frames = mocap.capture(truth)
            capture += time.perf_counter() - start
            ball_tracker = BallTracker()
            start = time.perf_counter()
            for frame in frames:
                ball_tracker.process(frame)
            tracker += time.perf_counter() - start
            start = time.perf_counter()
            for frame in frames:
                payload = messages.encode(frame_to_msg(frame))
                frame_from_msg(messages.decode(payload, "gpn_hil_msgs/msg/MocapFrame"))
                parse_frame(split_packet(frame_packet(frame, 0.0))[1], {1: BALL_LABEL}, 0.0)
            wire += time.perf_counter() - start
            count += len(frames)
    per = {
        name: 1e3 * total / count
        for name, total in (("capture", capture), ("tracker", tracker), ("wire", wire))
    }
    total = sum(per.values())
    print(f"{count} frames at {args.rate:.0f} Hz, {cameras} cameras, {len(truths)} throws")
    print(
        f"per frame: emulated capture {per['capture']:.3f} ms, tracker {per['tracker']:.3f} ms, "
        f"CDR + NatNet encode/decode {per['wire']:.3f} ms; total {total:.3f} ms -> "
        f"{total / 2:.2f}x the 2 ms target; the frame period is {1e3 / args.rate:.2f} ms"
    )


if __name__ == "__main__":
    main()
