"""The arm-driver daemon, `gpn-hil-driver`: an `ArmDriver` backend served on the contract.

    gpn-hil-driver                                     # the pybullet emulator, in real time
    gpn-hil-driver --fast                              # ... as fast as it simulates
    gpn-hil-driver --backend baxter --config deploy/baxter.json --connect tcp/bridge:7447
    gpn-hil-driver --backend ros2_control --config deploy/ros2_control.json

The backend is configuration, not code: the planner, tracker and operator run unchanged. See
`gpn_hil.drivers.server` for what it serves and the safety it enforces (the same for
every backend), and docs/real_arms.md for bringing up a real robot. It exits 1 with the reason
when the robot cannot be reached or disagrees with the config. SIGINT and SIGTERM stop the arm,
close the zenoh session and exit 0.
"""

from __future__ import annotations

import argparse
import sys

from gpn_hil.drivers import BACKENDS, create_driver
from gpn_hil.interface.arm import SafetySettings
from gpn_hil.interface.bus import DAEMON_LEASE_S, add_endpoint_arguments, open_session
from gpn_hil.interface.lifecycle import configure_logging, freeze_startup_heap, stop_on_signals


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpn-hil-driver",
        description=(
            "Serve a robot arm on the gpn-hil contract: execute throw trajectories, open the "
            "gripper at the release instant, stream joint states and status, enforce limits, "
            "watchdog and e-stop. Backends: the pybullet Baxter emulator; a Baxter through "
            "zenoh-bridge-ros1; a ros2_control arm through zenoh-bridge-ros2dds."
        ),
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="emulator",
        help="; ".join(f"{name}: {backend.summary}" for name, backend in BACKENDS.items()),
    )
    parser.add_argument(
        "--config", help="JSON file of the backend's settings (see deploy/*.json; defaults if none)"
    )
    parser.add_argument(
        "--fast", action="store_true", help="emulator: simulate faster than real time"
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
    from gpn_hil.drivers.configs import ConfigError
    from gpn_hil.drivers.server import DriverServer
    from gpn_hil.robot.baxter import BaxterModel

    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    stop = stop_on_signals()
    settings = SafetySettings(max_start_jump=args.max_start_jump, watchdog_s=args.watchdog)
    with open_session(args.connect, args.listen, lease_s=DAEMON_LEASE_S) as session:
        overrides = {"realtime": False} if args.fast else {}
        try:
            driver = create_driver(args.backend, BaxterModel(), session, args.config, **overrides)
        except ConfigError as exc:
            print(f"error: bad driver config: {exc}", file=sys.stderr)
            return 1
        try:
            driver.connect()
        except (ConnectionError, OSError) as exc:
            print(f"error: cannot start the {args.backend} driver: {exc}", file=sys.stderr)
            driver.close()
            return 1
        server = DriverServer(driver, session, settings)
        freeze_startup_heap()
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
