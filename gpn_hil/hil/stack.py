"""Bringing the three daemons (and a router) up as local processes: `gpn-hil up`, the demo and
the end-to-end tests all start the stack this way.

Every daemon is `python -m <module>` connected to one zenoh router on a loopback endpoint; each
prints a line containing "ready" when it serves. Leaving the `running` block (or Ctrl-C) sends
SIGINT, which every daemon handles by closing its zenoh session and exiting 0.

Nothing here waits a fixed time for something to happen elsewhere: "ready" only says a daemon has
declared its subscribers, not that the router has heard of them, so `local_stack` (and anyone
about to put a message that must arrive) waits for the evidence instead: a message the daemon
published after declaring them (`local_stack`), or a publisher that matches
(`wait_until_matched`). `wait_for` polls a condition with a timeout meant as a hang guard only.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from gpn_hil.drivers import BACKENDS
from gpn_hil.interface import messages
from gpn_hil.interface.bus import endpoint_in_use, open_session
from gpn_hil.orphans import supervised_environment


def free_port() -> int:
    """A TCP port free on loopback now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class DaemonError(RuntimeError):
    """A daemon that did not come up, or did not exit cleanly; the message has its output."""


@dataclass
class Daemon:
    """A daemon started by `running`.

    Attributes:
        process: its process (stdout and stderr together on one text pipe).
        log: its output lines so far, newline stripped.
    """

    process: subprocess.Popen[str]
    log: list[str] = field(default_factory=list)

    @property
    def returncode(self) -> int | None:
        """The process's exit status; None while it runs."""
        return self.process.returncode

    def kill(self) -> None:
        """SIGKILL the process."""
        self.process.kill()


@contextlib.contextmanager
def running(
    module: str,
    *args: str,
    ready: str = "ready",
    timeout: float = 60.0,
    echo: bool = False,
    log_file: Path | None = None,
) -> Iterator[Daemon]:
    """`python -m module args…` for the duration of the block.

    Yields the `Daemon`; its output lines so far are in `.log`, and in `log_file` when one is
    given (written as they come). Raises `DaemonError` if it exits or does not print `ready`
    within `timeout`, or does not exit 0 on SIGINT at the end.
    """
    # The log is opened before the process starts: one that cannot be written is an error
    # here, not a reader thread that dies and leaves the process blocked on a full pipe.
    log = open(log_file, "a", buffering=1) if log_file is not None else contextlib.nullcontext()  # noqa: SIM115
    with log as sink:
        # Supervised: it stops if this process dies without the SIGINT below (gpn_hil.orphans).
        env = supervised_environment(dict(os.environ, PYTHONUNBUFFERED="1"))
        process = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        daemon = Daemon(process)
        seen = threading.Event()

        def pump() -> None:
            assert process.stdout is not None  # stdout=PIPE
            writing = sink is not None
            for line in process.stdout:
                line = line.rstrip("\n")
                daemon.log.append(line)
                if writing and sink is not None:
                    try:
                        sink.write(line + "\n")
                    except OSError:  # the disk is full: stop writing, go on reading the pipe
                        writing = False
                if echo and "build time" not in line:
                    print(f"[{module}] {line}", flush=True)
                if ready in line:
                    seen.set()

        reader = threading.Thread(target=pump, daemon=True)
        reader.start()
        deadline = time.monotonic() + timeout
        while not seen.is_set():
            if process.poll() is not None or time.monotonic() > deadline:
                process.kill()
                reader.join(timeout=5)
                raise DaemonError(f"{module} did not come up:\n" + "\n".join(daemon.log))
            time.sleep(0.05)
        try:
            yield daemon
        finally:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
                try:
                    process.wait(timeout=20)
                except subprocess.TimeoutExpired as exc:
                    process.kill()
                    process.wait()
                    raise DaemonError(
                        f"{module} ignored SIGINT:\n" + "\n".join(daemon.log)
                    ) from exc
            reader.join(timeout=5)
        if process.returncode not in (0, -signal.SIGINT):
            raise DaemonError(f"{module} exited {process.returncode}:\n" + "\n".join(daemon.log))


# s of joint-state silence before the driver faults, when the robot is emulated on this host.
EMULATED_ROBOT_STATE_TIMEOUT_S = 1.0


@contextlib.contextmanager
def local_stack(
    endpoint: str | None = None,
    fast: bool = False,
    model: str | None = None,
    echo: bool = False,
    backend: str = "emulator",
    refine: bool = True,
    robust: bool = False,
    reality_gap: str | bool | Mapping[str, object] | None = None,
    console_port: int | None = None,
    log_dir: Path | None = None,
    driver_config: Mapping[str, object] | None = None,
    position_targets: str | None = None,
) -> Iterator[str]:
    """Router, arm driver, tracker and planner on one loopback endpoint.

    `console_port`: also serve the operator console (`python -m gpn_hil.console`) on
    http://127.0.0.1:console_port, started last, once the stack serves.

    `log_dir`: write each process's output to `log_dir/<name>.log`: router (it prints only
    that it serves), wire_robot, driver, tracker, planner, console (their logs at INFO).

    `driver_config`: settings of the backend's config class (the driver's --config file), e.g.
    {"mode": "VELOCITY", "rate_hz": 500} for the baxter backend.

    With a real-arm `backend` (one of `gpn_hil.drivers.BACKENDS` with a wire robot) the driver
    talks to the pybullet Baxter impersonating that robot on its wire protocol
    (`robot_emulator.wire_robots`), in real time. Yields the endpoint clients connect to.

    `refine=False` starts the planner with --no-refine (candidates as sampled); `robust=True`
    with --robust (the refined candidates least sensitive to joint-speed errors first).

    `reality_gap` is the emulated arm's: "baxter" (the preset), true, or a mapping of
    `robot_emulator.reality_gap.RealityGap` fields such as {"seed": 3}; None or false: no gap.
    For the emulator backend it is the driver config's "reality_gap" value, written to the
    driver's --config file; for a real-arm backend the robot impersonating it gets it
    (`robot_emulator.wire_robots --reality-gap`), and the driver runs as on a real arm. Either
    checks it (a bad one: DaemonError with its message) and logs which gap it runs.

    `position_targets`: the impersonated Baxter's model of position commands between commands
    ("hold" or "step", `robot_emulator.wire_robots.POSITION_TARGETS`; None: its default).

    Raises:
        ValueError: an unknown backend, or position_targets for a backend other than baxter.
        DaemonError: `endpoint` (or the console's port) is taken (another stack?), before
            anything starts; or a daemon did not come up.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    if endpoint_in_use(endpoint):
        raise DaemonError(
            f"{endpoint} is already in use on this host (another `gpn-hil up`?); nothing started"
        )
    if console_port is not None and endpoint_in_use(f"tcp/127.0.0.1:{console_port}"):
        raise DaemonError(f"the console's port {console_port} is already in use; nothing started")
    connect = ["--connect", endpoint]
    driver_args = [*connect, "-v", "--backend", backend, *(["--fast"] if fast else [])]
    planner_args = [*connect, "-v", *(["--model", model] if model else [])]
    planner_args += [] if refine else ["--no-refine"]
    planner_args += ["--robust"] if robust else []
    settings = dict(driver_config or {})
    if BACKENDS[backend].wire_robot:
        # The "robot" here is the pybullet emulation on this same host, whose 100 Hz joint
        # states a busy machine can hold up, or stamp behind the wall clock (its clock waits
        # while its ball flies), for longer than the 0.1 s after which a real arm's states are
        # silent or stale; a wider window keeps the stack from faulting on this host's load.
        # The faults themselves are tested with the robot really falling silent or stamping
        # seconds off.
        settings.setdefault("state_timeout_s", EMULATED_ROBOT_STATE_TIMEOUT_S)
    elif reality_gap not in (None, False):
        settings["reality_gap"] = reality_gap
    wire_robot_args = [*connect, "-v"]
    if BACKENDS[backend].wire_robot and reality_gap not in (None, False):
        # The impersonated robot is where a real arm's gap would be: it gets it, not the driver.
        wire_robot_args += ["--reality-gap", json.dumps(reality_gap)]
    if position_targets is not None:
        if backend != "baxter":
            raise ValueError(f"position_targets is for the baxter backend, not {backend!r}")
        wire_robot_args += ["--position-targets", position_targets]
    with contextlib.ExitStack() as stack:
        if settings:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory()))
            config = folder / f"{backend}.json"
            config.write_text(json.dumps(settings))
            driver_args += ["--config", str(config)]
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)

        def start(name: str, module: str, *args: str) -> None:
            log_file = None if log_dir is None else Path(log_dir) / f"{name}.log"
            stack.enter_context(running(module, *args, echo=echo, log_file=log_file))

        start("router", "gpn_hil.interface.router", "--listen", endpoint)
        if BACKENDS[backend].wire_robot:
            start("wire_robot", "robot_emulator.wire_robots", "--robot", backend, *wire_robot_args)
        start("driver", "gpn_hil.drivers.daemon", *driver_args)
        start("tracker", "tracking.daemon", *connect, "-v")
        start("planner", "gpn_hil.hil.planner_daemon", *planner_args)
        wait_until_serving(endpoint)
        if console_port is not None:
            start("console", "gpn_hil.console", "--port", str(console_port), *connect, "-v")
        yield endpoint


def wait_until_serving(endpoint: str, timeout: float = 60.0) -> None:
    """Return once the router on `endpoint` routes to the driver, the tracker and the planner.

    Evidence, not a pause: the planner's subscriber of throw requests matches a publisher of
    ours; then a driver status arrives (the driver publishes it after declaring all its
    subscribers, and the router routed it after it knew the planner's subscriber of statuses,
    declared before the planner's request subscriber: so the planner's session receives a
    status before any request sent later); and a tracker status arrives (published after the
    tracker declared its subscribers). Raises `DaemonError` if any of them is missing after
    `timeout`.
    """
    deadline = time.monotonic() + timeout
    with open_session(connect=[endpoint]) as session:
        if not wait_until_matched(session, messages.REQUESTS_KEY, timeout):
            raise DaemonError(f"no planner subscribes to {messages.REQUESTS_KEY} on {endpoint}")
        heard = {
            key: threading.Event()
            for key in (messages.DRIVER_STATUS_KEY, messages.TRACKER_STATUS_KEY)
        }
        subscribers = [
            session.declare_subscriber(key, _setter(event)) for key, event in heard.items()
        ]
        try:
            for key, event in heard.items():
                if not event.wait(max(deadline - time.monotonic(), 0.0)):
                    raise DaemonError(f"nothing on {key} on {endpoint} within {timeout:.0f} s")
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()


def _setter(event: threading.Event) -> Callable[[zenoh.Sample], None]:
    """A subscriber callback that sets `event`."""
    return lambda _: event.set()


def wait_for(condition: Callable[[], object], timeout: float = 20.0, every: float = 0.05) -> bool:
    """Poll `condition()` until it is true or `timeout` passes; its last value.

    `timeout` is a hang guard: choose it so that a passing run never gets near it, on a busy
    machine too (a condition that must hold "within 0.25 s" is a timing margin, not an event).
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(every)
    return bool(condition())


def wait_until_matched(
    target: zenoh.Session | zenoh.Publisher, key: str | None = None, timeout: float = 20.0
) -> bool:
    """Wait until a publisher has a matching subscriber; whether it has one (False: `timeout`).

    `target` is a publisher (`key` must then be None), or a session and the `key` to test: a
    publisher on `key` that sees only other sessions' subscribers (`Locality.REMOTE`) is then
    declared for the wait and undeclared after it.

    What a match means: the subscriber's declaration has reached the router (or the peer this
    session connects to), which has told this session about it, so a message this session puts
    on `key` from now on reaches that subscriber. The subscriber's other declarations made before
    it are known there too (one session's declarations travel one link, in order). This is what
    to wait for instead of sleeping "to let subscriptions propagate". It says nothing about how
    many subscribers there are: with several (the driver and the tracker both take obstacle
    maps), wait for evidence of each (`wait_until_serving`). A publisher declared with the
    default `allowed_destination` also matches this session's own subscribers.

    Uses zenoh's matching API (`Publisher.matching_status`, `declare_matching_listener`).
    """
    if not isinstance(target, zenoh.Publisher):
        if key is None:
            raise TypeError("wait_until_matched(session, key): the key to test is missing")
        publisher = target.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE)
        try:
            return wait_until_matched(publisher, timeout=timeout)
        finally:
            publisher.undeclare()
    if key is not None:
        raise TypeError("wait_until_matched(publisher): the publisher has its key already")
    matched = threading.Event()
    listener = target.declare_matching_listener(
        lambda status: matched.set() if status.matching else None
    )
    try:
        # The listener reports changes from its declaration on; a match from before shows here.
        # (eclipse-zenoh 1.10's stubs call `matching_status` a bool; it is a MatchingStatus.)
        status = target.matching_status
        return bool(getattr(status, "matching", status)) or matched.wait(timeout)
    finally:
        listener.undeclare()
