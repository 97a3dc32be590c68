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

from gpn_hil.experiments import generalisation
from gpn_hil.experiments.context import POOL_METHODS, PROJECTED_FLOW, REFINED, Context
from gpn_hil.experiments.protocols import PLANNER, PROTOCOLS, RAW
from gpn_hil.experiments.report import Claim, save_figure
from gpn_hil.experiments.scoring import choose, per_target, summary
from gpn_hil.learning.baselines import RepertoireLookup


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
    results["gpn_feasibility"] = gpn_feasibility(ctx)
    results["noise_sweep"] = noise_sweep(ctx)
    held = generalisation.run(ctx)
    results["generalisation"] = held
    results["figures"] = [
        *(figure_maps(ctx, results, protocol) for protocol in PROTOCOLS),
        figure_summary(ctx, results),
        held.pop("figure"),
    ]
    results["claims"] = [c.to_dict() for c in claims(results)] + held.pop("claims")
    return results


def gpn_feasibility(ctx: Context) -> dict[str, Any]:
    """What becomes of the GPN's raw throws before they are executed (the first `throws` per
    target, as the raw protocol takes them): the share ruckig retimes, the share of those
    python-fcl finds free, and the first collisions' kinds, most common first."""
    pool = ctx.pool("GPN")
    throws = ctx.settings.throws
    executable = pool.checks.executable.reshape(pool.shape)[:, :throws]
    free = pool.checks.free.reshape(pool.shape)[:, :throws] & executable
    kinds, counts = np.unique(
        pool.checks.collision.reshape(pool.shape)[:, :throws][executable & ~free],
        return_counts=True,
    )
    order = np.argsort(-counts, kind="stable")
    return {
        "retimed_share": float(executable.mean()),
        "free_share_of_retimed": float(free.sum() / max(executable.sum(), 1)),
        "first_collisions": {str(kinds[i]): int(counts[i]) for i in order},
    }


def why_gpn(feasibility: dict[str, Any]) -> str:
    """Why the raw GPN falls short, from `gpn_feasibility`'s numbers."""
    collisions = ", ".join(f"{kind} {n}" for kind, n in feasibility["first_collisions"].items())
    return (
        "the shipped GPN, trained through the landing projection with the mode-seeking and "
        f"feasibility terms, leaves the joint range on {1 - feasibility['retimed_share']:.0%} of "
        f"its raw throws (not retimable), and {1 - feasibility['free_share_of_retimed']:.0%} "
        f"of the rest collide ({collisions or 'none'}; python benchmarks/gpn_feasibility.py "
        "names the links: the ball against the pedestal, the upper elbow against the torso "
        "and the forearm, and the wrist against the ball after release); a colliding throw "
        "lands elsewhere. "
        "The terms trade diversity against feasibility (docs/models.md, issue #15 section)"
    )


WHY_QD = (
    "this stack's repertoire is a 4-D QD archive (landing x, y × apex height × heading), so the "
    "throws nearest a target are different styles, and the emulator replays a stored throw "
    "exactly: the lookup is both accurate and diverse, which the paper's Gazebo library was not"
)


def why_harmonic_mean(methods: dict, test: dict[str, float], why: str) -> str:
    """Why the raw GPN's harmonic mean does not beat QD's significantly, from the per-target
    numbers: behind on the mean, or ahead but within the targets' spread."""
    gpn, qd = methods["GPN"], methods["QD"]
    if gpn["summary"]["harmonic_mean_mean"] <= qd["summary"]["harmonic_mean_mean"]:
        return f"the GPN is less accurate or less diverse here (rows above): {why}."
    rmse = np.asarray(gpn["per_target"]["rmse_m"], float)
    off = int(np.sum(~(rmse < 0.1)))  # NaN (nothing landed) counts as off
    spread = [float(np.std(m["per_target"]["harmonic_mean"])) for m in (gpn, qd)]
    return (
        f"the GPN is ahead on the mean, but by less than the targets' spread (per-target "
        f"standard deviation {spread[0]:.3f} against QD's {spread[1]:.3f}; t = {test['t']:.2f}"
        f" over {len(rmse)} targets): at {off} of them one or more of its raw throws lands "
        f"10 cm or more off (RMSE ≥ 0.1 m); {why}."
    )


def claims(results: dict) -> list[Claim]:
    raw = results["protocols"][RAW]
    qd, gpn = raw["methods"]["QD"]["summary"], raw["methods"]["GPN"]["summary"]
    flow = raw["methods"]["flow"]["summary"]
    refined = raw["methods"][REFINED]["summary"]
    planned = results["protocols"][PLANNER]["methods"]
    best = max(planned, key=lambda m: planned[m]["summary"]["harmonic_mean_mean"])
    test = raw["harmonic_mean_t_tests"]["GPN vs QD"]
    flow_test = raw["harmonic_mean_t_tests"]["flow vs QD"]
    sweep = results["noise_sweep"]
    why = why_gpn(results["gpn_feasibility"])
    clean, top = sweep[0], max(sweep, key=lambda row: row["harmonic_mean_mean"])
    noisiest = sweep[-1]
    return [
        Claim(
            "QD is more accurate than the GPN (simulation)",
            f"median RMSE: QD {qd['rmse_m_median']:.3f} m, GPN {gpn['rmse_m_median']:.3f} m",
            qd["rmse_m_median"] < gpn["rmse_m_median"],
            "this stack's GPN ends in the landing projection (docs/models.md): its throws land "
            "on the target by the forward model, which the emulator follows to about a "
            "millimetre, where the paper's Eq. 2 ties only the generator's landing head to the "
            "target, not the policy; QD's lookup is off by the distance to the nearest stored "
            "landings",
        ),
        Claim(
            "the GPN has much higher diversity than QD",
            f"median diversity: GPN {gpn['diversity_m_median']:.3f} m, QD "
            f"{qd['diversity_m_median']:.3f} m",
            gpn["diversity_m_median"] > qd["diversity_m_median"],
            f"{why}. And {WHY_QD}.",
        ),
        Claim(
            "the GPN's harmonic mean beats QD's, significant (Welch t-test, p < 2.78e-12)",
            f"mean harmonic mean: GPN {gpn['harmonic_mean_mean']:.3f}, QD "
            f"{qd['harmonic_mean_mean']:.3f}; t = {test['t']:.2f}, p = {test['p_value']:.2g}",
            gpn["harmonic_mean_mean"] > qd["harmonic_mean_mean"] and test["p_value"] < 0.05,
            why_harmonic_mean(raw["methods"], test, why),
        ),
        Claim(
            "98.4 % of the GPN's plans are free of self-collision",
            f"GPN raw samples fcl-free: {gpn['collision_free_share']:.1%}",
            gpn["collision_free_share"] >= 0.95,
            "the emulated Baxter's URDF collision cylinders are coarse: most random policies "
            "self-collide (docs/models.md, the repertoire), so samples a little off the data "
            "manifold collide; flow matching, closer to the data, has "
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
            "(this stack's target) raw GPN: harmonic mean above QD's (Welch p < 0.01), median "
            "RMSE ≤ 5 cm, diversity ≥ QD's",
            f"mean harmonic mean {gpn['harmonic_mean_mean']:.3f} vs {qd['harmonic_mean_mean']:.3f}"
            f" (p = {test['p_value']:.2g}), RMSE {gpn['rmse_m_median']:.3f} m, diversity "
            f"{gpn['diversity_m_median']:.3f} m vs {qd['diversity_m_median']:.3f} m",
            gpn["harmonic_mean_mean"] > qd["harmonic_mean_mean"]
            and test["p_value"] < 0.01
            and gpn["rmse_m_median"] <= 0.05
            and gpn["diversity_m_median"] >= qd["diversity_m_median"],
            f"{why}. Only {gpn['collision_free_share']:.0%} of its plans are fcl-free "
            f"(QD {qd['collision_free_share']:.0%})",
        ),
        Claim(
            "(this stack's target) GPN + refinement, raw protocol: median RMSE ≤ 1 cm",
            f"median RMSE {refined['rmse_m_median']:.4f} m, diversity "
            f"{refined['diversity_m_median']:.3f} m, mean harmonic mean "
            f"{refined['harmonic_mean_mean']:.3f}",
            refined["rmse_m_median"] <= 0.01,
            "refinement moves the GPN's throws onto the target by the forward model and keeps "
            "them in the joint range, but not out of a collision with the robot itself: "
            f"{refined['collision_free_share']:.0%} of its plans are fcl-free, and a colliding "
            "throw lands elsewhere. Where only fcl-free throws are thrown (planner protocol) its "
            f"median RMSE is {planned[REFINED]['summary']['rmse_m_median'] * 100:.1f} cm; the "
            "landing projection on flow's samples (flow+P), closer to the data, gets "
            f"{raw['methods'][PROJECTED_FLOW]['summary']['rmse_m_median'] * 100:.1f} cm raw",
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
    colors = ("tab:red", "tab:orange", "tab:purple", "tab:brown")
    for method, color in zip(POOL_METHODS[1:], colors, strict=True):
        value = results["protocols"][RAW]["methods"][method]["summary"]["harmonic_mean_median"]
        bottom.axhline(value, linestyle="--", color=color, label=f"{method} raw: harmonic mean")
    bottom.set_xlabel("noise σ (share of the normalised policy range)")
    bottom.legend(fontsize=8)
    fig.suptitle("Experiment 1 summary (Fig. 3)")
    return save_figure(fig, ctx.out / "fig3.png")
