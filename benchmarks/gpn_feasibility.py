"""Where a generative model's raw samples fail, before anything is executed.

For Experiment 1's 5×5 grid (`gpn_hil.experiments.context.target_grid`), 10 samples per
target from each checkpoint (as sampled: a model trained through the landing projection uses
it; `--project` forces it on for every model), and optionally refined onto the target
(`--refine`, `CandidateRefiner` with its defaults, as the experiments' GPN+R; the live planner
leaves the robot's own body to python-fcl). Per model, the share of samples that

- ruckig retimes (inside position, velocity, acceleration and jerk limits), and why the rest
  are refused (the joint that leaves the range, approach or follow-through); refined, also the
  share the refiner's own range proxy calls in range, and how many of those ruckig refuses;
  and how many of ruckig's refusals the training's range check (`TorchRangeCheck`, at margin 0:
  training keeps 0.05 rad) flags, and how many throws ruckig retimes it flags;
- python-fcl finds free of collisions (of all samples), and the first collision pairs;
- land within 1 cm of their aim by the forward model: the target, or where no ball touches
  down there clear of the robot's pedestal, the point beside it that the projection and
  the refiner aim at (`gpn_hil.throw.touchdown`; three of the grid's targets);
- pass all three ("good"), with the median flight diversity of the good ones per target.

This is what the experiments' "why it differs" lines measure for the raw protocol.

    python benchmarks/gpn_feasibility.py [--checkpoint gpn_hil/data/gpn_feasible.pt ...]
        [--project] [--refine] [--seed 0] [--sample-steps 8]
"""

from __future__ import annotations

import argparse
import collections
import re
from pathlib import Path

import numpy as np
import torch

from gpn_hil import shipped
from gpn_hil.experiments.context import target_grid
from gpn_hil.learning.generative import load_sampler
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.planning.refine import CandidateRefiner
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.measures import diversity
from gpn_hil.throw.torch_plan import TorchRangeCheck

PER_TARGET = 10
ON_TARGET_M = 0.01


def refusal_kind(reason: str) -> str:
    """'approach takes right_e0' etc. from a retimer's refusal, without the numbers."""
    match = re.match(r"the (approach|follow-through) takes (\w+)", reason)
    return f"{match.group(1)}: {match.group(2)}" if match else reason.split(",")[0][:60]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--checkpoint",
        nargs="+",
        default=[
            str(shipped.GPN_FEASIBLE),
            str(shipped.GPN_PROJECTION),
            str(shipped.GPN_PHYSICS),
            str(shipped.FLOW),
        ],
    )
    parser.add_argument("--project", action="store_true", help="landing projection on for all")
    parser.add_argument("--refine", action="store_true", help="refine onto the target first")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--sample-steps",
        type=int,
        help="a flow model's integration steps per sample (default: the checkpoint's)",
    )
    args = parser.parse_args()
    model = BaxterModel()
    forward, retimer, checker = ForwardModel(model), ThrowRetimer(model), CollisionChecker(model)
    refiner = CandidateRefiner(model)
    range_check = TorchRangeCheck(model, margin=0.0, dtype=torch.float64)
    with np.load(shipped.REPERTOIRE) as data:
        targets = target_grid(data["landing"], 5)
    aims = np.repeat([refiner.touchdown_points.aim(t) for t in targets], PER_TARGET, axis=0)
    for path in args.checkpoint:
        sampler = load_sampler(
            path, project=True if args.project else None, sample_steps=args.sample_steps
        )
        drawn = sampler.sample(targets, PER_TARGET, seed=args.seed).policies
        in_range_by_proxy = None
        if args.refine:
            per_target = zip(drawn, targets, strict=True)
            refined = [refiner.refine(p, t) for p, t in per_target]
            drawn = np.stack([r.policies for r in refined])
            in_range_by_proxy = np.concatenate([r.in_range for r in refined])
        policies = drawn.reshape(-1, 15)
        verdicts = retimer.retime_many(policies)
        retimed = np.array([isinstance(v, RetimedThrow) for v in verdicts])
        refusals = collections.Counter(
            refusal_kind(str(v)) for v in verdicts if not isinstance(v, RetimedThrow)
        )
        reports = checker.check_many([v for v in verdicts if isinstance(v, RetimedThrow)])
        free = np.zeros(len(policies), dtype=bool)
        free[np.flatnonzero(retimed)] = [r.collision_free for r in reports]
        pairs = collections.Counter(
            f"{r.events[0].kind} {r.events[0].first}–{r.events[0].second}"
            for r in reports
            if not r.collision_free
        )
        prediction = forward.predict(policies, validate=False)
        on_target = np.linalg.norm(prediction.landing - aims, axis=1) <= ON_TARGET_M
        good = (free & on_target).reshape(len(targets), PER_TARGET)
        flights = forward.ball_waypoints(prediction).reshape(len(targets), PER_TARGET, -1, 3)
        spread = np.median([diversity(f[g]) for f, g in zip(flights, good, strict=True)])
        label = f"{Path(path).name}{' + projection' if sampler.project else ''}"
        label += " + refinement" if args.refine else ""
        print(
            f"{label}: retimed {retimed.mean():.1%}, fcl-free {free.mean():.1%}, on its aim "
            f"(≤ {ON_TARGET_M * 100:g} cm, forward model) {on_target.mean():.1%}, all three "
            f"{good.mean():.1%}, diversity of those {spread:.3f} m (median per target)"
        )
        flagged = range_check.shortfall(torch.as_tensor(policies)).numpy() > 0
        print(
            f"  the training's range check (gpn_hil.throw.torch_plan) at margin 0: flags "
            f"{np.sum(flagged & ~retimed)} of the {np.sum(~retimed)} ruckig refuses, and "
            f"{np.sum(flagged & retimed)} it retimes"
        )
        if in_range_by_proxy is not None:
            # What the refiner steers by (the Eq. 3 approach and the follow-through inside the
            # range) against ruckig's verdict on the same throws.
            print(
                f"  the refiner's range proxy: {in_range_by_proxy.mean():.1%} in range, of which "
                f"ruckig refuses {np.sum(in_range_by_proxy & ~retimed)}"
            )
        for name, counter in (("refused", refusals), ("first collisions", pairs)):
            top = ", ".join(f"{kind} {count}" for kind, count in counter.most_common(4))
            print(f"  {name} ({sum(counter.values())} of {len(policies)}): {top or 'none'}")


if __name__ == "__main__":
    main()
