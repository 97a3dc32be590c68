"""The arm-driver daemon, `gpn-hil-driver`: an `ArmDriver` backend served on the contract.

    gpn-hil-driver                       # the pybullet emulator, in real time
    gpn-hil-driver --fast                # ... as fast as it simulates (tests, batch runs)

See `gpn_hil.interface.driver_server` for what it serves and the safety it enforces. SIGINT and
SIGTERM stop the arm, close the zenoh session and exit 0.
"""

from __future__ import annotations

import argparse
import sys

from gpn_hil.interface.arm import SafetySettings
from gpn_hil.interface.bus import add_endpoint_arguments, open_session
from gpn_hil.interface.lifecycle import configure_logging, stop_on_signals


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpn-hil-driver",
        description=(
            "Serve a robot arm on the gpn-hil contract: execute throw trajectories, open the "
            "gripper at the release instant, stream joint states and status, enforce limits, "
            "watchdog and e-stop. Backend: the pybullet Baxter emulator."
        ),
    )
    parser.add_argument("--backend", choices=("emulator",), default="emulator")
    parser.add_argument(
        "--fast", action="store_true", help="simulate faster than real time (emulator)"
    )
    parser.add_argument(
        "--watchdog", type=float, default=0.25, help="s of planner silence before holding (0.25)"
    )
    parser.add_argument(
        "--max-start-jump", type=float, default=0.05, help="rad, first point vs present (0.05)"
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every throw")
    add_endpoint_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `gpn-hil-driver`."""
    from gpn_hil.baxter import BaxterModel
    from gpn_hil.interface import messages
    from gpn_hil.interface.driver_server import DriverServer
    from robot_emulator.driver import EmulatorDriver

    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    stop = stop_on_signals()
    settings = SafetySettings(max_start_jump=args.max_start_jump, watchdog_s=args.watchdog)
    with open_session(args.connect, args.listen) as session:
        ground_truth = session.declare_publisher(messages.GROUND_TRUTH_KEY)
        driver = EmulatorDriver(BaxterModel(), not args.fast, ground_truth.put)
        try:
            driver.connect()
        except (ConnectionError, OSError) as exc:
            print(f"error: cannot connect to the arm: {exc}", file=sys.stderr)
            return 1
        server = DriverServer(driver, session, settings)
        print(f"gpn-hil-driver ({driver.backend}): ready", flush=True)
        try:
            server.serve(stop)
        finally:
            driver.stop()
            server.close()
            driver.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
