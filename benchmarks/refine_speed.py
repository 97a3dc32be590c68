"""Cost and effect of refining sampled candidates (`gpn_hil.planning.refine.CandidateRefiner`).

Target: sampling 64 candidates and refining them onto the target ≤ 10 ms median on the
development machine (2 shared cores), refinement alone well under that, and a landing error
after refinement ≤ 1 cm for candidates that start within 0.5 m. The refiner is the live
planner's (the robot's own body left to python-fcl); `--with-body` times the experiments' GPN+R
refiner, which also steers off the torso and the pedestal.

For ≥ 50 targets drawn from the shipped repertoire's landings, and each shipped model (flow,
with and without the landing projection and with the live planner's fewer integration steps, the
paper-schedule GPN and the GPN trained through the projection): the time to sample 64 candidates
for the target and to refine them, with no obstacles, with a wall between robot and target
(`wall_between`, the paper's IV.D) and with a 10 % occlusion map (IV.C, the target's cell left
free), and the landing error by the numpy forward model before and after. Then, for some of the
targets, one `CandidatePlanner.plan` call with and without refinement in the same run (no
obstacles, and the wall known): its time, the share refinement takes, the chosen throw's
predicted error and how many candidates ruckig or fcl refused. Last, the Jacobian of 64 landings
by each method considered.

Times are wall-clock; where other processes share the cores, the CPU time of this process
(also printed) is the cost without the waiting. Torch runs on `--threads` CPU threads (1 by
default): with torch's default of every core, a
64-sample GPN draw took 50 ms instead of 0.9 ms, and a flow draw up to 1.5 s, while other
processes kept the two cores busy.

    python benchmarks/refine_speed.py [--targets 60] [--plans 20] [--threads 1] [--seed 0]
        [--with-body]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch

from gpn_hil import shipped
from gpn_hil.hil.planner_daemon import LIVE_FLOW_STEPS
from gpn_hil.learning.generative import load_sampler
from gpn_hil.motion.obstacles import (
    BoxObstacle,
    OcclusionSettings,
    random_occlusion_map,
    robot_keep_out,
    wall_between,
)
from gpn_hil.planning.planner import CandidatePlanner
from gpn_hil.planning.refine import CandidateRefiner
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.torch_model import TorchForwardModel

CANDIDATES = 64


def summary(seconds: list[float]) -> str:
    """'median / p99 ms' of a list of durations in seconds."""
    ms = 1e3 * np.asarray(seconds)
    return f"{np.median(ms):6.2f} / {np.percentile(ms, 99):6.2f} ms"


def scenarios(
    model: BaxterModel, targets: np.ndarray, rng: np.random.Generator
) -> dict[str, list[tuple[BoxObstacle, ...]]]:
    """Known obstacles per target: none, a wall between robot and target (only for targets
    over 0.8 m away; nearer ones get none), a 10 % occlusion map without the cells within
    0.15 m of the target (a target is never on a blocked cell)."""
    keep_out = tuple(tuple(v) for v in robot_keep_out(model))
    cells = random_occlusion_map(OcclusionSettings(0.1, keep_out=keep_out), rng).obstacles
    far = np.linalg.norm(targets, axis=1) > 0.8

    def free(target: np.ndarray) -> tuple[BoxObstacle, ...]:
        return tuple(
            c
            for c in cells
            if (np.abs(target - c.center[:2]) > np.asarray(c.half_extents[:2]) + 0.15).any()
        )

    return {
        "none": [()] * len(targets),
        "wall": [(wall_between(t, rng),) if f else () for t, f in zip(targets, far, strict=True)],
        "occlusion 10 %": [free(t) for t in targets],
    }


def jacobian_methods(model: BaxterModel, policies: np.ndarray) -> dict[str, Callable]:
    """The landing Jacobian of `policies` (N, 15) by each method considered."""
    refiner = CandidateRefiner(model)
    forward = ForwardModel(model)
    eye = np.eye(15)

    def differences() -> object:
        stack = policies[None] + 1e-6 * eye[:, None, :]  # (15, N, 15): one per component
        both = np.concatenate([policies[None], stack]).reshape(-1, 15)
        landing = forward.predict(both, validate=False).landing.reshape(16, -1, 2)
        return (landing[1:] - landing[0]) / 1e-6

    def autograd(dtype: torch.dtype) -> Callable[[], object]:
        torch_model = TorchForwardModel(model, dtype=dtype)

        def run() -> object:
            leaf = torch.as_tensor(policies, dtype=dtype).requires_grad_()
            landing, _ = torch_model.landing(leaf)
            outputs = torch.eye(2, dtype=dtype)[:, None, :].expand(2, len(policies), 2)
            return torch.autograd.grad(landing, leaf, outputs, is_grads_batched=True)[0]

        return run

    def functional(transform: Callable) -> Callable[[], object]:
        torch_model = TorchForwardModel(model, dtype=torch.float64)

        def one(policy: torch.Tensor) -> torch.Tensor:
            return torch_model.landing(policy)[0]

        jacobian = torch.func.vmap(transform(one))
        tensor = torch.as_tensor(policies, dtype=torch.float64)
        return lambda: jacobian(tensor)

    return {
        "analytic (numpy, refine.py)": lambda: refiner.landing_jacobian(policies),
        "forward differences (numpy, 16 N)": differences,
        "torch autograd float64": autograd(torch.float64),
        "torch autograd float32": autograd(torch.float32),
        "torch.func vmap(jacrev) float64": functional(torch.func.jacrev),
        "torch.func vmap(jacfwd) float64": functional(torch.func.jacfwd),
    }


class TimedRefiner(CandidateRefiner):
    """A refiner that adds up the time spent in `refine`, s."""

    seconds = 0.0

    def refine(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return super().refine(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def refine_report(
    refiner: CandidateRefiner,
    forward: ForwardModel,
    drawn: list[np.ndarray],
    targets: np.ndarray,
    obstacles: list[tuple[BoxObstacle, ...]],
) -> tuple[list[float], list[float], str]:
    """Refine each target's candidates: the wall-clock and CPU times, s, and a line on the
    landing errors."""
    seconds, cpu, before, after, clearance = [], [], [], [], []
    for policies, target, boxes in zip(drawn, targets, obstacles, strict=True):
        start, start_cpu = time.perf_counter(), time.process_time()
        refined = refiner.refine(policies, target, boxes)
        seconds.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
        before.append(forward.predict(policies, validate=False).landing - target)
        after.append(forward.predict(refined.policies).landing - target)
        clearance.append(refined.clearance)
    start_error = np.linalg.norm(np.concatenate(before), axis=1)
    error = np.linalg.norm(np.concatenate(after), axis=1)
    near = start_error <= 0.5
    line = (
        f"error median {np.median(start_error):.3f} → {np.median(error):.4f} m; of those within "
        f"0.5 m ({near.mean():.0%}): ≤ 1 cm after {np.mean(error[near] <= 0.01):.1%}, max "
        f"{error[near].max():.4f} m"
    )
    if any(obstacles):
        line += f"; proxy clearance ≥ 0: {np.mean(np.concatenate(clearance) >= 0):.0%}"
    return seconds, cpu, line


def plan_report(
    sampler, model: BaxterModel, targets: np.ndarray, obstacles: list[tuple[BoxObstacle, ...]]
) -> str:
    """One `plan` per target without and with refinement (same seeds): a line on both."""
    parts = []
    for refine in (False, True):
        planner = CandidatePlanner(sampler, model, refine=refine)
        timer = TimedRefiner(model)
        if refine:
            planner.refiner = timer
        seconds, share, errors, refused, none = [], [], [], [], 0
        for k, (target, boxes) in enumerate(zip(targets, obstacles, strict=False)):
            timer.seconds = 0.0
            start = time.perf_counter()
            plan = planner.plan(target, target, boxes, rng=np.random.default_rng(k))
            seconds.append(time.perf_counter() - start)
            share.append(timer.seconds / seconds[-1])
            if plan is None:
                none += 1
            else:
                errors.append(np.linalg.norm(plan.predicted - target))
                refused.append(plan.refused)
        parts.append(
            f"{'with' if refine else 'without'} refinement {summary(seconds)}"
            + (f" (refining {np.median(share):.0%} of it)" if refine else "")
            + f", chosen error {np.median(errors):.4f} m, refused {np.mean(refused):.1f}, "
            f"no plan {none}"
        )
    return " | ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=60, help="targets (≥ 50)")
    parser.add_argument("--plans", type=int, default=20, help="targets given a plan call")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads, 0: default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--with-body",
        action="store_true",
        help="refine off the robot's own torso and pedestal too (the experiments' GPN+R; the "
        "live planner, whose cost the targets are about, leaves the body to python-fcl)",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    model = BaxterModel()
    forward = ForwardModel(model)
    refiner = CandidateRefiner(model, avoid_body=args.with_body)
    with np.load(shipped.REPERTOIRE) as data:
        landing = data["landing"][np.isfinite(data["landing"]).all(axis=1)]
    rng = np.random.default_rng(args.seed)
    targets = landing[rng.choice(len(landing), args.targets, replace=False)]
    known = scenarios(model, targets, rng)
    print(
        f"{args.targets} targets, {CANDIDATES} candidates each, torch {torch.get_num_threads()} "
        "thread(s); times are median / p99"
    )
    drawn: list[np.ndarray] = []
    models = (
        ("flow", shipped.FLOW, False, None),
        (
            f"flow, {LIVE_FLOW_STEPS} steps (the live planner's)",
            shipped.FLOW,
            False,
            LIVE_FLOW_STEPS,
        ),
        ("flow + projection", shipped.FLOW, True, None),
        ("GPN, paper schedule", shipped.GPN, False, None),
        ("GPN through the projection", shipped.GPN_PROJECTION, True, None),
    )
    for name, path, project, steps in models:
        sampler = load_sampler(path, project=project, sample_steps=steps)
        sampler.sample(targets[0], CANDIDATES, seed=0)  # warm-up
        sampling, sampling_cpu, drawn = [], [], []
        for k, target in enumerate(targets):
            start, start_cpu = time.perf_counter(), time.process_time()
            drawn.append(sampler.sample(target, CANDIDATES, seed=k).policies[0])
            sampling.append(time.perf_counter() - start)
            sampling_cpu.append(time.process_time() - start_cpu)
        print(f"\n{name}: sampling {summary(sampling)} (CPU {summary(sampling_cpu)})")
        for scenario, obstacles in known.items():
            refining, cpu, line = refine_report(refiner, forward, drawn, targets, obstacles)
            total, total_cpu = list(np.add(sampling, refining)), list(np.add(sampling_cpu, cpu))
            print(
                f"  {scenario:>14}: refine {summary(refining)} (CPU {summary(cpu)}), sample + "
                f"refine {summary(total)} (CPU {summary(total_cpu)}); {line}"
            )
        for scenario in ("none", "wall"):
            line = plan_report(sampler, model, targets[: args.plans], known[scenario])
            print(f"  plan, {scenario:>4} known: {line}")
    print(f"\nJacobian of {len(drawn[0])} landings (2 × 15 each):")
    for method, run in jacobian_methods(model, drawn[0]).items():
        run()
        seconds = []
        for _ in range(50):
            start = time.perf_counter()
            run()
            seconds.append(time.perf_counter() - start)
        print(f"  {method:>34}: {summary(seconds)}")


if __name__ == "__main__":
    main()
