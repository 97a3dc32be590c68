"""Attempts to hit behind a wall the planner does not know, with and without obstacle evidence
(issue #16).

The demo's set-up (`gpn_hil.cli.demo`: the 1 m wall WALL, target (1.2, −1.0), τ = 0.1 m,
10 attempts, the planner's default model, 64 candidates per round), in-process but through the same
parts as the stack: each attempt's throw is resampled at the planner's 5 ms command period and
executed by the pybullet emulator with the wall standing; a robot contact is reported as the
emulator driver words it ("robot-obstacle: robot/<link> touched obstacle/wall at <t> s"); the
ball is seen by the emulated 120 Hz OptiTrack rig (cameras occluded by the wall) and judged by
the tracker's landing estimator, whose blocked point, height and uncertainty go to the retry
loop as the planner daemon passes them (`ExecutionDetail`). Only zenoh is left out.

For each seed the loop runs twice from the same seed: `infer=False` (a blocked ball teaches
nothing: the loop before issue #16) and `infer=True` (every blocked ball and robot collision
becomes an inferred region later candidates are kept out of). The first attempts are the same
throw. Both planners are measured: candidates as sampled (`--no-refine`, the stack tests'
planner) and refined onto the target (the daemon's default).

    python benchmarks/unknown_wall.py [--seeds 12] [--planners sampled refined]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter

import numpy as np
import torch

from gpn_hil import shipped
from gpn_hil.cli.demo import WALL
from gpn_hil.hil.planner_daemon import COMMAND_PERIOD, load_live_sampler
from gpn_hil.interface.landing import LandingOutcome
from gpn_hil.interface.requests import AttemptOutcome
from gpn_hil.planning.planner import CandidatePlanner, ExecutionDetail, Plan, RetryLoop
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.kinematics import ArmKinematics
from robot_emulator.world import BaxterEmulator
from tracking.ground_truth import GroundTruth
from tracking.mocap import EmulatedMocap
from tracking.tracker import BallTracker

TARGET = np.array([1.2, -1.0])
TAU = 0.1
BUDGET = 10


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=12)
    parser.add_argument("--planners", nargs="+", default=["sampled", "refined"])
    parser.add_argument(
        "--model", default=str(shipped.PLANNER_MODEL), help="(default: the planner's)"
    )
    parser.add_argument(
        "--sample-steps",
        type=int,
        help="a flow model's integration steps per sample (default: the planner daemon's)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = BaxterModel()
    sampler = load_live_sampler(args.model, args.sample_steps)  # as the planner daemon samples
    kinematics = ArmKinematics(model)
    throws = 0
    with BaxterEmulator(model=model) as emulator, EmulatedMocap(model, obstacles=(WALL,)) as rig:
        emulator.set_obstacles([WALL])

        def execute(number: int, plan: Plan) -> ExecutionDetail:
            nonlocal throws
            throws += 1
            sent = dataclasses.replace(plan.throw, period=COMMAND_PERIOD)
            result = emulator.execute(sent.trajectory, sent.release_time)
            hits = [c for c in result.contacts if c.kind in ("robot-self", "robot-obstacle")]
            if hits:
                c = hits[0]
                reason = f"{c.kind}: {c.first} touched {c.second} at {c.time:.3f} s"
                return ExecutionDetail(number, AttemptOutcome.ROBOT_COLLISION, None, reason)
            tracker = BallTracker()
            frames = rig.capture(GroundTruth.from_throw(result, kinematics, throw_id=number))
            event = next(
                (e for f in frames for e in tracker.process(f) if e.final),
                tracker.check_timeout(frames[-1].capture_time + 10.0) if frames else None,
            )
            if event is None or event.outcome == LandingOutcome.NOT_OBSERVED:
                return ExecutionDetail(
                    number, AttemptOutcome.NOT_OBSERVED, None, "the tracker lost the ball"
                )
            if event.outcome == LandingOutcome.BLOCKED:
                return ExecutionDetail(
                    number,
                    AttemptOutcome.BALL_BLOCKED,
                    event.point,
                    f"stopped at {event.height:.2f} m height",
                    event.height,
                    event.uncertainty_m,
                )
            return ExecutionDetail(number, AttemptOutcome.MISS, event.point, "")

        rows: dict[tuple[str, bool], list[tuple[bool, int, str, int]]] = {}
        start = time.monotonic()
        for name in args.planners:
            planner = CandidatePlanner(sampler, model, refine=name == "refined")
            for infer in (False, True):
                for seed in range(args.seeds):
                    loop = RetryLoop(planner, execute, TARGET, TAU, BUDGET, seed=seed, infer=infer)
                    hit = loop.run()
                    first = loop.attempts[0].outcome if loop.attempts else "-"
                    excluded = sum(loop.evidence.excluded.values()) if loop.evidence else 0
                    rows.setdefault((name, infer), []).append(
                        (hit, len(loop.attempts), str(first), excluded)
                    )
        elapsed = time.monotonic() - start
    print(
        f"unknown wall {WALL.center[:2]} h = {2 * WALL.half_extents[2]:.1f} m, target "
        f"{TARGET.tolist()}, τ = {TAU} m, budget {BUDGET}, {args.seeds} seeds; "
        f"{throws} throws in {elapsed:.0f} s"
    )
    header = f"{'planner':>8} {'evidence':>8} {'hits':>6} {'median':>6} {'mean':>5}"
    print(f"{header} {'after a miss':>12}  attempts to hit by seed (x: no hit), distribution")
    for name in args.planners:
        for infer in (False, True):
            chosen = rows[(name, infer)]
            attempts = [n for hit, n, _, _ in chosen if hit]
            by_seed = " ".join(str(n) if hit else "x" for hit, n, _, _ in chosen)
            counts = Counter(n if hit else "x" for hit, n, _, _ in chosen)
            spread = ", ".join(f"{k}: {counts[k]}" for k in sorted(counts, key=str))
            median = f"{np.median(attempts):.1f}" if attempts else "-"
            mean = f"{np.mean(attempts):.2f}" if attempts else "-"
            # The requests whose first throw failed: the only ones evidence can shorten.
            later = [n if hit else BUDGET + 1 for hit, n, first, _ in chosen if first != "hit"]
            after = f"{np.median(later):.1f} of {len(later)}" if later else "-"
            label = "on" if infer else "off"
            print(
                f"{name:>8} {label:>8} {len(attempts):>3}/{len(chosen):<2} {median:>6} "
                f"{mean:>5} {after:>12}  {by_seed}  {{{spread}}}"
            )
        firsts = Counter(first for _, _, first, _ in rows[(name, True)])
        excluded = [e for _, _, _, e in rows[(name, True)]]
        print(
            f"{'':>8} first attempts: {dict(firsts)}; candidates the regions kept out per "
            f"request: median {np.median(excluded):.0f}, max {max(excluded)}"
        )


if __name__ == "__main__":
    main()
