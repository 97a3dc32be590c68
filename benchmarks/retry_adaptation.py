"""Attempts-to-hit with and without learning from the observed misses (issue #7 item 4, #16 item 3).

Random targets come from the shipped repertoire's landing area. Unless `--no-walls`, half of
them stand behind a random wall between robot and target
(`gpn_hil.motion.obstacles.wall_between`, the paper's IV.D set-up), which the planner does not
know about. The retry loop (`gpn_hil.planning.planner.RetryLoop`, 64 candidates per round from
`--model`, obstacle evidence off: that is benchmarks/unknown_wall.py's) runs once per method
with the same seed:

- none: adapt=False resamples at c = target (the paper);
- shift: adapt=True shifts c by the observed miss (per request);
- session: adapt=True with one `LandingCorrection` for the session: every attempt, the first
  of a later request too, plans for target − the distance-weighted mean residual of the
  session's landed throws.

Each attempt is executed in the pybullet emulator, with `--reality-gap PRESET` (e.g. "baxter")
switched on: one emulator session (one `--gap-seed`) serves all targets of a method, as one lab
session would; each method gets a fresh session with the same seed. The landing is the
emulator's touchdown point; the tracker's error (0.1 mm median) does not matter here.

    python benchmarks/retry_adaptation.py [--targets 20] [--tolerance 0.1 0.05] [--budget 10]
        [--model gpn_hil/data/flow.pt (default: the planner's)] [--reality-gap [baxter]]
        [--gap-seed 0 1 ..]
        [--no-walls] [--planner refine|sampled|both] [--methods none shift session]
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from gpn_hil import shipped
from gpn_hil.hil.planner_daemon import load_live_sampler
from gpn_hil.interface.requests import AttemptOutcome
from gpn_hil.motion.obstacles import wall_between
from gpn_hil.planning.planner import CandidatePlanner, LandingCorrection, RetryLoop
from gpn_hil.robot.baxter import BaxterModel
from robot_emulator.reality_gap import RealityGap
from robot_emulator.world import BaxterEmulator, EmulatorConfig

METHODS = ("none", "shift", "session")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--tolerance", type=float, nargs="+", default=[0.1, 0.05])
    parser.add_argument("--budget", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--model", default=str(shipped.PLANNER_MODEL), help="(default: the planner's)"
    )
    parser.add_argument(
        "--reality-gap",
        nargs="?",
        const="baxter",
        default=None,
        metavar="PRESET",
        help="switch the emulator's reality gap on (a preset, default 'baxter'); off by default",
    )
    parser.add_argument("--gap-seed", type=int, nargs="+", default=[0])
    parser.add_argument("--no-walls", action="store_true", help="open floor only")
    parser.add_argument("--planner", choices=("refine", "sampled", "both"), default="refine")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    args = parser.parse_args()
    model = BaxterModel()
    sampler = load_live_sampler(args.model)  # as the planner daemon samples
    modes = {"refine": (True,), "sampled": (False,), "both": (True, False)}[args.planner]
    planners = {refine: CandidatePlanner(sampler, model, refine=refine) for refine in modes}
    with np.load(shipped.REPERTOIRE) as data:
        landing = data["landing"][np.isfinite(data["landing"]).all(axis=1)]
    rng = np.random.default_rng(args.seed)
    targets = landing[rng.choice(len(landing), args.targets, replace=False)]
    walls = [
        wall_between(t, rng) if k % 2 and np.linalg.norm(t) > 0.8 else None
        for k, t in enumerate(targets)
    ]
    if args.no_walls:
        walls = [None] * len(targets)
    gap_seeds: list[int | None] = list(args.gap_seed) if args.reality_gap else [None]
    # (gap seed, planner, τ, walled, method, hit, attempts)
    rows: list[tuple] = []
    runs = [
        (gap_seed, refine, method)
        for gap_seed in gap_seeds
        for refine in modes
        for method in args.methods
    ]
    progress = tqdm(total=len(runs) * len(targets) * len(args.tolerance), desc="requests")
    for gap_seed, refine, method in runs:
        gap = (
            RealityGap.preset(args.reality_gap, gap_seed or 0) if args.reality_gap else RealityGap()
        )
        correction = LandingCorrection() if method == "session" else None
        config = EmulatorConfig(reality_gap=gap)
        with BaxterEmulator(config, model=model) as emulator:

            def execute(number, plan, emulator=emulator):
                result = emulator.execute(plan.throw.trajectory, plan.throw.release_time)
                if any(c.kind in ("robot-self", "robot-obstacle") for c in result.contacts):
                    return number, AttemptOutcome.ROBOT_COLLISION, None, "contact"
                if result.landed_on.startswith("obstacle/"):
                    return number, AttemptOutcome.BALL_BLOCKED, result.landing_point, "wall"
                return number, AttemptOutcome.MISS, result.landing_point, ""

            for t_index, tolerance in enumerate(args.tolerance):
                for k, (target, wall) in enumerate(zip(targets, walls, strict=True)):
                    emulator.set_obstacles([wall] if wall is not None else [])
                    loop = RetryLoop(
                        planners[refine],
                        execute,
                        target,
                        tolerance,
                        args.budget,
                        adapt=method != "none",
                        seed=t_index * len(targets) + k,
                        infer=False,
                        correction=correction,
                    )
                    hit = loop.run()
                    rows.append(
                        (
                            gap_seed,
                            refine,
                            tolerance,
                            wall is not None,
                            method,
                            hit,
                            len(loop.attempts),
                        )
                    )
                    progress.update()
    progress.close()
    walled_count = sum(w is not None for w in walls)
    gap_text = (
        f"reality gap {args.reality_gap!r}, gap seed(s) {', '.join(map(str, gap_seeds))}"
        if args.reality_gap
        else "no reality gap"
    )
    print(
        f"{args.targets} targets ({walled_count} behind a wall), budget {args.budget}, {gap_text}"
    )
    header = (
        f"{'gap seed':>8} {'planner':>8} {'τ':>5} {'walls':>5} {'method':>8} "
        f"{'≤1':>6} {'≤2':>6} {'≤3':>6} {'budget':>6} {'mean':>5}"
    )
    print(header)
    seed_groups = [[s] for s in gap_seeds] + ([gap_seeds] if len(gap_seeds) > 1 else [])
    for seeds in seed_groups:
        seed_text = "all" if len(seeds) > 1 else ("-" if seeds[0] is None else str(seeds[0]))
        for refine in modes:
            for tolerance in args.tolerance:
                for walled in sorted({w is not None for w in walls}):
                    for method in args.methods:
                        chosen = [
                            r
                            for r in rows
                            if r[0] in seeds
                            and r[1] == refine
                            and r[2] == tolerance
                            and r[3] == walled
                            and r[4] == method
                        ]
                        hits = [r[6] for r in chosen if r[5]]
                        within = [f"{sum(a <= n for a in hits)}/{len(chosen)}" for n in (1, 2, 3)]
                        mean = f"{np.mean(hits):.2f}" if hits else "-"
                        print(
                            f"{seed_text:>8} {'refine' if refine else 'sampled':>8} "
                            f"{tolerance:>5} {'yes' if walled else 'no':>5} {method:>8} "
                            + " ".join(f"{w:>6}" for w in within)
                            + f" {f'{len(hits)}/{len(chosen)}':>6} {mean:>5}"
                        )


if __name__ == "__main__":
    main()
