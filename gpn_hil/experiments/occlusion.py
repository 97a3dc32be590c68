"""Experiment 2 (paper IV.C, Fig. 4): SuccessesProportion(k, τ) under random occlusion maps.

Each method's pool (Experiment 1's, executed once without obstacles) is reused across every
map (`execution` explains why that is exact). On a map, a throw succeeds when its ball lands on
the floor within τ of the target and neither the arm nor the ball touched a blocked cell (nor
anything else). SuccessesProportion(k, τ) is the share of grid targets with at least k successes
among the throws chosen for it; it is averaged over the maps of each occlusion rate.

The raw protocol throws the first n samples whatever the map. The planner's protocol knows the
map, as the live planner knows its obstacles: per map, it executes the first n candidates (by
forward-model landing) whose *planned* arm and predicted flight miss every blocked cell.
"""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from gpn_hil.experiments import metrics
from gpn_hil.experiments.conditional import gpn_feasibility
from gpn_hil.experiments.context import POOL_METHODS, PROJECTED_FLOW, REFINED, Context, Pool
from gpn_hil.experiments.protocols import PLANNER, PROTOCOLS, RAW, planner_choice
from gpn_hil.experiments.report import Claim, save_figure
from gpn_hil.motion.obstacles import draw_occluded


def occlusion_masks(ctx: Context, rate_index: int) -> np.ndarray:
    """(M, C) blocked cells of each random map at one occlusion rate (seeded)."""
    settings = ctx.occlusion(ctx.settings.occlusion_rates[rate_index])
    rng = np.random.default_rng([ctx.settings.seed, 2, rate_index])
    masks = np.zeros((ctx.settings.maps, len(ctx.cells)), dtype=bool)
    for m in range(ctx.settings.maps):
        masks[m, draw_occluded(settings, len(ctx.cells), rng)] = True
    return masks


def _touches(touched: np.ndarray, masks: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(T, P, M) whether each throw's cells meet each map's blocked cells."""
    overlap = touched.astype(np.float32) @ masks.T.astype(np.float32)
    return (overlap > 0).reshape(*shape, len(masks))


def successes(ctx: Context, pool: Pool, protocol: str, masks: np.ndarray) -> dict[str, Any]:
    """Per map: SuccessesProportion(k, τ) (M, K, τ), and what the chosen throws ran into."""
    s = ctx.settings
    shape = pool.shape
    t_count, p_count = shape
    blocked = _touches(pool.outcomes.touched, masks, shape)
    if protocol == RAW:
        chosen = np.zeros((*shape, len(masks)), dtype=bool)
        chosen[:, : s.throws] = True
    else:
        predicted = pool.checks.predicted.reshape(t_count, p_count, 2)
        error = np.linalg.norm(predicted - ctx.targets[:, None], axis=-1)
        plan_ok = (pool.checks.executable & pool.checks.free).reshape(shape)
        passes = plan_ok[..., None] & ~_touches(pool.checks.touched, masks, shape)
        chosen = planner_choice(error, passes, s.throws)
    errors = pool.outcomes.errors(np.repeat(ctx.targets, p_count, axis=0)).reshape(shape)
    ok = chosen & pool.outcomes.clean.reshape(shape)[..., None] & ~blocked  # (T, P, M)
    within = errors[..., None] <= np.asarray(s.taus)  # (T, P, τ)
    hits = ok[..., None] & within[:, :, None, :]  # (T, P, M, τ)
    # SuccessesProportion over targets: move targets and throws last.
    proportion = metrics.successes_proportion(hits.transpose(2, 3, 0, 1), s.ks)  # (M, τ, K)
    thrown = chosen.sum()
    return {
        "sp": proportion.transpose(0, 2, 1),  # (M, K, τ)
        "blocked_share": float((chosen & blocked).sum() / max(thrown, 1)),
        "thrown_per_target": float(thrown / (t_count * len(masks))),
    }


def run(ctx: Context) -> dict:
    """Experiment 2; the numbers, the claims and the figures."""
    s = ctx.settings
    tables: dict = {protocol: {} for protocol in PROTOCOLS}
    extra: dict = {protocol: {} for protocol in PROTOCOLS}
    all_masks = [occlusion_masks(ctx, r) for r in range(len(s.occlusion_rates))]
    for method in POOL_METHODS:
        pool = ctx.pool(method)
        for protocol in PROTOCOLS:
            per_rate = [successes(ctx, pool, protocol, masks) for masks in all_masks]
            tables[protocol][method] = np.array([r["sp"].mean(axis=0) for r in per_rate])
            extra[protocol][method] = {
                "blocked_share": [r["blocked_share"] for r in per_rate],
                "thrown_per_target": [r["thrown_per_target"] for r in per_rate],
            }
    results = {
        "axes": {
            "occlusion_rate": list(s.occlusion_rates),
            "k": list(s.ks),
            "tau_m": list(s.taus),
            "maps_per_rate": s.maps,
            "cells": len(ctx.cells),
            "area_m": ctx.occlusion_area,
        },
        "successes_proportion": {
            protocol: {m: table.tolist() for m, table in methods.items()}
            for protocol, methods in tables.items()
        },
        "chosen_throws": extra,
    }
    results["figures"] = [figure_heat_maps(ctx, tables), figure_tau(ctx, tables), figure_map(ctx)]
    results["claims"] = [c.to_dict() for c in claims(ctx, tables, all_masks)]
    return results


def _good_throws(ctx: Context, pool: Pool, tau: float) -> np.ndarray:
    """(T, n) whether each of the raw protocol's n throws per target lands clean within τ with
    no obstacles."""
    n = ctx.settings.throws
    errors = pool.outcomes.errors(np.repeat(ctx.targets, pool.shape[1], axis=0))
    good = pool.outcomes.clean & (errors <= tau)
    return good.reshape(pool.shape)[:, :n]


def shared_cells(
    ctx: Context, pool: Pool, tau: float, all_masks: list[np.ndarray]
) -> tuple[float, float]:
    """Means over the occlusion rates' (target, map) pairs of: whether a cell that every one of
    the target's good raw throws (`_good_throws`) touches is blocked, so that all of them fail
    together (throws that land on one point share its cells); and whether the target has a
    good throw and no such cell is blocked, a bound on the raw protocol's
    SuccessesProportion(k = 1, τ)."""
    good = _good_throws(ctx, pool, tau)
    touched = pool.outcomes.touched.reshape(*pool.shape, -1)[:, : ctx.settings.throws]
    has_good = np.asarray(good.any(axis=1))
    shared = np.array([touched[t][good[t]].all(axis=0) & has_good[t] for t in range(len(good))])
    blocked = np.concatenate(
        [_touches(shared, masks, (len(shared), 1))[:, 0] for masks in all_masks], axis=1
    )  # (T, rates · M)
    return float(blocked.mean()), float((has_good[:, None] & ~blocked).mean())


def _points(points: np.ndarray) -> str:
    """'(x, y), (x, y)' in m."""
    return ", ".join(f"({x:.2f}, {y:.2f})" for x, y in points)


def _tau_index(ctx: Context, tau: float = 0.2) -> int:
    return int(np.argmin(np.abs(np.asarray(ctx.settings.taus) - tau)))


def claims(ctx: Context, tables: dict, all_masks: list[np.ndarray]) -> list[Claim]:
    s = ctx.settings
    ti = _tau_index(ctx)
    tau = s.taus[ti]
    raw = tables[RAW]
    qd, gpn = raw["QD"][:, :, ti], raw["GPN"][:, :, ti]  # (rates, K)
    k_low, k_high = 0, len(s.ks) - 1
    zero = [i for i, t in enumerate(s.taus) if t < 0.1]
    above = [i for i, t in enumerate(s.taus) if t >= 0.1]
    # "Success rate" of Fig. 4 (middle): SuccessesProportion averaged over rates and k.
    curve = {m: table.mean(axis=(0, 1)) for m, table in raw.items()}
    planner = tables[PLANNER]
    best = max(planner, key=lambda m: planner[m][:, :, ti].mean())
    # Why the raw protocol's k = 1 falls short, per method: targets with no good throw at all,
    # and maps that block a cell every good throw of a target touches (`shared_cells`).
    shared = {m: shared_cells(ctx, ctx.pool(m), tau, all_masks) for m in (REFINED, "GPN", "QD")}
    good = {m: _good_throws(ctx, ctx.pool(m), tau).sum(axis=1) for m in (REFINED, "GPN", "QD")}
    none_good = {m: float((good[m] == 0).mean()) for m in good}
    k_top = s.ks[k_high]
    # Of the GPN's raw throws, the share ruckig retimes and python-fcl finds free.
    feasibility = gpn_feasibility(ctx)
    gpn_good = feasibility["retimed_share"] * feasibility["free_share_of_retimed"]
    why_k1 = (
        f"two losses bound it at k = {s.ks[k_low]}: targets with no good raw throw (clean and "
        f"within {tau:g} m with no obstacles; GPN {none_good['GPN']:.0%} of targets, QD "
        f"{none_good['QD']:.0%}), and (target, map) pairs where a cell every good throw of the "
        f"target touches is blocked (GPN {shared['GPN'][0]:.1%}, QD {shared['QD'][0]:.1%}, mean "
        f"over rates): GPN at most {shared['GPN'][1]:.3f} (measured "
        f"{gpn[:, k_low].mean():.3f}), QD at most {shared['QD'][1]:.3f} (measured "
        f"{qd[:, k_low].mean():.3f})"
    )
    why_k_high = (
        f"at k = {k_top} a target needs {k_top} good throws: {int((good['GPN'] < k_top).sum())} "
        f"of {len(ctx.targets)} targets have fewer from the GPN (QD "
        f"{int((good['QD'] < k_top).sum())}), as {1 - gpn_good:.0%} of its raw throws leave the "
        "joint range or collide with the robot itself (Experiment 1)"
    )
    rows = [
        Claim(
            "both methods succeed more at low occlusion and low k than at high occlusion and k",
            f"τ={tau:g}: QD {qd[0, k_low]:.2f} → {qd[-1, k_high]:.2f}, GPN {gpn[0, k_low]:.2f} → "
            f"{gpn[-1, k_high]:.2f} (rate {s.occlusion_rates[0]:.0%}, k={s.ks[k_low]} → rate "
            f"{s.occlusion_rates[-1]:.0%}, k={s.ks[k_high]})",
            bool(qd[0, k_low] > qd[-1, k_high] and gpn[0, k_low] > gpn[-1, k_high]),
        ),
        Claim(
            f"at k = {s.ks[k_low]} the GPN is much higher than QD (τ = 0.2)",
            f"mean over rates: GPN {gpn[:, k_low].mean():.2f}, QD {qd[:, k_low].mean():.2f}, "
            f"flow {raw['flow'][:, k_low, ti].mean():.2f}",
            bool(gpn[:, k_low].mean() > qd[:, k_low].mean()),
            why_k1,
        ),
        Claim(
            f"at k = {s.ks[k_high]} QD is slightly better than the GPN, both low (QD about 10 %)",
            f"mean over rates: QD {qd[:, k_high].mean():.2f}, GPN {gpn[:, k_high].mean():.2f}",
            bool(qd[:, k_high].mean() >= gpn[:, k_high].mean() and qd[:, k_high].mean() < 0.3),
            f"QD is ahead, but not low: its {s.throws} nearest throws all land within a few cm "
            f"(Experiment 1), so most targets keep enough unblocked ones; {why_k_high}",
        ),
    ]
    if zero:
        rows.append(
            Claim(
                "for τ < 0.1 m neither method succeeds",
                f"success at τ={s.taus[zero[-1]]:g}: QD {curve['QD'][zero[-1]]:.3f}, GPN "
                f"{curve['GPN'][zero[-1]]:.3f}",
                bool(curve["QD"][zero].max() < 0.05 and curve["GPN"][zero].max() < 0.05),
            )
        )
    if above:
        wins = int(sum(curve["GPN"][i] > curve["QD"][i] for i in above))
        rows.append(
            Claim(
                "for every τ ≥ 0.1 m the GPN's success rate beats QD's (mean over rates and k)",
                f"GPN ahead at {wins} of {len(above)} τ values; at τ={tau:g}: GPN "
                f"{curve['GPN'][ti]:.2f}, QD {curve['QD'][ti]:.2f}",
                wins == len(above),
                f"the mean over k is set at both ends; {why_k1}; {why_k_high}",
            )
        )
    refined = raw[REFINED]
    tight = _tau_index(ctx, 0.1)
    # Of the refined raw throws ruckig retimes, those python-fcl finds free; and the targets
    # where no raw throw is both.
    pool = ctx.pool(REFINED)
    executable = pool.checks.executable.reshape(pool.shape)[:, : s.throws]
    free = pool.checks.free.reshape(pool.shape)[:, : s.throws] & executable
    refined_free = float(free.sum() / max(executable.sum(), 1))
    stuck = ctx.targets[~free.any(axis=1)]
    rows.append(
        Claim(
            f"(this stack's target) GPN + refinement: SuccessesProportion(k = {s.ks[k_low]}, "
            f"τ = {s.taus[tight]:g}) ≥ 0.9 over the occlusion rates, and ≥ QD's at every k "
            f"for τ = {tau:g}",
            f"k = {s.ks[k_low]}, τ = {s.taus[tight]:g}: mean "
            f"{refined[:, k_low, tight].mean():.2f} (QD {raw['QD'][:, k_low, tight].mean():.2f});"
            f" τ = {tau:g}, per k (mean over rates): GPN + refinement "
            f"{np.round(refined[:, :, ti].mean(axis=0), 2).tolist()}, QD "
            f"{np.round(qd.mean(axis=0), 2).tolist()}",
            bool(
                refined[:, k_low, tight].mean() >= 0.9
                and (refined[:, :, ti].mean(axis=0) >= qd.mean(axis=0)).all()
            ),
            f"refined throws land on their aim (the target, or beside the pedestal where no "
            f"ball touches down clean), so they share its cells: on {shared[REFINED][0]:.1%} "
            f"of (target, map) pairs (mean over rates) a cell every one of a target's good "
            f"throws (clean, within {tau:g} m with no obstacles) touches is blocked and all of "
            f"them fail together, which bounds its SuccessesProportion at k = {s.ks[k_low]} by "
            f"{shared[REFINED][1]:.3f} (measured {refined[:, k_low, ti].mean():.3f}); QD's "
            f"landings scatter a few cm: {shared['QD'][0]:.1%}, bound "
            f"{shared['QD'][1]:.3f} (measured {qd[:, k_low].mean():.3f}). At k = {k_top}: "
            f"with no obstacles {int((good[REFINED] < k_top).sum())} targets have fewer than "
            f"{k_top} good refined throws (QD {int((good['QD'] < k_top).sum())}), as "
            f"{1 - refined_free:.0%} of the retimable ones collide with the robot itself or "
            f"the floor (raw: no fcl filter)"
            + (f", and none is retimable and free at {_points(stuck)}" if len(stuck) else ""),
        )
    )
    rows.append(
        Claim(
            "(this stack) the best method under the planner's protocol, τ = 0.2",
            f"{best}: mean SuccessesProportion over rates and k "
            f"{planner[best][:, :, ti].mean():.2f}"
            f" (QD planner {planner['QD'][:, :, ti].mean():.2f}, QD raw {qd.mean():.2f})",
            None,
        )
    )
    return rows


def figure_heat_maps(ctx: Context, tables: dict) -> str:
    """Fig. 4 left: SuccessesProportion(k, τ = 0.2) over occlusion rate × k."""
    s, ti = ctx.settings, _tau_index(ctx)
    panels = [
        ("QD", None),
        ("GPN", None),
        ("GPN", "QD"),
        (REFINED, None),
        (REFINED, "QD"),
        ("flow", None),
        ("flow", "QD"),
        (PROJECTED_FLOW, None),
        (PROJECTED_FLOW, "QD"),
    ]
    fig, axes = plt.subplots(
        len(PROTOCOLS),
        len(panels),
        figsize=(3.1 * len(panels), 3.2 * len(PROTOCOLS)),
        squeeze=False,
    )
    for row, protocol in enumerate(PROTOCOLS):
        for col, (method, minus) in enumerate(panels):
            values = tables[protocol][method][:, :, ti]
            if minus:
                values = values - tables[protocol][minus][:, :, ti]
            ax = axes[row, col]
            image = ax.imshow(
                values.T,
                origin="lower",
                aspect="auto",
                cmap="RdBu" if minus else "viridis",
                vmin=-1 if minus else 0,
                vmax=1,
                extent=[-0.5, len(s.occlusion_rates) - 0.5, s.ks[0] - 0.5, s.ks[-1] + 0.5],
            )
            ax.set_xticks(range(len(s.occlusion_rates)), [f"{r:.0%}" for r in s.occlusion_rates])
            ax.set_xlabel("occlusion rate")
            ax.set_ylabel("k (hits needed)")
            ax.set_title(f"{method}{' − ' + minus if minus else ''}, {protocol}", fontsize=9)
            fig.colorbar(image, ax=ax, fraction=0.046)
    fig.suptitle(f"SuccessesProportion(k, τ = {s.taus[ti]:g} m), {s.maps} maps per rate")
    return save_figure(fig, ctx.out / "fig4_heat_maps.png")


def figure_tau(ctx: Context, tables: dict) -> str:
    """Fig. 4 middle: success rate against τ, averaged over occlusion rates and k."""
    s = ctx.settings
    fig, ax = plt.subplots(figsize=(6, 4))
    for protocol in PROTOCOLS:
        for method, table in tables[protocol].items():
            ax.plot(
                s.taus,
                table.mean(axis=(0, 1)),
                "o-" if protocol == RAW else "s--",
                label=f"{method}, {protocol}",
            )
    ax.set_xlabel("τ (m)")
    ax.set_ylabel("SuccessesProportion, mean over rates and k")
    ax.legend(fontsize=8)
    return save_figure(fig, ctx.out / "fig4_tau.png")


def figure_map(ctx: Context) -> str:
    """Fig. 4 right: one random map at the highest rate, with flow's first throws' flights."""
    masks = occlusion_masks(ctx, len(ctx.settings.occlusion_rates) - 1)[0]
    pool = ctx.pool("flow")
    fig, ax = plt.subplots(figsize=(5, 5))
    for cell, blocked in zip(ctx.cells, masks, strict=True):
        if blocked:
            x, y, _ = cell.center
            hx, hy, _ = cell.half_extents
            ax.add_patch(plt.Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, color="0.4"))
    t_count, p_count = pool.shape
    flights = pool.outcomes.waypoints.reshape(t_count, p_count, -1, 3)
    for t in range(t_count):
        for path in flights[t, : min(3, p_count)]:
            ax.plot(path[:, 0], path[:, 1], "b-", linewidth=0.6, alpha=0.6)
    ax.plot(ctx.targets[:, 0], ctx.targets[:, 1], "m+", markersize=8)
    ax.plot(0, 0, "k^", markersize=9)
    (x0, x1), (y0, y1) = ctx.occlusion_area
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_title(f"a map at {ctx.settings.occlusion_rates[-1]:.0%} occlusion; flow's flights")
    return save_figure(fig, ctx.out / "fig4_map.png")
