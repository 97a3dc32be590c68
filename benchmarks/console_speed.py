"""The operator console, measured in Debian's headless Chromium (software WebGL, no GPU):

0. one arm pose drawn: the console's `ArmView` (the 7 throwing joints' quaternions) against
   viser's `ViserUrdf.update_cfg` (every joint frame of the arm's URDF), side by side;
1. page load → first robot frame: from asking a fresh browser for the page to the first frame
   the page draws with Baxter's arms on it, timed in the page (`headless.watch_for_robot`: the
   3-D view's pixels read back after each frame), so no screenshot slows or blurs it; and the
   robot's pixels in a screenshot once the page has settled, of which the check's threshold is
   a share;
2. how closely the view follows joint states (100 Hz from the driver) during real-time throws:
   joint states the console kept up with per second (drawn, or skipped as the arm had not
   moved), and of those the poses drawn;
3. request → first trajectory (the planner's latency, as in hil_latency.py), fast emulator,
   with no console; with the console and no page open; with a page open on another machine,
   as the console sees one (`remote_page`: a websocket that takes every message and draws
   nothing here); each of those two with the console at its default nice 10 and at nice 0;
   with the console serving a headless browser on this same machine (whose software WebGL
   takes CPU from the stack, as a real operator's GPU-drawn browser on another machine does
   not), and with that browser at the lowest CPU priority (nice 19); the kinds alternate in
   blocks (each block starting at the next kind) so each sees the same machine, and each ratio
   comes with a bootstrap interval over the run's requests (which leaves out how runs differ,
   and at p99 rests on the few slowest requests). Each block is one stack that every kind's
   requests go to, after 5 untimed ones (a fresh stack's first requests are its slowest), so
   that what differs between kinds is the console, not the stack (`--stack-per-kind`: a fresh
   stack per kind, as stops 33-34 measured); and the CPU time each process used per request,
   the console's and the browser's included, is printed per kind (read from /proc: where the
   milliseconds go).

    python benchmarks/console_speed.py [--requests 30] [--blocks 2] [--loads 5] [--pause 0]
    python benchmarks/console_speed.py --latency-only --kinds none console   # two kinds only

The latencies are measured first, in a process that has not yet hosted a console or a browser.
"""

from __future__ import annotations

import argparse
import contextlib
import threading
import time

import msgspec
import numpy as np
import viser
import websockets.sync.client
from hil_latency import request_latencies, targets  # this folder's: the same measurement
from process_cpu import OWN, CpuMeter, renice  # this folder's
from viser.extras import ViserUrdf
from websockets.typing import Subprotocol

from gpn_hil.console import headless
from gpn_hil.console.app import PAGE_OPENED, Console
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import Daemon, free_port, local_stack, running, wait_for
from gpn_hil.interface.bus import open_session
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

# Untimed requests a block's stack answers before its kinds are timed.
WARM_UP_REQUESTS = 5
# The CPU table's names for the processes (process_cpu labels: a module, or a program).
SHORT_LABELS = {
    "gpn_hil.interface.router": "router",
    "gpn_hil.drivers.daemon": "driver",
    "tracking.daemon": "tracker",
    "gpn_hil.hil.planner_daemon": "planner",
    "gpn_hil.console": "console",
    "chromedriver": "browser",
    OWN: "timing client",
}
# --kinds names: the kinds whose request latencies are compared, and the console's arguments
# (None: no console). Each console runs at its default nice (10) but the "-nice0" kinds.
KINDS = {
    "none": ("no console", None),
    "console": ("console, no page open", ()),
    "console-nice0": ("console, no page open, at nice 0", ("--nice", "0")),
    "remote-page": ("console + a remote page (its socket only)", ()),
    "remote-page-nice0": ("the same, console at nice 0", ("--nice", "0")),
    "browser": ("console + browser", ()),
    "nice-browser": ("console + nice browser", ()),
}


def ratio_interval(
    values: list[float], baseline: list[float], q: float, resamples: int = 2000
) -> tuple[float, float]:
    """The 5th and 95th percentiles of the q-th percentile ratio of `values` to `baseline` over
    bootstrap resamples of each (seeded): how far the noise of these requests alone moves the
    ratio. An interval that holds 1 is "unchanged within noise"."""
    rng = np.random.default_rng(0)
    ours, theirs = np.asarray(values), np.asarray(baseline)
    drawn = np.percentile(rng.choice(ours, (resamples, len(ours))), q, axis=1)
    base = np.percentile(rng.choice(theirs, (resamples, len(theirs))), q, axis=1)
    low, high = np.percentile(drawn / base, [5, 95])
    return float(low), float(high)


def first_robot_frame(url: str) -> tuple[float, int]:
    """Seconds to the first frame with the robot on it, and the robot's pixels (Baxter's red)
    in a screenshot once the page has settled: what the in-page check's threshold is a share
    of."""
    driver = headless.open_browser()
    try:
        headless.watch_for_robot(driver)
        driver.get(url)
        seconds = headless.first_robot_frame_s(driver, timeout=120.0)
        time.sleep(3.0)  # the rest of the scene arrives and is drawn
        settled = headless.colour_mask(headless.view_image(driver), headless.BAXTER_RED)
        return seconds, int(settled.sum())
    finally:
        driver.quit()


def pose_cost(poses: int = 200) -> tuple[float, float]:
    """ms per arm pose drawn, the console's `ArmView` against viser's `ViserUrdf.update_cfg` on
    the same arm URDF, side by side in one viser server with no page open."""
    # Imported here, so that --latency-only runs against trees without ArmView.
    from gpn_hil.console.scene import ArmView, split_robot

    server = viser.ViserServer(port=free_port(), verbose=False)
    try:
        _, arm, _ = split_robot()
        view = ArmView(server, arm, "/own", RIGHT_ARM_JOINTS)
        reference = ViserUrdf(server, arm, root_node_name="/viser")
        names = reference.get_actuated_joint_names()
        columns = [names.index(joint) for joint in RIGHT_ARM_JOINTS]
        start_pose = np.asarray(BaxterModel().start_pose, float)
        configuration = np.zeros(len(names))
        poses_drawn = start_pose + 1e-3 * np.arange(1, poses + 1)[:, None]  # each a new one
        began = time.perf_counter()
        for positions in poses_drawn:
            view.pose(positions)
        own = (time.perf_counter() - began) / poses
        began = time.perf_counter()
        for positions in poses_drawn:
            configuration[columns] = positions
            reference.update_cfg(configuration)
        seconds = [own, (time.perf_counter() - began) / poses]
        return 1e3 * seconds[0], 1e3 * seconds[1]
    finally:
        server.stop()


# The one message a browser's page sends first (viser's ViewerCameraMessage, as msgpack): viser
# counts a client as connected, and runs the console's page-open callback, only once it has it.
CAMERA_MESSAGE = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (3.0, 3.0, 3.0),
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 900,
    "image_width": 1400,
    "look_at": (0.0, 0.0, 0.0),
    "up_direction": (0.0, 0.0, 1.0),
}


@contextlib.contextmanager
def remote_page(port: int, console: Daemon):
    """A page open on another machine, as the `console` process sees one: a websocket speaking
    viser's subprotocol that sends the camera message a page sends first, then takes every
    message the console sends (the scene, then each pose and frame) and draws nothing here.
    Yields [bytes received so far]. Its reader thread runs in this process, beside the
    requests it times: if anything, a bias against the console.

    Raises:
        SystemExit: the console did not log the page as open (`app.PAGE_OPENED`) within 60 s.
    """
    page = websockets.sync.client.connect(
        f"ws://127.0.0.1:{port}",
        subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
        max_size=None,
    )
    received = [0]

    def read() -> None:
        with contextlib.suppress(websockets.exceptions.ConnectionClosedOK):
            for message in page:
                received[0] += len(message)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        page.send(msgspec.msgpack.encode(CAMERA_MESSAGE))
        if not wait_for(lambda: any(PAGE_OPENED in line for line in console.log), 60):
            raise SystemExit(f"the console did not take the page as open: {console.log[-5:]}")
        yield received
    finally:
        page.close()
        reader.join(timeout=10)


def follow_rate(endpoint: str, throws: int) -> dict[str, float]:
    with open_session(connect=[endpoint]) as session, Console(session, port=free_port()) as console:
        driver = headless.open_browser()
        try:
            driver.get(console.url)
            wait_for(lambda: console.counters.arm_poses > 0, 60)
            operator = Operator(session)
            counters = console.counters
            followed, drawn = counters.arm_followed, counters.arm_poses
            start = time.monotonic()
            for k in range(throws):
                operator.throw((1.0, -0.8), max_attempts=1, seed=k)
            elapsed = time.monotonic() - start
            followed, drawn = counters.arm_followed - followed, counters.arm_poses - drawn
            operator.close()
        finally:
            driver.quit()
    return {"seconds": elapsed, "followed_hz": followed / elapsed, "drawn_hz": drawn / elapsed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=30, help="requests per block (30)")
    parser.add_argument("--blocks", type=int, default=2, help="blocks of each kind (2)")
    parser.add_argument("--throws", type=int, default=4, help="real-time throws watched (4)")
    parser.add_argument("--loads", type=int, default=5, help="page loads timed (5)")
    parser.add_argument(
        "--kinds",
        nargs="+",
        choices=list(KINDS),
        default=list(KINDS),
        help="the kinds whose latencies alternate (all seven; the first is the baseline)",
    )
    parser.add_argument(
        "--pause",
        type=float,
        default=0.0,
        help="s between a request's result and the next request (0: at once, as the planner's "
        "retries follow each other; an operator's next throw comes seconds later)",
    )
    parser.add_argument(
        "--stack-per-kind",
        action="store_true",
        help="a fresh stack for each kind in each block (stops 33-34's design) instead of one "
        "stack per block that every kind's requests share",
    )
    parser.add_argument(
        "--latency-only",
        action="store_true",
        help="only the latencies (then the benchmark also runs against an older tree, with "
        "PYTHONPATH=TREE)",
    )
    args = parser.parse_args()

    # The latencies first, before this process has hosted a console or a browser of its own.
    kinds = [KINDS[name][0] for name in args.kinds]
    latencies: dict[str, list[float]] = {kind: [] for kind in kinds}
    cpu: dict[str, dict[str, float]] = {kind: {} for kind in kinds}  # label → s, all blocks
    received: dict[str, int] = {}
    for block in range(args.blocks):
        # Each block starts at the next kind, so no kind always runs first in its block.
        shift = block % len(args.kinds)
        with contextlib.ExitStack() as block_stack:
            shared = None
            if not args.stack_per_kind:
                shared = block_stack.enter_context(local_stack(fast=True))
                # A fresh stack's first requests are its slowest (zenoh's first large puts,
                # docs/stack.md): they are nobody's, so they are not timed.
                # Other targets than the block's timed ones (seed 10 * block), so no kind's
                # requests were answered before.
                request_latencies(shared, targets(WARM_UP_REQUESTS, 10 * block + 5))
            for name in args.kinds[shift:] + args.kinds[:shift]:
                kind, console_args = KINDS[name]
                with contextlib.ExitStack() as stack:
                    if shared is None:
                        endpoint = stack.enter_context(local_stack(fast=True))
                    else:
                        endpoint = shared
                    port = free_port()
                    console = None
                    if console_args is not None:
                        arguments = ["--connect", endpoint, "--port", str(port), "-v"]
                        console = stack.enter_context(
                            running("gpn_hil.console", *arguments, *console_args)
                        )
                    page = None
                    if name.startswith("remote-page"):
                        assert console is not None
                        page = stack.enter_context(remote_page(port, console))
                    elif name.endswith("browser"):
                        driver = headless.open_browser()
                        stack.callback(driver.quit)
                        if name == "nice-browser":
                            # The page's renderer, started later, inherits it.
                            renice(driver.service.process.pid, 19)
                        driver.get(f"http://127.0.0.1:{port}")
                    picks = targets(args.requests, 10 * block)
                    meter = CpuMeter()
                    meter.start()
                    latencies[kind] += list(request_latencies(endpoint, picks, args.pause))
                    for label, seconds in meter.used().items():
                        label = SHORT_LABELS.get(label, label)
                        cpu[kind][label] = cpu[kind].get(label, 0.0) + seconds
                    if page is not None:
                        received[kind] = received.get(kind, 0) + page[0]
    for kind, count in received.items():
        print(f"{kind}: the page received {count / 1e6:.1f} MB in all")
    for kind, values in latencies.items():
        ms = 1e3 * np.asarray(values)
        print(
            f"request → first trajectory, {kind}: p50 {np.percentile(ms, 50):.0f} ms, "
            f"p99 {np.percentile(ms, 99):.0f} ms ({len(ms)} requests)"
        )
    for q in (50, 99):
        base = np.percentile(latencies[kinds[0]], q)
        for kind in kinds[1:]:
            ratio = np.percentile(latencies[kind], q) / base
            low, high = ratio_interval(latencies[kind], latencies[kinds[0]], q)
            print(
                f"p{q} ratio, {kind} / {kinds[0]}: {ratio:.2f} (90 % bootstrap interval "
                f"{low:.2f}–{high:.2f})"
            )
    # request_latencies waits 1 s for its subscribers before the first request: that second's
    # idle streams (joint states, statuses) are in the figures, alike for every kind.
    print("CPU time per request, ms, by process:")
    count = args.requests * args.blocks  # sent, answered with a trajectory or not
    for kind, used in cpu.items():
        parts = ", ".join(f"{label} {1e3 * s / count:.1f}" for label, s in sorted(used.items()))
        print(f"  {kind}: {parts}; all {1e3 * sum(used.values()) / count:.1f}")
    if args.latency_only:
        return

    own, reference = pose_cost()
    print(
        f"an arm pose drawn: {own:.2f} ms (the console's ArmView) against {reference:.2f} ms "
        f"(ViserUrdf.update_cfg on the same arm), ratio {own / reference:.2f}"
    )
    port = free_port()
    with local_stack(console_port=port):
        loads = [first_robot_frame(f"http://127.0.0.1:{port}") for _ in range(args.loads)]
    load = [seconds for seconds, _ in loads]
    print(
        f"page load → first robot frame: {', '.join(f'{s:.2f}' for s in load)} s "
        f"(median {np.median(load):.2f}, max {max(load):.2f}; {args.loads} loads); the robot "
        f"drawn once counted at {headless.ROBOT_PIXELS} of its pixels, of "
        f"{int(np.median([pixels for _, pixels in loads]))} once the page settled (median)"
    )
    with local_stack() as endpoint:
        rate = follow_rate(endpoint, args.throws)
    print(
        f"during {args.throws} real-time throws ({rate['seconds']:.1f} s): the console kept up "
        f"with {rate['followed_hz']:.1f} joint states/s (they arrive at 100/s) and drew "
        f"{rate['drawn_hz']:.1f} arm poses/s for the browser"
    )


if __name__ == "__main__":
    main()
