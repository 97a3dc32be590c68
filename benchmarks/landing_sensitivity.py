"""Which of Experiment 1's targets are fragile: how far the live planner's throws land when the
arm is a little off at release, against where the committed stack columns went wrong.

For each target of Experiment 1's grid and seeds 0 … n − 1 (the throws `gpn-hil experiment 1r`
sends: the live planner's, its default model, refined, one attempt), the drag-free landing's
shift, by the forward model, when at release

- the joints move 10 % slower or faster than commanded, each joint drawn independently
  (N(0, 10 %) of its speed; the median over 200 draws): what a robot that infers velocity from
  position commands gets wrong (`docs/real_arms.md`: 14 % median, 30 % at most, in POSITION
  mode at 100 Hz); and
- the gripper opens 10 ms late, the arm following its follow-through meanwhile (the reality
  gap's mean release delay, `robot_emulator/reality_gap.py`).

Printed per target with each committed column's landing RMSE (`report/results.json`,
experiment "1r"), the medians over the targets with the throws' diversity (as Experiment 1
measures it, from their forward-model flights), and the rank correlation of each column's RMSE
with each sensitivity: a column whose errors rank with it errs most where the throws are
fragile. `--robust` takes the
robust planner's throws instead (`gpn-hil-planner --robust`), against the column that threw
them ("baxter+gap+robust"). Offline, seconds.

    python benchmarks/landing_sensitivity.py [--results report/results.json] [--model CKPT]
        [--robust]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from gpn_hil import shipped
from gpn_hil.experiments.through_stack import COLUMNS
from gpn_hil.hil.planner_daemon import load_live_sampler
from gpn_hil.interface.requests import AttemptOutcome
from gpn_hil.motion.retiming import RetimedThrow
from gpn_hil.planning.planner import CandidatePlanner, Plan, RetryLoop
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.measures import diversity
from gpn_hil.throw.policy import POSITIONS, RELEASE_TIME, VELOCITIES

VELOCITY_ERROR = 0.10  # relative, per joint (sd)
RELEASE_DELAY_S = 0.010
DRAWS = 200


def planned_throw(planner: CandidatePlanner, target: np.ndarray, seed: int) -> RetimedThrow:
    """The throw the live planner sends first for a one-attempt request (as the stack's)."""
    plans: list[Plan] = []

    def execute(number: int, plan: Plan):
        plans.append(plan)
        return 0, AttemptOutcome.MISS, plan.predicted, ""

    RetryLoop(planner, execute, target, 0.1, 1, adapt=False, seed=seed).run()
    return plans[0].throw


def shifts(forward: ForwardModel, throw: RetimedThrow, rng: np.random.Generator) -> tuple:
    """(median landing shift under the velocity error, shift under the late release), m."""
    policy = throw.policy
    base = forward.predict(policy, validate=False).landing[0]
    scaled = np.repeat(policy[None], DRAWS, axis=0)
    scaled[:, VELOCITIES] *= 1.0 + VELOCITY_ERROR * rng.standard_normal((DRAWS, 7))
    moved = forward.predict(scaled, validate=False).landing
    late = throw.release_time + RELEASE_DELAY_S
    q, qd, _ = throw.sample(np.array([late]))
    delayed = policy.copy()
    delayed[POSITIONS], delayed[VELOCITIES], delayed[RELEASE_TIME] = q[0], qd[0], late
    after = forward.predict(delayed, validate=False).landing[0]
    return (
        float(np.median(np.linalg.norm(moved - base, axis=1))),
        float(np.linalg.norm(after - base)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("report/results.json"))
    parser.add_argument(
        "--model",
        default=str(shipped.PLANNER_MODEL),
        help="the planner's checkpoint (default: the planner's, which Experiment 1r throws)",
    )
    parser.add_argument(
        "--robust",
        action="store_true",
        help="the robust planner's throws (gpn-hil-planner --robust), against the columns that "
        "threw them",
    )
    args = parser.parse_args()
    experiment = json.loads(args.results.read_text())["experiments"]["1r"]
    targets = np.array(experiment["targets"], float)
    # Only the columns that threw these throws (the robust planner's differ from the rest).
    columns = {
        name: np.array(column["rmse_m_per_target"], float)
        for name, column in experiment["columns"].items()
        if name in COLUMNS and COLUMNS[name].robust == args.robust
    }
    torch.set_num_threads(1)  # as the planner daemon: the same draws, bit for bit
    model = BaxterModel()
    planner = CandidatePlanner(load_live_sampler(args.model), model, robust=args.robust)
    forward = ForwardModel(model)
    rng = np.random.default_rng(0)
    velocity, delay = np.zeros(len(targets)), np.zeros(len(targets))
    spread = np.zeros(len(targets))
    for index, target in enumerate(targets):
        throws = [
            planned_throw(planner, target, seed) for seed in range(experiment["throws_per_target"])
        ]
        per_throw = [shifts(forward, throw, rng) for throw in throws]
        velocity[index], delay[index] = np.mean(per_throw, axis=0)
        sent = forward.predict(np.array([throw.policy for throw in throws]), validate=False)
        spread[index] = diversity(forward.ball_waypoints(sent))
    names = list(columns)
    print(
        f"landing shift (cm, mean of {experiment['throws_per_target']} throws) for joint "
        f"speeds {100 * VELOCITY_ERROR:.0f} % off (median of {DRAWS} draws) and a "
        f"{1e3 * RELEASE_DELAY_S:.0f} ms late release; committed RMSE per column (cm)"
    )
    print(f"{'target':>16} {'speed':>6} {'late':>6}  " + " ".join(f"{n:>20}" for n in names))
    for index in np.argsort(-velocity):
        x, y = targets[index]
        cells = " ".join(f"{100 * columns[n][index]:20.1f}" for n in names)
        print(
            f"({x:+.2f}, {y:+.2f}) {100 * velocity[index]:6.1f} {100 * delay[index]:6.1f}  {cells}"
        )
    print(
        f"median over the targets: {100 * np.median(velocity):.1f} cm for the speeds, "
        f"{100 * np.median(delay):.1f} cm for the late release; the throws' diversity "
        f"(Experiment 1's, of their forward-model flights) {np.mean(spread):.3f} m mean, "
        f"{np.median(spread):.3f} m median"
    )
    print("rank correlation of each column's RMSE with the speed / the late-release shift:")
    for name in names:
        by_speed = spearmanr(velocity, columns[name])
        by_delay = spearmanr(delay, columns[name])
        print(
            f"  {name:>20}: {by_speed.statistic:+.2f} (p {by_speed.pvalue:.3f}) / "
            f"{by_delay.statistic:+.2f} (p {by_delay.pvalue:.3f})"
        )


if __name__ == "__main__":
    main()
