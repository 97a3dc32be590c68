"""Experiment 3 (paper IV.D, Fig. 5): a wall between robot and target, five methods.

For each random goal/wall setup, each method's throws are executed in the emulator with the wall
standing: QD lookup, the GPN, flow matching, the conditional KDE (Scott's bandwidth, untuned)
and Bayesian optimisation from the best QD throw (each trial executed, 10 trials). Measured over
the setups: landing error (RMSE of the balls that reached the floor), diversity of the flights,
the collision rate (robot or ball touching anything but the floor, among executed throws) and
SuccessesProportion(k, τ) over the setups.

Under the planner's protocol, the sampled methods throw the first n of their pool that pass the
planner's checks with the wall known; BayesOpt's trials are checked the same way, and a trial
the planner refuses is not executed and counts as a miss of the budget.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from gpn_hil.experiments import metrics
from gpn_hil.experiments.context import PROJECTED_FLOW, REFINED, Context
from gpn_hil.experiments.execution import Outcomes
from gpn_hil.experiments.protocols import PLANNER, PROTOCOLS, RAW
from gpn_hil.experiments.report import Claim, save_figure
from gpn_hil.learning.baselines import BayesOptSearch, RepertoireLookup
from gpn_hil.learning.generative.base import LandingArea
from gpn_hil.motion.obstacles import (
    BoxObstacle,
    ObstacleMap,
    ObstacleMapError,
    robot_keep_out,
    wall_between,
)

METHODS = ("QD", "GPN", REFINED, "flow", PROJECTED_FLOW, "KDE", "BayesOpt")
MIN_DISTANCE = 1.0  # m: a wall needs room between the robot and the target


def place_wall(
    target: np.ndarray,
    rng: np.random.Generator,
    keep_out: tuple[np.ndarray, np.ndarray],
    **ranges: Any,
) -> BoxObstacle | None:
    """A random wall between robot and `target` (`wall_between` with `ranges`), or None if it
    would stand on the robot's keep-out."""
    wall = wall_between(target, rng, **ranges)
    try:
        ObstacleMap((wall,)).check_clear_of(keep_out)
    except ObstacleMapError:
        return None
    return wall


def setups(ctx: Context) -> list[tuple[np.ndarray, BoxObstacle]]:
    """The random (target, wall) pairs: targets uniform over the grid's box where the
    repertoire lands, at least 1 m out; walls by `wall_between`, clear of the robot."""
    rng = np.random.default_rng([ctx.settings.seed, 3])
    area, keep_out = LandingArea.of(ctx.landing), robot_keep_out(ctx.model)
    low, high = ctx.targets.min(0), ctx.targets.max(0)
    if ctx.settings.grid == 1:
        low, high = ctx.landing.min(0), ctx.landing.max(0)
    chosen = []
    for _ in range(10_000):
        target = rng.uniform(low, high)
        if area.outside(target[None])[0] or np.linalg.norm(target) < MIN_DISTANCE:
            continue
        wall = place_wall(target, rng, keep_out)
        if wall is None:
            continue
        chosen.append((target, wall))
        if len(chosen) == ctx.settings.walls:
            return chosen
    raise RuntimeError("could not place the walls: the repertoire's landing area is too small")


def _throws(
    ctx: Context, method: str, protocol: str, target: np.ndarray, wall: BoxObstacle, index: int
) -> dict:
    """The method's executed throws at one setup (cached)."""
    s, obstacles = ctx.settings, (wall,)

    def compute() -> dict[str, np.ndarray]:
        if method == "BayesOpt":
            tried: list[Outcomes] = []

            def evaluate(policy: np.ndarray) -> np.ndarray | None:
                if protocol == PLANNER:
                    check = ctx.executor.check(policy[None], obstacles)
                    if not (check.executable[0] and check.free[0]):
                        return None  # refused by the planner: not executed, a lost trial
                outcome = ctx.executor.execute(policy[None], obstacles)
                tried.append(outcome)
                return outcome.landing[0] if outcome.clean[0] else None

            lookup = ctx.samplers["QD"]
            assert isinstance(lookup, RepertoireLookup)
            search = BayesOptSearch(lookup, evaluate)
            search.sample(target, s.throws, seed=s.seed + index)
            outcomes = tried
        else:
            # The refined GPN knows the wall, as the live planner does (the others ignore it).
            if protocol == RAW:
                policies = ctx.draw(
                    method, target[None], s.throws, seed_offset=10 + index, obstacles=obstacles
                )[0]
            else:
                pool = ctx.draw(
                    method, target[None], s.pool, seed_offset=10 + index, obstacles=obstacles
                )[0]
                policies = ctx.planner_pick(pool, target, s.throws, obstacles)
            outcomes = (
                [ctx.executor.execute(policies, obstacles, f"{method} wall {index}")]
                if len(policies)
                else []
            )
        arrays = {"count": np.array(sum(len(o.executed) for o in outcomes))}
        if outcomes:
            arrays.update(Outcomes.concatenate(outcomes).to_arrays(""))
        return arrays

    key = ctx.key(
        "throws", "pool", "seed", extra=[ctx.method_inputs(method), protocol, index, wall.center]
    )
    return ctx.cached(f"wall-{index}-{method}-{protocol}", key, compute)


def measures(ctx: Context, per_setup: list[tuple[np.ndarray, dict]]) -> dict:
    """A method's measures over the setups; missing throws (refused, too few) are misses."""
    s = ctx.settings
    rmse, spread, hits, collided, executed, worst = [], [], [], [], 0, 0.0
    for target, arrays in per_setup:
        if int(arrays["count"]) == 0:
            rmse.append(float("nan"))
            spread.append(0.0)
            hits.append(np.zeros(s.throws, dtype=bool))
            continue
        out = Outcomes.from_arrays(arrays, "")
        errors = out.errors(np.broadcast_to(target, out.landing.shape))
        rmse.append(metrics.rmse(errors))
        landed = errors[np.isfinite(errors)]
        worst = max(worst, float(landed.max())) if len(landed) else worst
        spread.append(metrics.diversity(out.waypoints[out.executed]))
        hit = out.clean & (errors <= s.wall_tau)
        hits.append(np.pad(hit, (0, s.throws - len(hit))))
        collided.extend(out.collided[out.executed].tolist())
        executed += int(out.executed.sum())
    return {
        "error_m": float(np.nanmean(rmse)) if np.isfinite(rmse).any() else float("nan"),
        "largest_error_m": worst,
        "diversity_m": float(np.mean(spread)),
        "collision_rate": float(np.mean(collided)) if collided else 0.0,
        "executed_share": executed / (s.throws * len(per_setup)),
        "hits_per_setup": [int(h.sum()) for h in hits],
        "successes_proportion": float(metrics.successes_proportion(np.array(hits), [s.wall_k])[0]),
    }


def run(ctx: Context) -> dict:
    """Experiment 3; the numbers, the claims and the figures."""
    placed = setups(ctx)
    results: dict = {
        "setups": [{"target": t.tolist(), "wall": asdict(w)} for t, w in placed],
        "k": ctx.settings.wall_k,
        "tau_m": ctx.settings.wall_tau,
        "protocols": {},
    }
    for protocol in PROTOCOLS:
        results["protocols"][protocol] = {
            method: measures(
                ctx,
                [
                    (target, _throws(ctx, method, protocol, target, wall, i))
                    for i, (target, wall) in enumerate(placed)
                ],
            )
            for method in METHODS
        }
    results["figures"] = [figure(ctx, results)]
    results["claims"] = [c.to_dict() for c in claims(ctx, results)]
    return results


def claims(ctx: Context, results: dict) -> list[Claim]:
    raw, planner = results["protocols"][RAW], results["protocols"][PLANNER]
    k, tau = ctx.settings.wall_k, ctx.settings.wall_tau
    sp = {m: raw[m]["successes_proportion"] for m in METHODS}
    most_accurate = min(METHODS, key=lambda m: np.nan_to_num(raw[m]["error_m"], nan=np.inf))
    best = max(planner, key=lambda m: planner[m]["successes_proportion"])
    return [
        Claim(
            "the GPN is not the most accurate model",
            f"lowest error: {most_accurate} {raw[most_accurate]['error_m']:.3f} m; GPN "
            f"{raw['GPN']['error_m']:.3f} m",
            most_accurate != "GPN",
            f"the error is the RMSE of every executed throw, also those the wall or the robot "
            f"deflects: GPN + refinement hit {sum(raw[REFINED]['hits_per_setup'])} of "
            f"{ctx.settings.throws * len(raw[REFINED]['hits_per_setup'])} "
            f"({raw[REFINED]['hits_per_setup']} per setup) and the GPN "
            f"{sum(raw['GPN']['hits_per_setup'])} ({raw['GPN']['hits_per_setup']}), yet GPN + "
            f"refinement's error is {raw[REFINED]['error_m']:.3f} m: its farthest throw landed "
            f"{raw[REFINED]['largest_error_m']:.2f} m from the target (the GPN's "
            f"{raw['GPN']['largest_error_m']:.2f} m)",
        ),
        Claim(
            f"the GPN's SuccessesProportion(k={k}, τ={tau:g}) is the best overall",
            ", ".join(f"{m} {sp[m]:.2f}" for m in METHODS),
            sp["GPN"] >= max(sp.values()),
            f"the GPN's hits per setup are {raw['GPN']['hits_per_setup']} (it lands "
            f"{raw['GPN']['error_m']:.2f} m from the targets on average: some of its throws "
            "collide with the robot itself, Experiment 1); QD's lookup hits with most of its "
            f"10 throws ({raw['QD']['hits_per_setup']}) because its nearest throws include "
            "styles the wall does not block (Experiment 1: accurate and diverse here)",
        ),
        Claim(
            "KDE and BayesOpt often self-collide or hit the obstacle (more than the GPN)",
            ", ".join(f"{m} {raw[m]['collision_rate']:.0%}" for m in METHODS) + " collided",
            raw["KDE"]["collision_rate"] > raw["GPN"]["collision_rate"]
            and raw["BayesOpt"]["collision_rate"] > raw["GPN"]["collision_rate"],
        ),
        Claim(
            "BayesOpt cannot succeed within its 10 trials",
            f"BayesOpt hits per setup: {raw['BayesOpt']['hits_per_setup']}, SuccessesProportion "
            f"{sp['BayesOpt']:.2f}",
            sp["BayesOpt"] < sp["GPN"],
            "BayesOpt starts from the best QD throw, which already hits where the wall does not "
            "block it; where it does, the 10 trials in a ±2 % box around it never get past "
            f"the wall (hits per setup {raw['BayesOpt']['hits_per_setup']})",
        ),
        Claim(
            f"(this stack's target) the GPN (+ refinement) has the highest "
            f"SuccessesProportion(k={k}, τ={tau:g})",
            f"GPN {sp['GPN']:.2f}, GPN + refinement {sp[REFINED]:.2f}; best of the others "
            + f"{max(v for m, v in sp.items() if m not in ('GPN', REFINED)):.2f}",
            max(sp["GPN"], sp[REFINED]) >= max(sp.values()),
        ),
        Claim(
            "(this stack) the best method under the planner's protocol",
            f"{best}: SuccessesProportion {planner[best]['successes_proportion']:.2f}, collision "
            f"rate {planner[best]['collision_rate']:.0%}; "
            + ", ".join(f"{m} {planner[m]['successes_proportion']:.2f}" for m in METHODS),
            None,
        ),
    ]


def figure(ctx: Context, results: dict) -> str:
    """Fig. 5: error, diversity, collision rate and SuccessesProportion per method."""
    panels = (
        ("error_m", "landing error (m)"),
        ("diversity_m", "diversity (m)"),
        ("collision_rate", "collision rate"),
        (
            "successes_proportion",
            f"SuccessesProportion(k={ctx.settings.wall_k}, τ={ctx.settings.wall_tau:g})",
        ),
    )
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
    x = np.arange(len(METHODS))
    for ax, (key, label) in zip(axes, panels, strict=True):
        for offset, protocol in ((-0.2, RAW), (0.2, PLANNER)):
            values = [results["protocols"][protocol][m][key] for m in METHODS]
            ax.bar(
                x + offset,
                np.nan_to_num(values),
                0.4,
                label=protocol,
                hatch="//" if protocol == PLANNER else None,
            )
        ax.set_xticks(x, METHODS, fontsize=8)
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Experiment 3: a wall between robot and target, {ctx.settings.walls} setups")
    return save_figure(fig, ctx.out / "fig5.png")
