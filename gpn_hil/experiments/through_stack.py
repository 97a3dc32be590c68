"""Experiment 1 on the "real Baxter" through the whole HIL stack: the paper's third column of
Fig. 2 (issue #16, item 4).

The paper threw its GPN's samples on the physical Baxter, 3 times per grid target, tracked by
OptiTrack, and found the results "comparable to the simulated case". Here the grid of
Experiment 1 (`Context.targets`) is thrown through running stacks (`gpn_hil.hil.stack.
local_stack`): each throw is a one-attempt request to the live planner with its defaults
(the experiments' GPN, `Context.gpn`, refined: the planner's default model, and the paper's
column is its GPN's too),
executed by the driver and seen landing by the tracker. The same requests go to every column,
so the planner sends the same throw to each but the robust one (a request's candidates depend
only on its target and seed):

- **emulator**: the in-process pybullet driver, ideal (the other experiments' world);
- **emulator+gap**: the same with the reality gap ('baxter' preset, seed 0);
- **baxter**: the Baxter ROS 1 driver streaming JointCommands in POSITION mode at 100 Hz (the
  shipped `deploy/baxter.json`) to the pybullet Baxter impersonating the robot on its wire
  (`robot_emulator.wire_robots`), in real time;
- **baxter+gap**: the same robot with the reality gap: the stand-in for the real Baxter;
- **baxter-velocity+gap**: the same, the driver streaming VELOCITY at 500 Hz instead;
- **baxter+gap+robust**: baxter+gap with the planner's `--robust` order (of its candidates on
  the target, the throw whose landing moves least when the joints are off their commanded
  speeds at release, `gpn_hil.throw.sensitivity`): other throws than the columns before it,
  chosen for the POSITION mode's error.

Per column and target: the RMSE of the tracked landings, the diversity of the throws sent (the
forward model's flights of the executed policies: the tracker reports landings, not whole
paths) and their harmonic mean; and per throw the landing's distance from the same throw's in
the first column, which separates what the wire adds from what the gap adds.
"""

from __future__ import annotations

import hashlib
from functools import cache, partial
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from gpn_hil.experiments.context import Context
from gpn_hil.experiments.report import Claim, save_figure
from gpn_hil.experiments.settings import STACK_COLUMNS
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import local_stack
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.requests import AttemptOutcome
from gpn_hil.throw.forward_model import ForwardModel
from gpn_hil.throw.measures import diversity, harmonic_mean

TAU = 0.1  # a throw "within τ" in the summary, m
GAP_SEED = 0


class StackColumn(NamedTuple):
    """How one column's stack runs: the arm driver's backend, the reality gap on, the emulator
    faster than real time, the driver's config, and the planner's --robust order."""

    backend: str
    gap: bool
    fast: bool
    driver_config: dict | None = None
    robust: bool = False


COLUMNS: dict[str, StackColumn] = {
    "emulator": StackColumn("emulator", False, True),
    "emulator+gap": StackColumn("emulator", True, True),
    "baxter": StackColumn("baxter", False, False),
    "baxter+gap": StackColumn("baxter", True, False),
    "baxter-velocity+gap": StackColumn("baxter", True, False, {"mode": "VELOCITY", "rate_hz": 500}),
    "baxter+gap+robust": StackColumn("baxter", True, False, robust=True),
}
assert tuple(COLUMNS) == STACK_COLUMNS  # the settings validate against the same names
REAL = "baxter+gap"  # the column that stands in for the paper's real Baxter
SIMULATED = "emulator"  # and for its simulation
# "Comparable", as the paper found its real throws: mean harmonic means within this share.
COMPARABLE_SHARE = 0.1
REQUEST_TIMEOUT_S = 120.0


def throw_column(ctx: Context, label: str) -> dict[str, np.ndarray]:
    """One column's throws, target by target, seeds 0 … stack_throws − 1.

    Returns arrays, one row per throw: 'target' (T·n,) index, 'seed', 'landed' (hit or miss,
    seen by the tracker), 'error' (m, NaN if not landed), 'observed' (T·n, 2) landing (NaN),
    'policy' (T·n, 15) the throw sent (NaN if none), 'outcome' and 'reason' (str).
    """
    column = COLUMNS[label]
    gap = {"seed": GAP_SEED} if column.gap else None
    rows: list[tuple] = []
    with (
        local_stack(
            backend=column.backend,
            fast=column.fast,
            model=str(ctx.gpn),
            robust=column.robust,
            reality_gap=gap,
            driver_config=column.driver_config,
        ) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        operator = Operator(session)
        try:
            jobs = [
                (index, seed)
                for index in range(len(ctx.targets))
                for seed in range(ctx.settings.stack_throws)
            ]
            for index, seed in tqdm(
                jobs, desc=f"stack {label}", unit="throw", disable=not ctx.progress
            ):
                result, attempts = operator.throw(
                    ctx.targets[index], TAU, 1, adapt=False, seed=seed, timeout_s=REQUEST_TIMEOUT_S
                )
                attempt = attempts[0] if attempts else None
                landed = attempt is not None and attempt.outcome in (
                    AttemptOutcome.HIT,
                    AttemptOutcome.MISS,
                )
                rows.append(
                    (
                        index,
                        seed,
                        landed,
                        attempt.error_m if landed and attempt else np.nan,
                        attempt.observed if landed and attempt else (np.nan, np.nan),
                        attempt.policy if attempt and attempt.policy else [np.nan] * 15,
                        str(attempt.outcome) if attempt else f"no attempt ({result.status})",
                        result.reason if attempt is None else attempt.reason,
                    )
                )
        finally:
            operator.close()
    columns = list(zip(*rows, strict=True))
    return {
        "target": np.array(columns[0], dtype=int),
        "seed": np.array(columns[1], dtype=int),
        "landed": np.array(columns[2], dtype=bool),
        "error": np.array(columns[3], dtype=float),
        "observed": np.array(columns[4], dtype=float).reshape(-1, 2),
        "policy": np.array(columns[5], dtype=float).reshape(-1, 15),
        "outcome": np.array(columns[6], dtype=str),
        "reason": np.array(columns[7], dtype=str),
    }


def summarise(
    ctx: Context, throws: dict[str, np.ndarray], first: dict[str, np.ndarray] | None
) -> dict:
    """A column's figures; `first`: the first column's throws, row for row."""
    forward = ForwardModel(ctx.model)
    rmse, spread = [], []
    for index in range(len(ctx.targets)):
        mine = throws["target"] == index
        errors = throws["error"][mine & throws["landed"]]
        rmse.append(float(np.sqrt(np.mean(errors**2))) if len(errors) else np.nan)
        sent = throws["policy"][mine & np.isfinite(throws["policy"]).all(axis=1)]
        if len(sent) >= 2:
            spread.append(diversity(forward.ball_waypoints(forward.predict(sent))))
        else:
            spread.append(np.nan)
    rmse_a, spread_a = np.array(rmse), np.array(spread)
    # Diversity needs two throws sent to a target; where there were fewer it is not known, and
    # neither is the harmonic mean (a target nothing landed at scores 0, as in Experiment 1).
    hm = np.where(np.isfinite(spread_a), harmonic_mean(rmse_a, spread_a), np.nan)
    landed = throws["landed"]
    summary: dict = {
        "throws": len(landed),
        "landed": int(landed.sum()),
        "within_tau": int((landed & (throws["error"] <= TAU)).sum()),
        "rmse_m_per_target": rmse,
        "diversity_m_per_target": spread,
        "harmonic_mean_per_target": hm.tolist(),
        "rmse_m_median": _nan_median(rmse_a),
        "diversity_m_median": _nan_median(spread_a),
        "harmonic_mean_mean": float(np.nanmean(hm)) if np.isfinite(hm).any() else np.nan,
        "not_landed": sorted(
            {
                f"{o}: {r}" if r else o
                for o, r, ok in zip(throws["outcome"], throws["reason"], landed, strict=True)
                if not ok
            }
        ),
    }
    if first is not None:
        same = (
            landed
            & first["landed"]
            & np.all(np.isclose(throws["policy"], first["policy"], rtol=0, atol=1e-9), axis=1)
        )
        moved = np.linalg.norm(throws["observed"][same] - first["observed"][same], axis=1)
        summary["same_throw_pairs"] = int(same.sum())
        summary["moved_from_first_column_m"] = (
            {"median": float(np.median(moved)), "p90": float(np.percentile(moved, 90))}
            if len(moved)
            else None
        )
    return summary


@cache
def stack_code_digest() -> str:
    """A digest of the arm drivers' and the emulators' modules (the `*.py` files of
    `gpn_hil/drivers` and `robot_emulator`), the code a column's throws depend on most after the
    live planner's (`Context.refiner_digest`). The wire codecs, the tracker and the stack's
    plumbing are not in it: a change there that moves throws needs the stack stages cleared."""
    import robot_emulator

    # Read as files, not imported: the experiments layer does not import the drivers'.
    drivers = Path(__file__).resolve().parents[1] / "drivers"
    folders = [drivers, Path(str(robot_emulator.__file__)).parent]
    files = sorted(path for folder in folders for path in folder.glob("*.py"))
    return hashlib.sha256(b"".join(path.read_bytes() for path in files)).hexdigest()[:16]


def _nan_median(values: np.ndarray) -> float:
    return float(np.nanmedian(values)) if np.isfinite(values).any() else float("nan")


def run(ctx: Context) -> dict:
    """Fig. 2's third column through the stack; the numbers, the claims and the figure."""
    s = ctx.settings
    columns: dict[str, dict[str, np.ndarray]] = {}
    summaries: dict[str, dict] = {}
    for label in s.stack_columns:
        column = COLUMNS[label]
        key = ctx.key(
            "grid",
            "seed",
            "stack_throws",
            # The live planner refines: its code is part of what the throws depend on, as the
            # driver's and the emulated arm's are.
            extra=[
                label,
                *column,
                GAP_SEED,
                f"GPN@{ctx.sampler_digests['GPN']}@{ctx.refiner_digest}",
                f"stack@{stack_code_digest()}",
                *([f"sensitivity@{ctx.sensitivity_digest}"] if column.robust else []),
            ],
        )
        columns[label] = ctx.cached(f"stack-{label}", key, partial(throw_column, ctx, label))
        first = columns[s.stack_columns[0]] if label != s.stack_columns[0] else None
        summaries[label] = summarise(ctx, columns[label], first)
    results = {
        "targets": ctx.targets.tolist(),
        "throws_per_target": s.stack_throws,
        "tau_m": TAU,
        "columns": summaries,
    }
    results["claims"] = [c.to_dict() for c in claims(summaries)]
    results["figures"] = [figure(ctx, summaries)]
    return results


def claims(summaries: dict[str, dict]) -> list[Claim]:
    rows = []
    if SIMULATED in summaries and REAL in summaries:
        simulated, real = summaries[SIMULATED], summaries[REAL]
        both = (real["harmonic_mean_mean"], simulated["harmonic_mean_mean"])
        close = (
            abs(both[0] - both[1]) <= COMPARABLE_SHARE * both[1]
            if np.isfinite(both).all()
            else None  # fewer than 2 throws per target: no diversity, no harmonic mean
        )
        moved = real.get("moved_from_first_column_m")
        rows.append(
            Claim(
                "(iv) sampled throws executed on the real Baxter are comparable to the "
                f"simulated case (here: the live planner's, the '{REAL}' column against "
                f"'{SIMULATED}', mean harmonic mean within {COMPARABLE_SHARE:.0%})",
                f"mean harmonic mean {real['harmonic_mean_mean']:.3f} vs "
                f"{simulated['harmonic_mean_mean']:.3f}; RMSE per target median "
                f"{real['rmse_m_median'] * 100:.1f} cm vs {simulated['rmse_m_median'] * 100:.1f} "
                f"cm; within {TAU:g} m {real['within_tau']} vs {simulated['within_tau']} of "
                f"{real['throws']}",
                None if close is None else bool(close),
                "the same throws land "
                + (f"{moved['median'] * 100:.1f} cm (median) " if moved else "")
                + f"from where the '{next(iter(summaries))}' column lands them; the other columns "
                "say how much of that is the gap and how much the wire",
            )
        )
    for label, summary in summaries.items():
        moved = summary.get("moved_from_first_column_m")
        rows.append(
            Claim(
                f"(this stack) column '{label}'",
                f"RMSE per target median {summary['rmse_m_median'] * 100:.1f} cm, diversity "
                f"{summary['diversity_m_median']:.3f} m, mean harmonic mean "
                f"{summary['harmonic_mean_mean']:.3f}; {summary['landed']} of "
                f"{summary['throws']} seen landing, {summary['within_tau']} within {TAU:g} m"
                + (
                    f"; the same throw {moved['median'] * 100:.1f} cm (median, p90 "
                    f"{moved['p90'] * 100:.1f}) from the first column's landing"
                    if moved
                    else ""
                )
                + (
                    f"; not landed: {'; '.join(summary['not_landed'])}"
                    if summary["not_landed"]
                    else ""
                ),
                None,
            )
        )
    return rows


def figure(ctx: Context, summaries: dict[str, dict]) -> str:
    """Landing RMSE per target, one bar per column (log scale: a wild throw does not squash
    the rest)."""
    fig, axis = plt.subplots(figsize=(10, 4.5))
    targets = ctx.targets
    width = 0.8 / len(summaries)
    for k, (label, summary) in enumerate(summaries.items()):
        values = np.array(summary["rmse_m_per_target"], float)
        axis.bar(
            np.arange(len(targets)) + k * width,
            np.where(np.isfinite(values), np.maximum(values, 1e-4), np.nan),
            width,
            label=f"{label}: median {summary['rmse_m_median'] * 100:.1f} cm",
        )
    axis.set_yscale("log")
    axis.axhline(TAU, color="grey", lw=0.8, ls="--")
    axis.set_xticks(np.arange(len(targets)) + 0.4 - width / 2)
    axis.set_xticklabels([f"({x:.1f},{y:.1f})" for x, y in targets], rotation=90, fontsize=7)
    axis.set_ylabel("landing RMSE per target, m (log)")
    axis.set_title(
        "Fig. 2, third column: the live planner through the HIL stack, "
        f"{ctx.settings.stack_throws} throws per target (no bar: nothing landed)"
    )
    axis.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, ctx.out / "fig2_stack.png")
