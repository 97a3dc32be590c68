"""Generative model quality in the emulator against plain repertoire lookup (issue #5 items 5, 6).

Targets: Experiment 1's 5×5 grid (`gpn_hil.experiments.context.target_grid`); the measures are
`gpn_hil.experiments.metrics` (`gpn-hil experiment 1` is the full experiment, both protocols;
this script adds the mode count and compares checkpoints). For each
target, 10 policies from each method are retimed and executed in the pybullet emulator:

- each checkpoint given (GPN, flow matching): 10 raw samples of p(π | c) (the paper's protocol;
  no filtering), or with --candidates N > 10, the 10 of N samples whose expected landing is
  nearest the target (the model's own ranking, as a planner would use it). A model trained
  through the landing projection samples with it; --toggle-projection adds each checkpoint
  with it switched the other way (its raw proposals, or the projection as guidance).
- Lookup: the 10 repertoire throws whose recorded landing is nearest the target (paper IV.A).

Per target: landing RMSE (a throw that is not executable or does not land counts as missing and
is reported separately); diversity, the paper's: the ball trajectories' 32 waypoints equally
spaced in time, the standard deviation across the 10 throws at each waypoint (root of the summed
per-axis variances), averaged over waypoints; self-collision-free share by the python-fcl check
(paper: 98.4 %); and mode coverage, the number of distinct (apex-height, heading-offset) cells of
the QD archive (6 × 6) among the 10 throws: distinct ways to reach the same point.

    python benchmarks/gpn_quality.py [--checkpoint gpn_hil/data/gpn.pt out/flow.pt ...]
        [--candidates 10] [--workers 2] [--json out.json] [--toggle-projection]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from gpn_hil import shipped
from gpn_hil.compute import Engine, EngineSpec
from gpn_hil.experiments import metrics
from gpn_hil.experiments.context import target_grid
from gpn_hil.learning.collect import execute_episode, start_emulator_worker
from gpn_hil.learning.generative import load_sampler
from gpn_hil.learning.qd_search import SearchConfig, throw_measures
from gpn_hil.motion.collision import CollisionChecker
from gpn_hil.motion.retiming import RetimedThrow, ThrowRetimer
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.throw.forward_model import ForwardModel


def style_cells(policies: np.ndarray, model: BaxterModel) -> np.ndarray:
    """(N, 2) apex-height and heading-offset bins of the QD archive for each policy."""
    config = SearchConfig()
    measures = throw_measures(
        ForwardModel(model).predict(policies, validate=False), model.config.gravity
    )
    bins = []
    for column, (low, high), count in (
        (2, config.apex_z, config.cells[2]),
        (3, config.heading, config.cells[3]),
    ):
        edges = np.linspace(low, high, count + 1)[1:-1]
        bins.append(np.digitize(measures[:, column], edges))
    return np.column_stack(bins)


def evaluate(
    method: str, per_target: list[np.ndarray], targets: np.ndarray, engine: Engine, model
) -> dict:
    retimer, checker = ThrowRetimer(model), CollisionChecker(model)
    rows = []
    for target, policies in zip(targets, per_target, strict=True):
        throws = retimer.retime_many(policies)
        executable = [
            p for p, t in zip(policies, throws, strict=True) if isinstance(t, RetimedThrow)
        ]
        free = [
            r.collision_free
            for r in checker.check_many([t for t in throws if isinstance(t, RetimedThrow)])
        ]
        episodes = list(engine.map(execute_episode, executable)) if executable else []
        landed = [e for e in episodes if np.isfinite(e["landing"]).all()]
        errors = np.array([np.linalg.norm(e["landing"] - target) for e in landed])
        balls = np.array([e["ball_positions"] for e in landed]).reshape(-1, 32, 3)
        rows.append(
            {
                "target": target.tolist(),
                "rmse_m": metrics.rmse(errors),
                "diversity_m": metrics.diversity(balls),
                "executable": len(executable),
                "landed": len(landed),
                "collision_free_share": float(np.mean(free)) if free else 0.0,
                "modes": len({tuple(c) for c in style_cells(np.array(executable), model)})
                if executable
                else 0,
            }
        )
    rmse = np.array([r["rmse_m"] for r in rows])
    diversity = np.array([r["diversity_m"] for r in rows])
    harmonic = metrics.harmonic_mean(rmse, diversity)
    summary = {
        "method": method,
        "rmse_m_median": float(np.nanmedian(rmse)),
        "diversity_m_median": float(np.median(diversity)),
        "harmonic_mean_median": float(np.nanmedian(harmonic)),
        "collision_free_share": float(np.mean([r["collision_free_share"] for r in rows])),
        "executable_share": float(np.mean([r["executable"] for r in rows]) / 10),
        "landed_share": float(np.mean([r["landed"] for r in rows]) / 10),
        "modes_median": float(np.median([r["modes"] for r in rows])),
    }
    return {"summary": summary, "targets": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", nargs="+", default=[str(shipped.GPN)])
    parser.add_argument("--candidates", type=int, default=10, help="samples to rank per target")
    parser.add_argument("--repertoire", default=str(shipped.REPERTOIRE))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write every number here")
    parser.add_argument(
        "--toggle-projection",
        action="store_true",
        help="also evaluate each checkpoint with the landing projection switched the other way",
    )
    args = parser.parse_args()
    model = BaxterModel()
    samplers = {}
    for path in args.checkpoint:
        sampler = load_sampler(path)
        suffix = " + projection" if sampler.project else ""
        samplers[f"{sampler.meta['model']} ({Path(path).name}){suffix}"] = sampler
        if args.toggle_projection:
            # The same model with the landing projection switched the other way: a projection
            # model's raw proposals, or another model with the projection as sampling guidance.
            other = load_sampler(path, project=not sampler.project)
            suffix = " + projection" if other.project else ", proposals"
            samplers[f"{sampler.meta['model']} ({Path(path).name}){suffix}"] = other
    with np.load(args.repertoire) as data:
        policies, landing = data["policies"], data["landing"]
    targets = target_grid(landing, 5)
    chosen = {}
    for label, sampler in samplers.items():
        samples = sampler.sample(targets, max(args.candidates, 10), seed=args.seed)
        best = samples.ranked(targets)[:, :10]
        chosen[label] = list(np.take_along_axis(samples.policies, best[..., None], axis=1))
    chosen["QD lookup"] = [
        policies[np.argsort(np.linalg.norm(landing - t, axis=1))[:10]] for t in targets
    ]
    with EngineSpec("local", args.workers).open(start_emulator_worker) as engine:
        results = [
            evaluate(label, per_target, targets, engine, model)
            for label, per_target in chosen.items()
        ]
    print(
        f"{'method':<44} {'RMSE':>8} {'diversity':>10} {'harmonic':>9} {'fcl-free':>9} "
        f"{'executable':>10} {'landed':>7} {'modes':>6}   (medians over 25 targets)"
    )
    for result in results:
        s = result["summary"]
        print(
            f"{s['method']:<44} {s['rmse_m_median']:>7.3f}m {s['diversity_m_median']:>9.3f}m "
            f"{s['harmonic_mean_median']:>9.3f} {s['collision_free_share']:>9.1%} "
            f"{s['executable_share']:>10.1%} {s['landed_share']:>7.1%} {s['modes_median']:>6.1f}"
        )
    print(f"({args.candidates} samples per target ranked by expected landing, best 10 executed)")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(results, handle, indent=2)


if __name__ == "__main__":
    main()
