"""A zenoh session's first large puts, bare: why a fresh stack's first two requests are slower.

Two sessions on loopback (one listening, one connected and subscribed), the project's session
config (`gpn_hil.interface.bus.session_config`); one publisher puts `--size` bytes (a
ThrowCommand is about 65 kB) every `--gap` s. Printed per put: how long `put` blocked, and when
the subscriber's callback had it. Here (zenoh 1.10) the first put of 8 kB or more arrived 2–18
ms after it was put, the second blocked 8–12 ms, and every later one took 0.1–0.4 ms; puts of
100 bytes never did. The stack's sessions are clients of a router rather than two peers; its
planner's second request spent 7–10 ms in the put too (docs/stack.md), and a fresh stack's
first two requests took 31–42 ms against 15–27 ms for the rest (`benchmarks/hil_latency.py
--latencies-only`).

    python benchmarks/zenoh_large_puts.py [--size 65000] [--puts 6] [--gap 0.4]
"""

from __future__ import annotations

import argparse
import os
import threading
import time

import zenoh

from gpn_hil.hil.stack import free_port
from gpn_hil.interface.bus import open_session


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=65_000, help="bytes per put")
    parser.add_argument("--puts", type=int, default=6)
    parser.add_argument("--gap", type=float, default=0.4, help="s between puts")
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    arrived: list[float] = []
    got = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        arrived.append(time.perf_counter())
        got.set()

    with open_session(listen=[endpoint]) as sender, open_session(connect=[endpoint]) as receiver:
        receiver.declare_subscriber("bench/large", on_sample)
        publisher = sender.declare_publisher(
            "bench/large", congestion_control=zenoh.CongestionControl.BLOCK
        )
        time.sleep(1.0)  # the subscriber's declaration reaches the sender
        payload = os.urandom(args.size)
        for number in range(1, args.puts + 1):
            got.clear()
            start = time.perf_counter()
            publisher.put(payload)
            blocked = time.perf_counter() - start
            got.wait(5.0)
            # The k-th sample to arrive is the k-th put (one publisher, in order).
            received = len(arrived) >= number
            delivered = f"{1e3 * (arrived[number - 1] - start):.2f} ms" if received else "not yet"
            print(f"put {number}: blocked {1e3 * blocked:.2f} ms, delivered after {delivered}")
            time.sleep(args.gap)


if __name__ == "__main__":
    main()
