"""The running stack, measured: request → first trajectory, joint-state stream, release → landing.

Real daemons on loopback zenoh (`gpn_hil.hil.stack.local_stack`):

1. request → first trajectory published, with 64 candidates (target p99 ≤ 50 ms): the time
   from putting a throw request to receiving the planner's ThrowCommand, over `--requests`
   random targets inside the repertoire's landing area (one attempt each, emulator in fast mode);
2. joint states: rate and inter-arrival jitter over a real-time session with throws;
3. release → landing event: from the ball leaving the gripper (emulator clock = wall clock in
   real time) to the tracker's final event arriving, over `--throws` real-time throws.

    python benchmarks/hil_latency.py [--requests 40] [--throws 8]
"""

from __future__ import annotations

import argparse
import json
import time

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


def request_latency(count: int) -> np.ndarray:
    with local_stack(fast=True) as endpoint:
        return request_latencies(endpoint, targets(count, 1))


def request_latencies(endpoint: str, picks: np.ndarray) -> np.ndarray:
    """s from putting a one-attempt request for each target of `picks` (N, 2) to receiving the
    planner's ThrowCommand, on the stack at `endpoint` (also used by console_speed.py)."""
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
    return np.array(latencies)


def realtime_session(count: int) -> tuple[np.ndarray, np.ndarray]:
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

    with local_stack(fast=False) as endpoint, open_session(connect=[endpoint]) as session:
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=40)
    parser.add_argument("--throws", type=int, default=8)
    args = parser.parse_args()
    latency = request_latency(args.requests) * 1e3
    print(
        f"request → first trajectory ({len(latency)} requests, 64 candidates): p50 "
        f"{np.percentile(latency, 50):.1f} ms, p99 {np.percentile(latency, 99):.1f} ms, max "
        f"{latency.max():.1f} ms; target p99 ≤ 50 ms"
    )
    gaps, delays = realtime_session(args.throws)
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
