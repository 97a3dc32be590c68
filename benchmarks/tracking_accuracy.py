"""Landing estimation accuracy of the tracking stack against the emulator's ground truth.

Random throws from the shipped repertoire are retimed and executed in the pybullet emulator;
the emulated OptiTrack rig (8 cameras, `tracking.mocap` defaults) films each, and the tracker
(`tracking.tracker`) estimates the landing from the delivered frames only. Reported per setting:
the landing error's median / p95 / max against the emulator's touchdown point, how many throws
got a final "landed" event, and the latency from the true touchdown to the delivery of the frame
that produced the event. Settings: 120 Hz (default noise), 120 Hz with 20 % of frames dropped,
360 Hz. With `--drag` the emulated ball flies with quadratic air drag (the reality gap's,
`robot_emulator.reality_gap`), as a real one does.

    python benchmarks/tracking_accuracy.py [--throws 200] [--workers 2] [--seed 0] [--drag]
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from gpn_hil import shipped
from gpn_hil.compute import EngineSpec

SETTINGS = {
    "120 Hz": {"rate_hz": 120.0},
    "120 Hz, 20 % dropout": {"rate_hz": 120.0, "dropout": 0.2},
    "360 Hz": {"rate_hz": 360.0},
}
_worker: dict = {}


def _start(drag: bool) -> None:
    from gpn_hil.motion.retiming import ThrowRetimer
    from gpn_hil.robot.baxter import BaxterModel
    from gpn_hil.robot.kinematics import ArmKinematics
    from robot_emulator.reality_gap import RealityGap
    from robot_emulator.world import BaxterEmulator, EmulatorConfig

    model = BaxterModel()
    gap = RealityGap.only(drag=True) if drag else RealityGap()
    _worker.update(
        model=model,
        kinematics=ArmKinematics(model),
        retimer=ThrowRetimer(model),
        emulator=BaxterEmulator(EmulatorConfig(reality_gap=gap), model),
    )


def _track(job: tuple[int, np.ndarray]) -> dict | None:
    from gpn_hil.interface.landing import LandingOutcome
    from gpn_hil.motion.retiming import RetimedThrow
    from tracking.ground_truth import GroundTruth
    from tracking.mocap import EmulatedMocap, MocapSettings
    from tracking.tracker import BallTracker

    seed, policy = job
    throw = _worker["retimer"].retime(policy)
    if not isinstance(throw, RetimedThrow):
        return None
    result = _worker["emulator"].execute(throw.trajectory, throw.release_time)
    if result.landed_on != "floor":
        return None
    truth = GroundTruth.from_throw(result, _worker["kinematics"], throw_id=1)
    row = {"contacts": [c.kind for c in result.contacts]}
    for name, overrides in SETTINGS.items():
        settings = MocapSettings(seed=seed, **overrides)
        with EmulatedMocap(_worker["model"], settings) as mocap:
            frames = mocap.capture(truth)
        tracker = BallTracker()
        final = None
        for frame in frames:
            events = [e for e in tracker.process(frame) if e.final]
            if events:
                final, delivered = events[0], frame.delivery_time
                break
        if final is None or final.outcome != LandingOutcome.LANDED:
            row[name] = {"outcome": None if final is None else final.outcome}
            continue
        row[name] = {
            "outcome": final.outcome,
            "error_m": float(np.linalg.norm(final.point - result.landing_point)),
            "sigma_m": final.uncertainty_m,
            "latency_s": float(delivered - result.landing_time),
        }
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--throws", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--drag", action="store_true", help="the ball flies with air drag")
    args = parser.parse_args()
    with np.load(shipped.REPERTOIRE) as data:
        policies = data["policies"]
    rng = np.random.default_rng(args.seed)
    # Draw extra: a few throws land on the robot or are not executable and are skipped.
    picks = rng.choice(len(policies), int(args.throws * 1.2) + 10, replace=False)
    jobs = [(args.seed * 100_000 + i, policies[i]) for i in picks]
    rows = []
    with (
        EngineSpec("local", args.workers).open(_start, (args.drag,)) as engine,
        tqdm(total=args.throws, desc="throws", unit="throw") as bar,
    ):
        for row in engine.map(_track, jobs):
            if row is not None:
                rows.append(row)
                bar.update()
            if len(rows) == args.throws:
                break
    print(f"{len(rows)} throws landed on the floor in the emulator")
    for name in SETTINGS:
        landed = [r[name] for r in rows if r[name]["outcome"] == "landed"]
        errors = np.array([r["error_m"] for r in landed]) * 100
        latency = np.array([r["latency_s"] for r in landed]) * 1e3
        sigma = np.array([r["sigma_m"] for r in landed]) * 100
        others = {}
        for r in rows:
            if r[name]["outcome"] != "landed":
                others[str(r[name]["outcome"])] = others.get(str(r[name]["outcome"]), 0) + 1
        for r in rows:
            if r[name]["outcome"] != "landed":
                print(f"  {name}: {r[name]['outcome']} on a throw with contacts {r['contacts']}")
        print(
            f"{name:<22} landed {len(landed)}/{len(rows)} (others {others}); error median "
            f"{np.median(errors):.2f} cm, p95 {np.percentile(errors, 95):.2f} cm, max "
            f"{errors.max():.2f} cm; reported 1-σ median {np.median(sigma):.2f} cm; touchdown → "
            f"event delivered median {np.median(latency):.1f} ms, p95 "
            f"{np.percentile(latency, 95):.1f} ms"
        )


if __name__ == "__main__":
    main()
