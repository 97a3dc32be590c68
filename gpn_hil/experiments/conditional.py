"""Experiment 1 (paper IV.B, Figs. 2–3): accurate and diverse throws to a grid of targets.

For each grid target, each method's chosen throws (see `protocols`) are executed in the
emulator, and per target: the landing RMSE, the diversity of the ball flights (`metrics`), their
harmonic mean, the share of plans python-fcl finds collision-free (paper: 98.4 % for the GPN),
and how many landed. A Welch (unequal-variance) t-test compares the per-target harmonic means
with QD's. The QD-with-noise sweep (Fig. 3 bottom) adds Gaussian noise to the lookup's throws.
"""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy import stats

from gpn_hil.experiments import metrics
from gpn_hil.experiments.context import POOL_METHODS, Context, Pool
from gpn_hil.experiments.protocols import PLANNER, PROTOCOLS, RAW, planner_choice, raw_choice
from gpn_hil.experiments.report import Claim, save_figure
from gpn_hil.learning.baselines import RepertoireLookup

MEASURES = ("rmse_m", "diversity_m", "harmonic_mean")


def per_target(ctx: Context, pool: Pool, chosen: np.ndarray) -> dict[str, list[float]]:
    """Per-target measures of the chosen (T, P) throws of a pool."""
    t_count, p_count = pool.shape
    out = pool.outcomes
    errors = out.errors(np.repeat(ctx.targets, p_count, axis=0)).reshape(t_count, p_count)
    waypoints = out.waypoints.reshape(t_count, p_count, *out.waypoints.shape[1:])
    executable = pool.checks.executable.reshape(t_count, p_count)
    free = pool.checks.free.reshape(t_count, p_count)
    rows: dict[str, list[float]] = {
        name: [] for name in (*MEASURES, "collision_free_share", "chosen", "landed")
    }
    for t in range(t_count):
        sel = chosen[t]
        rmse = metrics.rmse(errors[t, sel])
        spread = metrics.diversity(waypoints[t, sel][np.isfinite(errors[t, sel])])
        rows["rmse_m"].append(rmse)
        rows["diversity_m"].append(spread)
        rows["harmonic_mean"].append(float(metrics.harmonic_mean(rmse, spread)))
        planned = sel & executable[t]
        rows["collision_free_share"].append(
            float(free[t, planned].mean()) if planned.any() else 0.0
        )
        rows["chosen"].append(int(sel.sum()))
        rows["landed"].append(int(np.isfinite(errors[t, sel]).sum()))
    return rows


def choose(ctx: Context, pool: Pool, protocol: str) -> np.ndarray:
    """(T, P) which of a pool's throws a protocol executes (no obstacles)."""
    t_count, p_count = pool.shape
    if protocol == RAW:
        return raw_choice(p_count, ctx.settings.throws, (t_count,))
    predicted = pool.checks.predicted.reshape(t_count, p_count, 2)
    error = np.linalg.norm(predicted - ctx.targets[:, None], axis=-1)
    passes = (pool.checks.executable & pool.checks.free).reshape(t_count, p_count)
    return planner_choice(error, passes, ctx.settings.throws)


def summary(rows: dict[str, list[float]]) -> dict[str, float]:
    return {
        "rmse_m_median": float(np.nanmedian(rows["rmse_m"])),
        "diversity_m_median": float(np.median(rows["diversity_m"])),
        "harmonic_mean_median": float(np.median(rows["harmonic_mean"])),
        "harmonic_mean_mean": float(np.mean(rows["harmonic_mean"])),
        "collision_free_share": float(np.mean(rows["collision_free_share"])),
        "landed_share": float(np.sum(rows["landed"]) / max(np.sum(rows["chosen"]), 1)),
    }


def noise_sweep(ctx: Context) -> list[dict]:
    """QD with Gaussian noise at each level (the paper's protocol: raw, executed)."""
    sweep = []
    for i, sigma in enumerate(ctx.settings.noise_levels):
        lookup = RepertoireLookup(ctx.policies, ctx.landing, ctx.model, noise=sigma)

        def draw(lookup: RepertoireLookup = lookup, i: int = i) -> np.ndarray:
            return lookup.sample(
                ctx.targets, ctx.settings.throws, seed=ctx.settings.seed + i
            ).policies

        pool = ctx.executed_pool(
            f"noise-{i}", ctx.key("grid", "throws", "seed", extra=["noise", sigma]), draw
        )
        rows = per_target(ctx, pool, choose(ctx, pool, RAW))
        sweep.append({"sigma": sigma, **summary(rows), "per_target": rows})
    return sweep


def welch(a: list[float], b: list[float]) -> dict[str, float]:
    """Unequal-variance t-test of a's mean against b's."""
    result = stats.ttest_ind(np.asarray(a), np.asarray(b), equal_var=False)
    return {"t": float(result.statistic), "p_value": float(result.pvalue)}


def run(ctx: Context) -> dict:
    """Experiment 1; the numbers, the claims and the figures."""
    results: dict = {"targets": ctx.targets.tolist(), "protocols": {}}
    for protocol in PROTOCOLS:
        methods: dict[str, dict[str, Any]] = {}
        for method in POOL_METHODS:
            pool = ctx.pool(method)
            rows = per_target(ctx, pool, choose(ctx, pool, protocol))
            methods[method] = {"summary": summary(rows), "per_target": rows}
        tests = {
            f"{method} vs QD": welch(
                methods[method]["per_target"]["harmonic_mean"],
                methods["QD"]["per_target"]["harmonic_mean"],
            )
            for method in POOL_METHODS[1:]
        }
        results["protocols"][protocol] = {"methods": methods, "harmonic_mean_t_tests": tests}
    results["noise_sweep"] = noise_sweep(ctx)
    results["figures"] = [
        *(figure_maps(ctx, results, protocol) for protocol in PROTOCOLS),
        figure_summary(ctx, results),
    ]
    results["claims"] = [c.to_dict() for c in claims(results)]
    return results


WHY_GPN = (
    "the shipped GPN (paper schedule, 20 G : 1 D) trained with its discriminator at chance "
    "(loss ln 2 throughout; README, generative models), so nothing pulls its samples onto the "
    "throws that really land at c"
)
WHY_QD = (
    "this stack's repertoire is a 4-D QD archive (landing x, y × apex height × heading), so the "
    "throws nearest a target are different styles, and the emulator replays a stored throw "
    "exactly: the lookup is both accurate and diverse, which the paper's Gazebo library was not"
)


def claims(results: dict) -> list[Claim]:
    raw = results["protocols"][RAW]
    qd, gpn = raw["methods"]["QD"]["summary"], raw["methods"]["GPN"]["summary"]
    flow = raw["methods"]["flow"]["summary"]
    planned = results["protocols"][PLANNER]["methods"]
    best = max(planned, key=lambda m: planned[m]["summary"]["harmonic_mean_mean"])
    test = raw["harmonic_mean_t_tests"]["GPN vs QD"]
    flow_test = raw["harmonic_mean_t_tests"]["flow vs QD"]
    sweep = results["noise_sweep"]
    clean, top = sweep[0], max(sweep, key=lambda row: row["harmonic_mean_mean"])
    noisiest = sweep[-1]
    return [
        Claim(
            "QD is more accurate than the GPN (simulation)",
            f"median RMSE: QD {qd['rmse_m_median']:.3f} m, GPN {gpn['rmse_m_median']:.3f} m",
            qd["rmse_m_median"] < gpn["rmse_m_median"],
        ),
        Claim(
            "the GPN has much higher diversity than QD",
            f"median diversity: GPN {gpn['diversity_m_median']:.3f} m, QD "
            f"{qd['diversity_m_median']:.3f} m",
            gpn["diversity_m_median"] > qd["diversity_m_median"],
            f"{WHY_GPN}; its samples for one target are near-copies. And {WHY_QD}.",
        ),
        Claim(
            "the GPN's harmonic mean beats QD's, significant (Welch t-test, p < 2.78e-12)",
            f"mean harmonic mean: GPN {gpn['harmonic_mean_mean']:.3f}, QD "
            f"{qd['harmonic_mean_mean']:.3f}; t = {test['t']:.2f}, p = {test['p_value']:.2g}",
            gpn["harmonic_mean_mean"] > qd["harmonic_mean_mean"] and test["p_value"] < 0.05,
            f"the GPN is both less accurate and less diverse here (rows above): {WHY_GPN}.",
        ),
        Claim(
            "98.4 % of the GPN's plans are free of self-collision",
            f"GPN raw samples fcl-free: {gpn['collision_free_share']:.1%}",
            gpn["collision_free_share"] >= 0.95,
            "the emulated Baxter's URDF collision cylinders are coarse: most random policies "
            "self-collide (README, the repertoire), so samples a little off the data manifold "
            "collide; flow matching, closer to the data, has "
            f"{flow['collision_free_share']:.1%}",
        ),
        Claim(
            "noise can improve QD's harmonic mean; too much degrades its accuracy",
            f"harmonic mean σ=0: {clean['harmonic_mean_mean']:.3f}, best σ={top['sigma']:g}: "
            f"{top['harmonic_mean_mean']:.3f}; RMSE at σ={noisiest['sigma']:g}: "
            f"{noisiest['rmse_m_median']:.3f} m (σ=0: {clean['rmse_m_median']:.3f} m)",
            top["harmonic_mean_mean"] > clean["harmonic_mean_mean"]
            and noisiest["rmse_m_median"] > clean["rmse_m_median"],
        ),
        Claim(
            "(this stack) flow matching, raw samples, against QD",
            f"diversity {flow['diversity_m_median']:.3f} m (QD {qd['diversity_m_median']:.3f}"
            f" m), RMSE {flow['rmse_m_median']:.3f} m, mean harmonic mean "
            f"{flow['harmonic_mean_mean']:.3f} (Welch p = {flow_test['p_value']:.2g} against QD)",
            None,
        ),
        Claim(
            "(this stack) the best method under the planner's protocol",
            f"{best}: mean harmonic mean {planned[best]['summary']['harmonic_mean_mean']:.3f}, "
            f"median RMSE {planned[best]['summary']['rmse_m_median']:.3f} m, diversity "
            f"{planned[best]['summary']['diversity_m_median']:.3f} m; flow: "
            f"{planned['flow']['summary']['harmonic_mean_mean']:.3f}, "
            f"{planned['flow']['summary']['rmse_m_median']:.3f} m, "
            f"{planned['flow']['summary']['diversity_m_median']:.3f} m",
            None,
        ),
    ]


def figure_maps(ctx: Context, results: dict, protocol: str) -> str:
    """Fig. 2: error, diversity and harmonic mean at each grid target, per method."""
    size = ctx.settings.grid
    methods = results["protocols"][protocol]["methods"]
    fig, axes = plt.subplots(3, len(methods), figsize=(3.2 * len(methods), 8.4), squeeze=False)
    extent = [*ctx.targets[:, 0][[0, -1]], *ctx.targets[:, 1][[0, -1]]]
    for col, (method, data) in enumerate(methods.items()):
        for row, (name, cmap, limit) in enumerate(
            (
                ("rmse_m", "viridis_r", 1.0),
                ("diversity_m", "viridis", 0.6),
                ("harmonic_mean", "viridis", 0.8),
            )
        ):
            values = np.asarray(data["per_target"][name], float).reshape(size, size).T
            ax = axes[row, col]
            image = ax.imshow(values, origin="lower", cmap=cmap, vmin=0, vmax=limit, extent=extent)
            ax.plot(0, 0, "k^", markersize=8)
            ax.set_title(f"{method}: {name.replace('_', ' ')}", fontsize=9)
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            fig.colorbar(image, ax=ax, fraction=0.046)
    fig.suptitle(f"Experiment 1, {protocol} protocol (robot ▲ at (0, 0) facing +x)")
    return save_figure(fig, ctx.out / f"fig2_{protocol}.png")


def figure_summary(ctx: Context, results: dict) -> str:
    """Fig. 3: summary per method and protocol (top), the QD-with-noise sweep (bottom)."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 8))
    labels, width = ("RMSE", "diversity", "harmonic mean"), 0.12
    keys = ("rmse_m_median", "diversity_m_median", "harmonic_mean_median")
    bars = [(p, m) for p in PROTOCOLS for m in POOL_METHODS]
    for i, (protocol, method) in enumerate(bars):
        data = results["protocols"][protocol]["methods"][method]["summary"]
        top.bar(
            np.arange(3) + (i - len(bars) / 2) * width,
            [data[k] for k in keys],
            width,
            label=f"{method}, {protocol}",
            hatch="//" if protocol == PLANNER else None,
        )
    top.set_xticks(np.arange(3), labels)
    top.set_ylabel("median over targets (m; harmonic mean unitless)")
    top.legend(fontsize=8, ncol=2)
    sweep = results["noise_sweep"]
    sigmas = [row["sigma"] for row in sweep]
    for key, label in zip(keys, labels, strict=True):
        bottom.plot(sigmas, [row[key] for row in sweep], "o-", label=f"QD + noise: {label}")
    for method, color in zip(POOL_METHODS[1:], ("tab:red", "tab:purple"), strict=True):
        value = results["protocols"][RAW]["methods"][method]["summary"]["harmonic_mean_median"]
        bottom.axhline(value, linestyle="--", color=color, label=f"{method} raw: harmonic mean")
    bottom.set_xlabel("noise σ (share of the normalised policy range)")
    bottom.legend(fontsize=8)
    fig.suptitle("Experiment 1 summary (Fig. 3)")
    return save_figure(fig, ctx.out / "fig3.png")
