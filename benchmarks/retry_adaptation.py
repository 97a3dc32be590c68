"""Attempts-to-hit with and without learning from the observed miss (issue #7 item 4).

Random targets come from the shipped repertoire's landing area. Half of them stand behind a
random wall between robot and target (`gpn_hil.motion.obstacles.wall_between`, the paper's
IV.D set-up), which the planner does not know about. The retry loop
(`gpn_hil.planning.planner.RetryLoop`,
64 candidates per round from `--model`) runs twice with the same seed:

- adapt=False resamples at c = target (the paper);
- adapt=True shifts c by the observed miss.

Each attempt is executed in the pybullet emulator. The landing is the emulator's touchdown
point; the tracker's error (0.1 mm median) does not matter here.

    python benchmarks/retry_adaptation.py [--targets 20] [--tolerance 0.1 0.05] [--budget 10]
        [--model gpn_hil/data/flow.pt]
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from gpn_hil import shipped
from gpn_hil.interface.requests import AttemptOutcome
from gpn_hil.learning.generative import load_sampler
from gpn_hil.motion.obstacles import wall_between
from gpn_hil.planning.planner import CandidatePlanner, RetryLoop
from gpn_hil.robot.baxter import BaxterModel
from robot_emulator.world import BaxterEmulator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--tolerance", type=float, nargs="+", default=[0.1, 0.05])
    parser.add_argument("--budget", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model", default=str(shipped.FLOW))
    args = parser.parse_args()
    model = BaxterModel()
    planner = CandidatePlanner(load_sampler(args.model), model)
    with np.load(shipped.REPERTOIRE) as data:
        landing = data["landing"][np.isfinite(data["landing"]).all(axis=1)]
    rng = np.random.default_rng(args.seed)
    targets = landing[rng.choice(len(landing), args.targets, replace=False)]
    walls = [
        wall_between(t, rng) if k % 2 and np.linalg.norm(t) > 0.8 else None
        for k, t in enumerate(targets)
    ]
    rows = []
    with BaxterEmulator(model=model) as emulator:

        def execute(number, plan):
            result = emulator.execute(plan.throw.trajectory, plan.throw.release_time)
            if any(c.kind in ("robot-self", "robot-obstacle") for c in result.contacts):
                return number, AttemptOutcome.ROBOT_COLLISION, None, "contact"
            if result.landed_on.startswith("obstacle/"):
                return number, AttemptOutcome.BALL_BLOCKED, result.landing_point, "wall"
            return number, AttemptOutcome.MISS, result.landing_point, ""

        jobs = [
            (t, w, tol, adapt)
            for tol in args.tolerance
            for t, w in zip(targets, walls, strict=True)
            for adapt in (False, True)
        ]
        for k, (target, wall, tolerance, adapt) in enumerate(tqdm(jobs, desc="requests")):
            emulator.set_obstacles([wall] if wall is not None else [])
            loop = RetryLoop(
                planner, execute, target, tolerance, args.budget, adapt=adapt, seed=k // 2
            )
            hit = loop.run()
            rows.append((tolerance, wall is not None, adapt, hit, len(loop.attempts)))
    walled_count = sum(w is not None for w in walls)
    print(f"{args.targets} targets ({walled_count} behind a wall), budget {args.budget}")
    print(f"{'τ':>5} {'walls':>6} {'retry':>10} {'hits':>6} {'attempts to hit':>16} {'median':>7}")
    for tolerance in args.tolerance:
        for walled in (False, True):
            for adapt in (False, True):
                chosen = [r for r in rows if r[0] == tolerance and r[1] == walled and r[2] == adapt]
                hits = [r[4] for r in chosen if r[3]]
                label = "adaptive" if adapt else "resample"
                mean = f"{np.mean(hits):.2f}" if hits else "-"
                median = f"{np.median(hits):.1f}" if hits else "-"
                share = f"{len(hits)}/{len(chosen)}"
                wall_text = "yes" if walled else "no"
                print(
                    f"{tolerance:>5} {wall_text:>6} {label:>10} {share:>6} {mean:>16} {median:>7}"
                )


if __name__ == "__main__":
    main()
