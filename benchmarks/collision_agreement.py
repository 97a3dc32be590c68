"""python-fcl checker vs the emulator's contact report on random plans in random obstacle maps.

For each of N random valid, retimable policies, a random occlusion map (rate 1–8 %, seeded per
plan) is drawn; the checker's verdict (collision-free or not, and the kind of the first
collision) is compared with what the 1 kHz pybullet emulator reports when it executes the plan.
Target (issue #3): ≥ 99 % agreement on 1,000 plans. Disagreements are listed.

    python benchmarks/collision_agreement.py [--plans 1000] [--workers 2]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
from tqdm import tqdm

from gpn_hil.compute import EngineSpec
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.obstacles import OcclusionSettings, random_occlusion_map, robot_keep_out
from gpn_hil.motion.retiming import RetimingRefusedError, ThrowRetimer
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.policy import sample_valid_policies
from robot_emulator.world import BaxterEmulator

_state: dict = {}


def _start_worker() -> None:
    model = BaxterModel()
    _state.update(
        model=model,
        emulator=BaxterEmulator(model=model),
        checker=CollisionChecker(model),
        retimer=ThrowRetimer(model),
        keep_out=tuple(tuple(v) for v in robot_keep_out(model)),
    )


def _compare(job: tuple[int, np.ndarray]) -> tuple[str | None, str | None, str]:
    index, policy = job
    rng = np.random.default_rng(10_000 + index)
    rate = rng.integers(1, 9) / 100
    obstacles = random_occlusion_map(
        OcclusionSettings(rate=rate, keep_out=_state["keep_out"]), rng
    ).obstacles
    plan = _state["retimer"].retime(policy)
    checker, emulator = _state["checker"], _state["emulator"]
    checker.set_obstacles(obstacles)
    emulator.set_obstacles(obstacles)
    report = checker.check(plan)
    result = emulator.execute(plan.trajectory, plan.release_time)
    contacts = [
        c for c in result.contacts if not (c.kind == "ball-floor" and c.time >= plan.release_time)
    ]
    first_emulated = contacts[0] if contacts else None
    fcl_kind = report.first.kind if report.first else None
    emu_kind = first_emulated.kind if first_emulated else None
    detail = (
        f"plan {index}: fcl {report.first} | emulator {first_emulated}"
        if (fcl_kind is None) != (emu_kind is None)
        else ""
    )
    return fcl_kind, emu_kind, detail


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plans", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    model = BaxterModel()
    retimer = ThrowRetimer(model)
    policies = []
    for policy in sample_valid_policies(3 * args.plans, model, np.random.default_rng(args.seed)):
        try:
            retimer.retime(policy)
        except RetimingRefusedError:
            continue
        policies.append(policy)
        if len(policies) == args.plans:
            break
    start = time.perf_counter()
    with EngineSpec("local", args.workers).open(_start_worker) as engine:
        rows = list(
            tqdm(
                engine.map(_compare, enumerate(policies), chunksize=4),
                total=len(policies),
                mininterval=2,
                desc="plans",
            )
        )
    elapsed = time.perf_counter() - start
    verdict = np.array([(f is None) == (e is None) for f, e, _ in rows])
    kinds = np.array([f == e for f, e, _ in rows])
    print(f"{len(rows)} plans in random 1-8 % occlusion maps, {elapsed:.0f} s")
    print(
        f"collision-free verdict agrees: {verdict.mean() * 100:.1f} % "
        f"({(~verdict).sum()} disagreements); target 99 %"
    )
    print(f"first-collision kind agrees too: {kinds.mean() * 100:.1f} %")
    print("emulator first contact kinds:", dict(Counter(e or "none" for _, e, _ in rows)))
    print("checker first collision kinds:", dict(Counter(f or "none" for f, _, _ in rows)))
    for _, _, detail in rows:
        if detail:
            print("  " + detail)


if __name__ == "__main__":
    main()
