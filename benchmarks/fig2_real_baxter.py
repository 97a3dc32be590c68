"""The paper's third column of Fig. 2, "real Baxter", through the whole HIL stack (issue #16,
item 4).

Experiment 1's 5×5 grid (`gpn_hil.experiments.context.target_grid`), 3 throws per target as the
paper threw on its Baxter, each a one-attempt request to the live planner (the shipped flow
model, refined: the daemon's defaults) with seed k, executed by a running stack
(`gpn_hil.hil.stack.local_stack`) and seen by the tracker. Five columns, the same requests in
each, so the planner sends the same throw to each (a fresh request samples the same candidates
for the same seed):

- **emulator**: the in-process pybullet driver, ideal (the experiments' world);
- **emulator + gap**: the same with the reality gap ('baxter' preset, `--gap-seed`);
- **Baxter wire**: the Baxter ROS 1 driver streaming JointCommands at 100 Hz to the pybullet
  Baxter impersonating the robot on its wire (`robot_emulator.wire_robots`), in real time;
- **Baxter wire + gap**: the same robot with the reality gap: the stand-in for a real Baxter;
- **Baxter wire, VELOCITY + gap**: the same, the driver streaming VELOCITY commands at 500 Hz
  (`deploy/baxter.json`'s other mode) instead of POSITION at 100 Hz.

Per column: the landing RMSE per target over its throws (medians over targets), the share of
throws within τ = 0.1 m, what did not land, and per throw the landing's distance from the same
throw's in the first column, which separates what the wire adds from what the gap adds.
Writes `OUT/fig2_real_baxter.json` and `.png`.

    python benchmarks/fig2_real_baxter.py [--out out/fig2_real_baxter] [--throws 3]
        [--gap-seed 0] [--columns emulator emulator+gap baxter baxter+gap baxter-velocity+gap]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gpn_hil import shipped
from gpn_hil.experiments.context import target_grid
from gpn_hil.files import write_json
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import local_stack
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.requests import AttemptOutcome

TAU = 0.1
# label: (backend, with the reality gap, fast, driver config)
COLUMNS: dict[str, tuple[str, bool, bool, dict | None]] = {
    "emulator": ("emulator", False, True, None),
    "emulator+gap": ("emulator", True, True, None),
    "baxter": ("baxter", False, False, None),
    "baxter+gap": ("baxter", True, False, None),
    "baxter-velocity+gap": ("baxter", True, False, {"mode": "VELOCITY", "rate_hz": 500}),
}


def run_column(
    label: str, targets: np.ndarray, throws: int, gap_seed: int, progress: bool
) -> list[dict]:
    """One column's throws: per throw its target index, seed, outcome, landing and policy."""
    backend, with_gap, fast, driver_config = COLUMNS[label]
    gap = {"seed": gap_seed} if with_gap else None
    records = []
    with (
        local_stack(
            backend=backend, fast=fast, reality_gap=gap, driver_config=driver_config
        ) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        operator = Operator(session)
        try:
            jobs = [(i, k) for i in range(len(targets)) for k in range(throws)]
            for index, seed in tqdm(jobs, desc=label, disable=not progress, unit="throw"):
                result, attempts = operator.throw(
                    targets[index], TAU, 1, adapt=False, seed=seed, timeout_s=120
                )
                attempt = attempts[0] if attempts else None
                records.append(
                    {
                        "target": index,
                        "seed": seed,
                        "status": str(result.status),
                        "outcome": None if attempt is None else str(attempt.outcome),
                        "reason": None if attempt is None else attempt.reason,
                        "landed": attempt is not None
                        and attempt.outcome in (AttemptOutcome.HIT, AttemptOutcome.MISS),
                        "observed": None if attempt is None else attempt.observed,
                        "error_m": None if attempt is None else attempt.error_m,
                        "policy": None if attempt is None else attempt.policy,
                    }
                )
        finally:
            operator.close()
    return records


def summarise(records: list[dict], targets: np.ndarray, reference: list[dict] | None) -> dict:
    """A column's figures; `reference`: the first column's records, throw for throw."""
    landed = [r for r in records if r["landed"]]
    rmse = []
    for index in range(len(targets)):
        errors = [r["error_m"] for r in landed if r["target"] == index]
        rmse.append(float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan"))
    summary: dict = {
        "throws": len(records),
        "landed": len(landed),
        "within_tau": sum(r["error_m"] is not None and r["error_m"] <= TAU for r in landed),
        "rmse_m_per_target": rmse,
        # NaN where no throw at any target landed.
        "rmse_m_median": float(np.nanmedian(rmse)) if np.isfinite(rmse).any() else float("nan"),
        "error_m_median": float(np.median([r["error_m"] for r in landed])) if landed else None,
        "not_landed": sorted(
            {f"{r['outcome']}: {r['reason']}" for r in records if not r["landed"]}
        ),
    }
    if reference is not None:
        moved = [
            float(np.linalg.norm(np.subtract(mine["observed"], theirs["observed"])))
            for mine, theirs in zip(records, reference, strict=True)
            if mine["landed"] and theirs["landed"] and mine["policy"] == theirs["policy"]
        ]
        summary["same_throw_pairs"] = len(moved)
        summary["moved_from_first_column_m"] = (
            {"median": float(np.median(moved)), "p90": float(np.percentile(moved, 90))}
            if moved
            else None
        )
    return summary


def plot(path: Path, targets: np.ndarray, throws: int, summaries: dict[str, dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(9, 4.5))
    width = 0.8 / len(summaries)
    for k, (label, summary) in enumerate(summaries.items()):
        axis.bar(
            np.arange(len(targets)) + k * width,
            np.nan_to_num(summary["rmse_m_per_target"], nan=0.0),
            width,
            label=f"{label}: median {summary['rmse_m_median'] * 100:.1f} cm",
        )
    axis.axhline(TAU, color="grey", lw=0.8, ls="--")
    axis.set_xticks(np.arange(len(targets)) + 0.4 - width / 2)
    axis.set_xticklabels([f"({x:.1f},{y:.1f})" for x, y in targets], rotation=90, fontsize=7)
    axis.set_ylabel("landing RMSE per target, m")
    axis.set_title(
        f"Fig. 2, third column: the live planner through the stack, {throws} throws per target"
    )
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/fig2_real_baxter"))
    parser.add_argument("--grid", type=int, default=5)
    parser.add_argument("--throws", type=int, default=3, help="per target (the paper: 3)")
    parser.add_argument("--gap-seed", type=int, default=0)
    parser.add_argument("--columns", nargs="+", choices=COLUMNS, default=list(COLUMNS))
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args()
    with np.load(shipped.REPERTOIRE) as data:
        targets = target_grid(data["landing"], args.grid)
    started = time.monotonic()
    records: dict[str, list[dict]] = {}
    summaries: dict[str, dict] = {}
    for label in args.columns:
        records[label] = run_column(
            label, targets, args.throws, args.gap_seed, not args.no_progress
        )
        first = records[args.columns[0]] if label != args.columns[0] else None
        summaries[label] = summarise(records[label], targets, first)
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/fig2_real_baxter.py " + " ".join(
        f"--{k.replace('_', '-')} {' '.join(v) if isinstance(v, list) else v}"
        for k, v in vars(args).items()
        if k not in ("no_progress",)
    )
    document = {
        "command": command,
        "targets": targets.tolist(),
        "tau_m": TAU,
        "seconds": round(time.monotonic() - started, 1),
        "summaries": summaries,
        "records": records,
    }
    write_json(args.out / "fig2_real_baxter.json", document)
    plot(args.out / "fig2_real_baxter.png", targets, args.throws, summaries)
    print(f"{len(targets)} targets × {args.throws} throws, {document['seconds']:.0f} s")
    for label, summary in summaries.items():
        moved = summary.get("moved_from_first_column_m")
        print(
            f"  {label:>19}: RMSE per target median {summary['rmse_m_median'] * 100:.1f} cm; "
            f"within {TAU} m {summary['within_tau']}/{summary['throws']}; landed "
            f"{summary['landed']}; "
            + (
                f"same throw moved {moved['median'] * 100:.1f} cm median, "
                f"{moved['p90'] * 100:.1f} cm p90 from {args.columns[0]} "
                f"({summary['same_throw_pairs']} pairs)"
                if moved
                else ""
            )
        )
        for reason in summary["not_landed"]:
            print(f"      not landed: {reason}")
    print(f"wrote {args.out / 'fig2_real_baxter.json'} and .png")


if __name__ == "__main__":
    main()
