"""How many refined candidates get over Experiment 4's wall, by rounds of the refiner's arc lift.

Experiment 4's target and wall (read from a report's `results.json`), and `--samples` GPN
samples for that target (the GPN shipped before the feasibility term,
`gpn_hil/data/gpn_projection.pt`, whose numbers docs/models.md quotes; seed `--seed`), refined
with the wall known by `CandidateRefiner(lift_rounds=R)` for each R of `--rounds`
(0: the null-space steps alone). Per R it prints how many of the refined candidates
the proxies find clear of the wall, how many ruckig retimes, how many ruckig and python-fcl
pass and land within 1 cm by the forward model ("good"), how many of the first 10 are good
(the raw protocol's count, before execution), and the refinement's time (median of
`--repeats` after one untimed run).

    python benchmarks/wall_lift.py [--results report/results.json] [--samples 192]
        [--rounds 0 1 3 5 8] [--body | --no-body] [--seed 40] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from gpn_hil import shipped
from gpn_hil.learning.generative import load_sampler
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import BoxObstacle
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.planning.refine import CandidateRefiner
from gpn_hil.robot.baxter import BaxterModel

ON_TARGET_M = 0.01
RAW_THROWS = 10  # the experiment's `blocked_samples`


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("report/results.json"))
    parser.add_argument("--samples", type=int, default=192)
    parser.add_argument("--rounds", type=int, nargs="+", default=[0, 1, 3, 5, 8])
    parser.add_argument(
        "--body",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="steer off the robot's own torso and pedestal too (the experiments' GPN+R; the "
        "live planner leaves it to fcl)",
    )
    parser.add_argument("--seed", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=5, help="timed refinements per setting")
    args = parser.parse_args()

    setup = json.loads(args.results.read_text())["experiments"]["4"]["setup"]
    target, wall = np.array(setup["target"]), setup["wall"]
    box = BoxObstacle(wall["name"], tuple(wall["center"]), tuple(wall["half_extents"]), wall["yaw"])
    model = BaxterModel()
    samples = load_sampler(shipped.GPN_PROJECTION).sample(
        target[None], args.samples, seed=args.seed
    )
    retimer, checker = ThrowRetimer(model), CollisionChecker(model, (box,))
    print(
        f"target {np.round(target, 3).tolist()}, wall {2 * wall['half_extents'][2]:.2f} m tall, "
        f"{args.samples} GPN samples, body {'on' if args.body else 'off'}"
    )
    print("rounds  proxy-clear  retimed  good  good-of-first-10  refine ms")
    for rounds in args.rounds:
        refiner = CandidateRefiner(model, avoid_body=args.body, lift_rounds=rounds)
        refined = refiner.refine(samples.policies[0], target, (box,))  # untimed: warms up
        times = []
        for _ in range(args.repeats):
            began = time.perf_counter()
            refiner.refine(samples.policies[0], target, (box,))
            times.append(time.perf_counter() - began)
        elapsed = float(np.median(times))
        throws = retimer.retime_many(refined.policies)
        retimed = [i for i, t in enumerate(throws) if isinstance(t, RetimedThrow)]
        reports = checker.check_many([throws[i] for i in retimed])
        good = np.zeros(len(throws), dtype=bool)
        good[retimed] = [r.collision_free for r in reports]
        good &= refined.error <= ON_TARGET_M
        print(
            f"{rounds:6d}  {int((refined.clearance >= 0).sum()):11d}  {len(retimed):7d}  "
            f"{int(good.sum()):4d}  {int(good[:RAW_THROWS].sum()):16d}  {1e3 * elapsed:9.0f}"
        )


if __name__ == "__main__":
    main()
