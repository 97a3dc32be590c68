"""The running stack, measured: request → first trajectory, joint-state stream, release → landing.

Real daemons on loopback zenoh (`gpn_hil.hil.stack.local_stack`):

1. request → first trajectory published, with 64 candidates (target p99 ≤ 50 ms): the time
   from putting a throw request to receiving the planner's ThrowCommand, over `--requests`
   random targets inside the repertoire's landing area (one attempt each, emulator in fast mode);
2. joint states: rate and inter-arrival jitter over a real-time session with throws;
3. release → landing event: from the ball leaving the gripper (emulator clock = wall clock in
   real time) to the tracker's final event arriving, over `--throws` real-time throws.

Then the planner's share of (1), in this process with the daemon's own planner and sampler
on the same targets: sampling, refining (target: both ≤ 10 ms median) and checking (ruckig +
fcl, and the body proxy's order once a best candidate failed).

With `--planning-only --against TREE`, only that share, in alternating rounds on both trees, and
the ratio of their sampling + refining medians.

With `--against TREE` (another checkout, e.g. `git worktree add /tmp/landed c181a2d`, the code
before issue #15), (1) runs in alternating rounds on this tree's stack and on TREE's (this
script run with TREE first on the path), so both see the same machine load, and the ratio of
their p50 and p99 is printed (issue #15's target: p99 ≤ 0.5× the landed code's).

    python benchmarks/hil_latency.py [--requests 40] [--throws 8] [--against TREE --rounds 2]
        [--model CHECKPOINT] [--planning-only]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from gpn_hil import shipped
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import local_stack, wait_for
from gpn_hil.interface import messages
from gpn_hil.interface.bus import open_session


def targets(count: int, seed: int) -> np.ndarray:
    with np.load(shipped.REPERTOIRE) as data:
        landing = data["landing"]
    landing = landing[np.isfinite(landing).all(axis=1)]
    return landing[np.random.default_rng(seed).choice(len(landing), count, replace=False)]


def request_latency(count: int, model: str | None = None) -> np.ndarray:
    with local_stack(fast=True, model=model) as endpoint:
        return request_latencies(endpoint, targets(count, 1))


def request_latencies(endpoint: str, picks: np.ndarray, pause_s: float = 0.0) -> np.ndarray:
    """s from putting a one-attempt request for each target of `picks` (N, 2) to receiving the
    planner's ThrowCommand, on the stack at `endpoint` (also used by console_speed.py). Each
    request is put once the last one's result came, and `pause_s` later."""
    received: list[float] = []
    latencies = []
    with open_session(connect=[endpoint]) as session:
        session.declare_subscriber(messages.THROW_KEY, lambda s: received.append(time.monotonic()))
        results = []
        session.declare_subscriber(messages.RESULTS_KEY, lambda s: results.append(1))
        time.sleep(1.0)
        for k, target in enumerate(picks):
            received.clear()
            results.clear()
            request = {
                "version": 1,
                "request_id": f"bench{k}",
                "target": target.tolist(),
                "tolerance": 0.1,
                "max_attempts": 1,
                "seed": k,
            }
            sent = time.monotonic()
            session.put(messages.REQUESTS_KEY, json.dumps(request).encode())
            wait_for(lambda: results, 30)
            if received:
                latencies.append(received[0] - sent)
            time.sleep(pause_s)
    return np.array(latencies)


def realtime_session(count: int, model: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    states: list[float] = []
    first_sample: dict[int, float] = {}
    releases: dict[int, float] = {}
    landed: dict[int, float] = {}

    def on_truth(sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/BallGroundTruth")
        first_sample.setdefault(msg.throw_id, float(msg.times[0]))

    def on_execution(sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/ExecutionResult")
        releases[msg.throw_id] = msg.release_time

    def on_landing(sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/LandingEvent")
        if msg.final:
            landed.setdefault(msg.throw_id, time.time())

    with (
        local_stack(fast=False, model=model) as endpoint,
        open_session(connect=[endpoint]) as session,
    ):
        for key, callback in (
            (messages.JOINT_STATES_KEY, lambda s: states.append(time.monotonic())),
            (messages.GROUND_TRUTH_KEY, on_truth),
            (messages.EXECUTION_KEY, on_execution),
            (messages.LANDING_KEY, on_landing),
        ):
            session.declare_subscriber(key, callback)
        operator = Operator(session)
        time.sleep(1.0)
        for k, target in enumerate(targets(count, 2)):
            operator.throw(target, 0.1, 1, seed=k, timeout_s=30)
        operator.close()
    delays = []
    for throw_id, arrival in landed.items():
        if throw_id in first_sample and np.isfinite(releases.get(throw_id, np.nan)):
            start = first_sample[throw_id] - 1e-3  # the first sample is one physics step in
            delays.append(arrival - (start + releases[throw_id]))
    return np.diff(np.array(states)), np.array(delays)


def latency_on(tree: Path, count: int, model: str | None = None) -> np.ndarray:
    """s, (1) measured on the stack of the checkout at `tree` (this script, its code first),
    with the planner's `model` (None: that checkout's default)."""
    environment = {**os.environ, "PYTHONPATH": str(tree)}
    command = [sys.executable, str(Path(__file__).resolve()), "--requests", str(count)]
    if model is not None:
        command += ["--model", model]
    result = subprocess.run(
        [*command, "--latencies-only"], cwd=tree, env=environment, capture_output=True, text=True
    )
    if result.returncode != 0:
        raise SystemExit(f"the stack at {tree} failed:\n{result.stderr[-2000:]}")
    return np.array(json.loads(result.stdout.splitlines()[-1]))


def planning_times(picks: np.ndarray, model: str) -> dict[str, list[float]]:
    """ms the daemon's planner spends sampling, refining and checking (`PlanTimes`) on a first
    attempt at each of (N, 2) `picks`, in this process."""
    import torch

    from gpn_hil.hil.planner_daemon import load_live_sampler
    from gpn_hil.interface.requests import AttemptOutcome
    from gpn_hil.planning.planner import CandidatePlanner, Plan, RetryLoop
    from gpn_hil.robot.baxter import BaxterModel

    torch.set_num_threads(1)  # as the daemon
    planner = CandidatePlanner(load_live_sampler(model), BaxterModel())
    plans: list[Plan] = []

    def execute(number: int, plan: Plan):
        plans.append(plan)
        return 0, AttemptOutcome.MISS, plan.predicted, ""

    RetryLoop(planner, execute, picks[0], 0.1, 1, seed=0).run()  # warm, as the daemon is
    plans.clear()
    for k, target in enumerate(picks):  # seeded as the requests were
        RetryLoop(planner, execute, target, 0.1, 1, seed=k).run()
    return {
        part: [1e3 * getattr(plan.times, part) for plan in plans]
        for part in ("sampling", "refining", "checking")
    }


def planning_on(tree: Path, count: int, model: str) -> dict[str, list[float]]:
    """`planning_times` in the checkout at `tree` (this script, its code first)."""
    environment = {**os.environ, "PYTHONPATH": str(tree)}
    command = [sys.executable, str(Path(__file__).resolve()), "--requests", str(count)]
    result = subprocess.run(
        [*command, "--model", model, "--planning-only"],
        cwd=tree,
        env=environment,
        capture_output=True,
        text=True,
    )
    if result.returncode != 0:
        raise SystemExit(f"the planner at {tree} failed:\n{result.stderr[-2000:]}")
    return json.loads(result.stdout.splitlines()[-1])


def compare_planning(against: Path, rounds: int, count: int, model: str) -> None:
    """Print the planner's share on this tree and on `against`, in alternating rounds, and the
    ratio of their sampling + refining medians."""
    here = Path(__file__).resolve().parents[1]
    runs: dict[Path, dict[str, list[float]]] = {here: {}, against: {}}
    for _ in range(rounds):
        for tree, joined in runs.items():
            for part, values in planning_on(tree, count, model).items():
                joined.setdefault(part, []).extend(values)
    first = {}
    for tree, joined in runs.items():
        first[tree] = np.median(np.add(joined["sampling"], joined["refining"]))
        print(f"{tree} ({len(joined['sampling'])} first attempts): {describe_planning(joined)}")
    print(f"sampling + refining, ratio of the medians: {first[here] / first[against]:.2f}")


def describe_planning(ms: dict[str, list[float]]) -> str:
    first = np.add(ms["sampling"], ms["refining"])
    return (
        f"sampling {np.median(ms['sampling']):.1f} ms, refining {np.median(ms['refining']):.1f} "
        f"ms, checking {np.median(ms['checking']):.1f} ms (medians); sampling + refining "
        f"{np.median(first):.1f} ms median (target ≤ 10 ms), p99 {np.percentile(first, 99):.1f} ms"
    )


def describe(latency_ms: np.ndarray) -> str:
    return (
        f"p50 {np.percentile(latency_ms, 50):.1f} ms, p99 {np.percentile(latency_ms, 99):.1f} ms, "
        f"max {latency_ms.max():.1f} ms"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=40, help="requests per tree and round")
    parser.add_argument("--throws", type=int, default=8)
    parser.add_argument(
        "--against", type=Path, help="another checkout to measure (1) on, side by side"
    )
    parser.add_argument("--rounds", type=int, default=2, help="alternations with --against")
    parser.add_argument(
        "--model",
        help="this tree's planner checkpoint (default: the planner's own default); --against's "
        "tree runs its default",
    )
    parser.add_argument(
        "--latencies-only", action="store_true", help="print (1)'s latencies as JSON and stop"
    )
    parser.add_argument(
        "--planning-only",
        action="store_true",
        help="print the planner's share (sampling, refining, checking; ms) as JSON and stop; with "
        "--against, measure only that, in alternating rounds on both trees",
    )
    args = parser.parse_args()
    if args.latencies_only:  # this process times the requests: it loads no planner
        print(json.dumps(request_latency(args.requests, args.model).tolist()))
        return
    from gpn_hil.hil.planner_daemon import build_parser as planner_parser

    model = args.model or planner_parser().get_default("model")
    picks = targets(args.requests, 1)
    if args.planning_only and not args.against:
        print(json.dumps(planning_times(picks, model)))
        return
    if args.planning_only:
        compare_planning(args.against.resolve(), args.rounds, args.requests, model)
        return
    here = Path(__file__).resolve().parents[1]
    mine: list[np.ndarray] = []
    theirs: list[np.ndarray] = []
    for _ in range(args.rounds if args.against else 1):
        mine.append(
            latency_on(here, args.requests, args.model)
            if args.against
            else request_latency(args.requests, args.model)
        )
        if args.against:
            theirs.append(latency_on(args.against.resolve(), args.requests))
    latency = np.concatenate(mine) * 1e3
    print(
        f"request → first trajectory ({len(latency)} requests, 64 candidates): "
        f"{describe(latency)}; target p99 ≤ 50 ms"
    )
    if args.against:
        other = np.concatenate(theirs) * 1e3
        ratio = [np.percentile(latency, q) / np.percentile(other, q) for q in (50, 99)]
        print(
            f"  {args.against} ({len(other)} requests, alternating rounds): {describe(other)}; "
            f"ratio p50 {ratio[0]:.2f}, p99 {ratio[1]:.2f} (target p99 ≤ 0.5)"
        )
    print(f"this tree's planner model: {model}")
    ms = planning_times(picks, model)
    share = np.median(np.add(ms["sampling"], ms["refining"])) / np.percentile(latency, 50)
    print(
        f"planning ({len(ms['sampling'])} first attempts, this process, the daemon's planner): "
        f"{describe_planning(ms)}, {100 * share:.0f} % of request → first trajectory p50"
    )
    gaps, delays = realtime_session(args.throws, args.model)
    gaps_ms = gaps * 1e3
    print(
        f"joint states: {1e3 / np.mean(gaps_ms):.1f} Hz over {gaps.sum():.0f} s; inter-arrival "
        f"p50 {np.percentile(gaps_ms, 50):.2f} ms, p99 {np.percentile(gaps_ms, 99):.2f} ms, max "
        f"{gaps_ms.max():.2f} ms (target ≥ 100 Hz)"
    )
    print(
        f"release → landing event ({len(delays)} real-time throws): median "
        f"{np.median(delays):.3f} s, max {delays.max():.3f} s (flight time included)"
    )


if __name__ == "__main__":
    main()
