"""Planner-side cost of one candidate: ruckig retiming + full python-fcl collision check.

Targets (issue #3): one plan ≤ 2 ms; a batch of 64 candidates ≤ 100 ms (retimed one by one, then
checked together with `CollisionChecker.check_many`, as a planner would). Random valid policies
in a random 5 % occlusion map; refused and accepted candidates both count.

    python benchmarks/retime_collision_speed.py [--plans 500]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import OcclusionSettings, random_occlusion_map, robot_keep_out
from gpn_hil.motion.retiming import RetimingRefusedError, ThrowRetimer, executable
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.policy import sample_valid_policies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plans", type=int, default=500)
    args = parser.parse_args()
    model = BaxterModel()
    keep_out = tuple(tuple(v) for v in robot_keep_out(model))
    obstacles = random_occlusion_map(
        OcclusionSettings(rate=0.05, keep_out=keep_out), np.random.default_rng(0)
    ).obstacles
    retimer = ThrowRetimer(model)
    checker = CollisionChecker(model, obstacles)
    policies = sample_valid_policies(args.plans, model, np.random.default_rng(1))

    def one(policy: np.ndarray) -> tuple[float, float, bool]:
        start = time.perf_counter()
        try:
            plan = retimer.retime(policy)
        except RetimingRefusedError:
            return time.perf_counter() - start, 0.0, False
        middle = time.perf_counter()
        free = checker.check(plan).collision_free
        return middle - start, time.perf_counter() - middle, free

    one(policies[0])
    timings = np.array([one(p)[:2] for p in policies])
    total = timings.sum(axis=1)
    batches = []
    for k in range(0, len(policies) - 63, 64):
        start = time.perf_counter()
        plans = executable(retimer.retime_many(policies[k : k + 64]))
        checker.check_many(plans)
        batches.append(time.perf_counter() - start)
    print(f"{len(obstacles)} obstacles; {args.plans} random valid policies")
    print(f"retime: median {np.median(timings[:, 0]) * 1e3:.2f} ms")
    print(f"collision check: median {np.median(timings[:, 1]) * 1e3:.2f} ms")
    print(
        f"retime + check per plan: median {np.median(total) * 1e3:.2f} ms, "
        f"p95 {np.percentile(total, 95) * 1e3:.2f} ms; target 2 ms -> ratio "
        f"{np.median(total) * 1e3 / 2:.2f}x the target"
    )
    print(
        f"batch of 64: median {np.median(batches) * 1e3:.0f} ms over {len(batches)} batches; "
        f"target 100 ms -> ratio {np.median(batches) * 1e3 / 100:.2f}x the target"
    )


if __name__ == "__main__":
    main()
