"""The operator console, measured in Debian's headless Chromium (software WebGL, no GPU):

1. page load → first robot frame: from asking the browser for the page to the first screenshot
   of the 3-D view with Baxter's arms on it (screenshots are taken back to back, so the figure
   includes up to one screenshot's time);
2. how closely the view follows joint states (100 Hz from the driver) during real-time throws:
   arm poses per second the console sent to the page (a browser watching it);
3. request → first trajectory (the planner's latency, as in hil_latency.py), fast emulator,
   with no console, with the console and no browser on its page, and with the console serving
   a headless browser on this same machine (whose software WebGL takes CPU from the stack, as a
   real operator's GPU-drawn browser on another machine does not); the three alternate in
   blocks so each sees the same machine.

    python benchmarks/console_speed.py [--requests 30] [--blocks 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from hil_latency import request_latencies, targets  # this folder's: the same measurement

from gpn_hil.console import headless
from gpn_hil.console.app import Console
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import free_port, local_stack, wait_for
from gpn_hil.interface.bus import open_session


def first_robot_frame(url: str) -> float:
    driver = headless.open_browser()
    try:
        start = time.monotonic()
        driver.get(url)
        while headless.colour_mask(headless.view_image(driver), headless.BAXTER_RED).sum() < 1500:
            if time.monotonic() - start > 120:
                raise TimeoutError("the robot never appeared")
        return time.monotonic() - start
    finally:
        driver.quit()


def follow_rate(endpoint: str, throws: int) -> dict[str, float]:
    with open_session(connect=[endpoint]) as session, Console(session, port=free_port()) as console:
        driver = headless.open_browser()
        try:
            driver.get(console.url)
            wait_for(lambda: console.counters.arm_poses > 0, 60)
            operator = Operator(session)
            drawn = console.counters.arm_poses
            start = time.monotonic()
            for k in range(throws):
                operator.throw((1.0, -0.8), max_attempts=1, seed=k)
            elapsed = time.monotonic() - start
            drawn = console.counters.arm_poses - drawn
            operator.close()
        finally:
            driver.quit()
    return {"seconds": elapsed, "poses_drawn_hz": drawn / elapsed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=30, help="requests per block (30)")
    parser.add_argument("--blocks", type=int, default=2, help="blocks of each kind (2)")
    parser.add_argument("--throws", type=int, default=4, help="real-time throws watched (4)")
    args = parser.parse_args()

    port = free_port()
    with local_stack(console_port=port):
        load = [first_robot_frame(f"http://127.0.0.1:{port}") for _ in range(3)]
    print(f"page load → first robot frame: {', '.join(f'{s:.1f}' for s in load)} s (3 loads)")
    with local_stack() as endpoint:
        rate = follow_rate(endpoint, args.throws)
    print(
        f"during {args.throws} real-time throws ({rate['seconds']:.1f} s): the console drew "
        f"{rate['poses_drawn_hz']:.1f} arm poses/s for the browser (joint states arrive at 100/s)"
    )

    kinds = ("no console", "console, no browser", "console + browser")
    latencies: dict[str, list[float]] = {kind: [] for kind in kinds}
    for block in range(args.blocks):
        for kind in kinds:
            console_port = free_port() if kind != "no console" else None
            with local_stack(fast=True, console_port=console_port) as endpoint:
                driver = headless.open_browser() if kind == "console + browser" else None
                try:
                    if driver is not None:
                        driver.get(f"http://127.0.0.1:{console_port}")
                    picks = targets(args.requests, 10 * block)
                    latencies[kind] += list(request_latencies(endpoint, picks))
                finally:
                    if driver is not None:
                        driver.quit()
    for kind, values in latencies.items():
        ms = 1e3 * np.asarray(values)
        print(
            f"request → first trajectory, {kind}: p50 {np.percentile(ms, 50):.0f} ms, "
            f"p99 {np.percentile(ms, 99):.0f} ms ({len(ms)} requests)"
        )
    base = np.percentile(latencies["no console"], 99)
    for kind in kinds[1:]:
        print(f"p99 ratio, {kind} / no console: {np.percentile(latencies[kind], 99) / base:.2f}")


if __name__ == "__main__":
    main()
