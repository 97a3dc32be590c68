"""`gpn-hil demo`: the stack end to end, on its built-in defaults.

Brings up the router, the arm driver (pybullet Baxter), the tracker (emulated OptiTrack) and
the planner (its default model, the experiments' GPN), places a 1 m wall in the world, and asks
for three throws:

1. a target in the open;
2. a target behind the wall, the wall unknown to the planner: attempts that hit the wall are
   seen by the tracker as blocked; each blocked ball becomes an inferred obstacle region, and
   the planner drops the candidates that would fly through it before the next throw;
3. the same target with the wall known: the planner's python-fcl check removes the candidates
   that would hit it before anything is thrown.

Every attempt is printed as it happens, then the obstacle evidence the planner used (each
inferred region and how many candidates it excluded); a PNG per target (with the regions) is
written, and the stack is shut down.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from gpn_hil.interface.requests import RequestStatus
from gpn_hil.motion.obstacles import BoxObstacle, ObstacleMap

WALL = BoxObstacle("wall", (0.98, -1.11, 0.5), (0.03, 0.35, 0.5), yaw=0.46)
TARGETS = (
    ("open floor", (1.5, 0.0), None),
    ("behind the wall, wall unknown to the planner", (1.2, -1.0), None),
    ("behind the wall, wall known to the planner", (1.2, -1.0), ObstacleMap((WALL,))),
)


def run_demo(out: Path, fast: bool = False, model: str | None = None, seed: int = 0) -> int:
    """Run the demo (planner sampling seeded by `seed`); 0 if every target was hit."""
    from gpn_hil.cli.plots import plot_attempts
    from gpn_hil.hil.operator import Operator
    from gpn_hil.hil.stack import DaemonError, local_stack
    from gpn_hil.interface.bus import open_session

    start = time.monotonic()
    print("bringing up the stack: router, gpn-hil-driver, gpn-hil-tracker, gpn-hil-planner ...")
    outcomes = []
    try:
        with (
            local_stack(fast=fast, model=model) as endpoint,
            open_session(connect=[endpoint]) as session,
        ):
            # local_stack returns once the router routes to every daemon, and the operator
            # waits for a matching subscriber before each put: no pause to let them connect.
            operator = Operator(session)
            operator.place_obstacles(ObstacleMap((WALL,)))
            print(
                f"stack up on {endpoint} after {time.monotonic() - start:.1f} s; a 1 m wall "
                f"stands at ({WALL.center[0]:.2f}, {WALL.center[1]:.2f})"
            )
            for number, (name, target, known) in enumerate(TARGETS, start=1):
                print(f"\ntarget {number}: ({target[0]:+.2f}, {target[1]:+.2f}), {name}, τ = 0.1 m")
                result, attempts = operator.throw(
                    target,
                    0.1,
                    10,
                    known,
                    on_attempt=lambda a: print(a.summary(), flush=True),
                    seed=seed + number,
                )
                evidence = operator.evidence
                if evidence is not None and (evidence.regions or evidence.notes):
                    print("obstacle evidence:")
                    print("\n".join(evidence.summary()), flush=True)
                path = plot_attempts(
                    np.asarray(target),
                    0.1,
                    attempts,
                    out / f"target{number}.png",
                    (WALL,),
                    title=f"target {number}: {name}",
                    evidence=evidence,
                    result=result,
                )
                outcomes.append((number, name, result, path))
            operator.close()
    except (DaemonError, ConnectionError) as exc:  # a daemon down; no obstacle subscriber
        print(f"error: {exc}")
        return 1
    print("\noutcome:")
    for number, name, result, path in outcomes:
        print(f"  target {number} ({name}): {result.describe()}  [{path}]")
    print(f"demo took {time.monotonic() - start:.0f} s")
    return 0 if all(r.status == RequestStatus.HIT for _, _, r, _ in outcomes) else 1
