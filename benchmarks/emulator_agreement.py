"""Emulator vs forward model: where do 1,000 random valid throws land, in each?

Draws random valid policies (uniform in Baxter's limits, Eq. 3 plan inside position and velocity
limits), predicts each landing with the batched forward model, executes each throw in the
pybullet emulator (one process per core), and prints the landing-error distribution: over all
throws, and split by what the forward model does not model (robot self-contact, which stops the
arm; the ball hitting the robot after release). Target: 95th percentile ≤ 2 cm on throws that
touch nothing but the floor.

    python benchmarks/emulator_agreement.py [--count 1000] [--seed 0] [--workers 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from tqdm import tqdm

from gpn_hil.compute import EngineSpec
from gpn_hil.motion.trajectory import throw_trajectory
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.policy import sample_valid_policies
from robot_emulator.world import BaxterEmulator

_emulator: BaxterEmulator | None = None


def _start_worker() -> None:
    global _emulator
    _emulator = BaxterEmulator()


def _execute(policy: np.ndarray) -> tuple[np.ndarray, set[str], np.ndarray, np.ndarray]:
    trajectory, release = throw_trajectory(policy, _emulator.model)
    result = _emulator.execute(trajectory, release)
    landing = result.landing_point if result.landing_point is not None else np.full(2, np.nan)
    return (
        landing,
        {c.kind for c in result.contacts},
        result.release_velocity,
        result.release_position,
    )


def _describe(label: str, errors: np.ndarray) -> str:
    if len(errors) == 0:
        return f"{label}: none"
    q = np.percentile(errors, [50, 95]) * 100
    return (
        f"{label} (n={len(errors)}): median {q[0]:.2f} cm, 95th pct {q[1]:.2f} cm, "
        f"max {errors.max() * 100:.2f} cm"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    model = BaxterModel()
    policies = sample_valid_policies(args.count, model, np.random.default_rng(args.seed))
    prediction = ForwardModel(model).predict(policies)
    start = time.perf_counter()
    with EngineSpec("local", args.workers).open(_start_worker) as engine:
        outcomes = list(
            tqdm(
                engine.map(_execute, policies, chunksize=4),
                total=args.count,
                mininterval=2,
                desc="throws",
                unit="throw",
            )
        )
    elapsed = time.perf_counter() - start
    landing = np.array([o[0] for o in outcomes])
    kinds = [o[1] for o in outcomes]
    release_velocity = np.array([o[2] for o in outcomes])
    errors = np.linalg.norm(landing - prediction.landing, axis=1)
    self_contact = np.array(["robot-self" in k for k in kinds])
    ball_robot = np.array(["ball-robot" in k for k in kinds])
    clean = ~self_contact & ~ball_robot
    velocity_error = np.linalg.norm(release_velocity - prediction.release_velocity, axis=1)
    print(
        f"{args.count} random valid policies, seed {args.seed}, {args.workers} workers, "
        f"{elapsed:.0f} s ({args.count / elapsed:.1f} throws/s)"
    )
    print(_describe("all throws", errors))
    print(_describe("floor only, no robot contact", errors[clean]))
    print(_describe("robot self-contact (arm blocked)", errors[self_contact]))
    print(_describe("ball hit the robot, no self-contact", errors[ball_robot & ~self_contact]))
    print(
        f"release speed error on clean throws: median {np.median(velocity_error[clean]) * 1e3:.1f}"
        f" mm/s, max {velocity_error[clean].max() * 1e3:.1f} mm/s"
    )
    if clean.any():
        p95 = np.percentile(errors[clean], 95)
        print(f"target: 95th pct ≤ 2 cm on clean throws -> {'met' if p95 <= 0.02 else 'NOT met'}")


if __name__ == "__main__":
    main()
