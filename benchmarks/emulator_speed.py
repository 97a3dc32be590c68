"""Emulator throughput: full throws (arm motion + flight) per second on one core, fast mode.

Target: ≥ 5 throws/s per core. Reports clean throws (no robot contact, what a
planner sends) and unfiltered random valid policies (many hit the body, which costs contact
solving), plus the bare physics step time for scale.

    python benchmarks/emulator_speed.py [--throws 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pybullet as pb

from gpn_hil.motion.trajectory import throw_trajectory
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.policy import sample_valid_policies
from robot_emulator.world import BaxterEmulator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--throws", type=int, default=60)
    args = parser.parse_args()
    model = BaxterModel()
    policies = sample_valid_policies(args.throws, model, np.random.default_rng(0))
    plans = [throw_trajectory(p, model) for p in policies]
    with BaxterEmulator(model=model) as emulator:
        start = time.perf_counter()
        results = [emulator.execute(*plan) for plan in plans]
        random_rate = len(plans) / (time.perf_counter() - start)
        clean = [
            plan
            for plan, r in zip(plans, results, strict=True)
            if not any(c.kind in ("robot-self", "ball-robot") for c in r.contacts)
        ]
        # Clean throws are rare among uniform random policies; repeat them to time enough work.
        repeated = (clean * (1 + args.throws // max(len(clean), 1)))[: args.throws]
        start = time.perf_counter()
        clean_results = [emulator.execute(*plan) for plan in repeated]
        clean_rate = len(repeated) / (time.perf_counter() - start)
        simulated = np.mean([r.arm_times[-1] for r in clean_results])
        start = time.perf_counter()
        for _ in range(2000):
            pb.stepSimulation(physicsClientId=emulator.physics_client)
        step_ms = (time.perf_counter() - start) / 2
    print(
        f"clean throws ({len(clean)} distinct): {clean_rate:.2f} throws/s, "
        f"{simulated:.2f} s simulated each -> {clean_rate * simulated:.1f}x real time; "
        f"target 5 -> ratio {clean_rate / 5:.2f}x"
    )
    print(
        f"random valid policies: {random_rate:.2f} throws/s "
        f"({len(plans) - len(clean)} of {len(plans)} touch the robot)"
    )
    print(f"bare physics step at rest: {step_ms:.3f} ms")


if __name__ == "__main__":
    main()
