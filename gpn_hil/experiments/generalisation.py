"""Experiment 1, beyond the paper: held-out targets off the grid, where the repertoire is dense
and where it is sparse.

A repertoire lookup is only as good as the nearest stored throws; a generative model should
interpolate. Targets are drawn from a seed, uniformly over the box of Experiment 1's grid where
the repertoire lands (`LandingArea`, so nothing extrapolates) and a ball can touch down (not on
or against the robot's own pedestal: `TouchdownPoints.aim` leaves them where they are),
and scored by their *sparsity*,
the distance to the 10th nearest repertoire landing. The `heldout` targets of lowest sparsity
form the dense part, the `heldout` of highest the sparse part. Each method's first `throws`
samples (the raw protocol) are executed there with no obstacles, and measured as on the grid:
landing RMSE, flight diversity and their harmonic mean per target.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from gpn_hil.experiments.context import POOL_METHODS, REFINED, Context
from gpn_hil.experiments.protocols import RAW
from gpn_hil.experiments.report import Claim, save_figure
from gpn_hil.experiments.scoring import choose, per_target, summary
from gpn_hil.learning.generative.base import LandingArea

NEIGHBOUR = 10  # sparsity: distance to this nearest repertoire landing, m
CANDIDATES = 2_000  # random in-area targets the two parts are chosen from
PARTS = ("dense", "sparse")


def sparsity(landing: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M,) distance from each of (M, 2) `points` to its `NEIGHBOUR`-th nearest landing, m."""
    distance = np.linalg.norm(points[:, None] - landing[None], axis=-1)
    return np.partition(distance, NEIGHBOUR - 1, axis=1)[:, NEIGHBOUR - 1]


def landed(ctx: Context) -> np.ndarray:
    """(N, 2) the repertoire's landing points, m (throws that never landed left out)."""
    return ctx.landing[np.isfinite(ctx.landing).all(axis=1)]


def heldout_targets(ctx: Context) -> dict[str, np.ndarray]:
    """{part: (heldout, 2) targets} drawn from the seed over the repertoire's landing area."""
    landing = landed(ctx)
    area = LandingArea.of(landing)
    rng = np.random.default_rng([ctx.settings.seed, 5])
    # The box Experiment 1's grid spans (5th–95th percentiles): the outskirts beyond it hold a
    # few stray landings, where nothing can be learnt and every method misses.
    low, high = np.percentile(landing, 5, axis=0), np.percentile(landing, 95, axis=0)
    points = rng.uniform(low, high, size=(4 * CANDIDATES, 2))
    # The landing area's 10 cm cells, dilated by one, reach into the pedestal's footprint, where
    # no ball touches the floor: drawn there too, all 12 of the sparsest targets were on it, and
    # every method "missed" them by the distance to its faces.
    aim = ctx.refined.refiner.touchdown_points.aim
    clear = np.array([np.allclose(aim(p), p) for p in points])
    points = points[~area.outside(points) & clear][:CANDIDATES]
    order = np.argsort(sparsity(landing, points), kind="stable")
    n = ctx.settings.heldout
    return {"dense": points[order[:n]], "sparse": points[order[-n:]]}


def run(ctx: Context) -> dict:
    """Per part and method: the targets, their sparsity, per-target measures and medians."""
    s = ctx.settings
    landing = landed(ctx)
    results: dict = {"neighbour": NEIGHBOUR, "parts": {}}
    for part, targets in heldout_targets(ctx).items():
        methods = {}
        for method in POOL_METHODS:

            def draw(method: str = method, targets: np.ndarray = targets) -> np.ndarray:
                return ctx.draw(method, targets, s.throws, seed_offset=50)

            pool = ctx.executed_pool(
                f"heldout-{part}-{method}",
                ctx.key(
                    "heldout",
                    "throws",
                    "seed",
                    extra=[part, ctx.method_inputs(method), targets.tolist()],
                ),
                draw,
            )
            rows = per_target(ctx, pool, choose(ctx, pool, RAW), targets)
            methods[method] = {"summary": summary(rows), "per_target": rows}
        results["parts"][part] = {
            "targets": targets.tolist(),
            "sparsity_m": sparsity(landing, targets).tolist(),
            "methods": methods,
        }
    results["claims"] = [c.to_dict() for c in claims(results)]
    results["figure"] = figure(ctx, results)
    return results


def figure(ctx: Context, results: dict) -> str:
    """Held-out targets: the two parts on the repertoire's landings (left), and per method the
    median RMSE, diversity and mean harmonic mean in each part (right)."""
    fig, (where, bars) = plt.subplots(1, 2, figsize=(11, 4.5))
    landing = landed(ctx)
    where.scatter(landing[:, 0], landing[:, 1], s=1, color="0.8", label="repertoire landings")
    for part, marker in zip(PARTS, ("o", "s"), strict=True):
        targets = np.asarray(results["parts"][part]["targets"])
        where.scatter(targets[:, 0], targets[:, 1], marker=marker, label=f"{part} targets")
    where.plot(0, 0, "k^", markersize=8)
    where.set_aspect("equal")
    where.set_xlabel("x (m)")
    where.set_ylabel("y (m)")
    where.legend(fontsize=7)
    keys = (
        ("rmse_m_median", "RMSE"),
        ("diversity_m_median", "diversity"),
        ("harmonic_mean_mean", "harmonic mean"),
    )
    labels = [f"{part}\n{name}" for part in PARTS for _, name in keys]
    width = 0.8 / len(POOL_METHODS)
    for i, method in enumerate(POOL_METHODS):
        values = [
            results["parts"][part]["methods"][method]["summary"][key]
            for part in PARTS
            for key, _ in keys
        ]
        bars.bar(
            np.arange(len(labels)) + (i - len(POOL_METHODS) / 2 + 0.5) * width,
            values,
            width,
            label=method,
        )
    bars.set_xticks(np.arange(len(labels)), labels, fontsize=8)
    bars.set_ylabel("m (harmonic mean unitless)")
    bars.legend(fontsize=8)
    fig.suptitle("Experiment 1, held-out targets off the grid: dense and sparse repertoire")
    return save_figure(fig, ctx.out / "fig3_heldout.png")


def claims(results: dict) -> list[Claim]:
    rows = []
    for part in PARTS:
        data = results["parts"][part]
        methods = data["methods"]
        line = ", ".join(
            f"{m} {v['summary']['rmse_m_median']:.3f} m / {v['summary']['diversity_m_median']:.3f}"
            f" m / {v['summary']['harmonic_mean_mean']:.3f}"
            for m, v in methods.items()
        )
        rows.append(
            Claim(
                f"(this stack) held-out {part} targets (10th-nearest repertoire landing "
                f"{np.median(data['sparsity_m']):.3f} m, median): RMSE / diversity / mean "
                "harmonic mean",
                line,
                None,
            )
        )
    sparse = results["parts"]["sparse"]["methods"]
    qd, refined = sparse["QD"]["summary"], sparse[REFINED]["summary"]
    rows.append(
        Claim(
            "(this stack's target) held-out sparse targets: GPN + refinement median RMSE ≤ half "
            "of QD lookup's",
            f"GPN + refinement {refined['rmse_m_median']:.3f} m, QD {qd['rmse_m_median']:.3f} m",
            refined["rmse_m_median"] <= 0.5 * qd["rmse_m_median"],
        )
    )
    return rows
