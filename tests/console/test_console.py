"""The operator console, in a real browser: Debian's headless Chromium, driven by selenium,
loads the page that `python -m gpn_hil.console` serves.

What the page draws is read from screenshots of its 3-D view (`gpn_hil.console.headless`):
Baxter's red arms, a landing marker's outcome colour, the yellow ball. Every wait is for an
event (a pixel count, a line of text on the page, a status on the bus) with a hang guard, never a
pause. Without Chromium these tests skip with the reason; `.ci/run` installs it and sets
GPN_HIL_REQUIRE_BROWSER=1, which turns the skip into a failure, so CI always runs them.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from PIL import Image

from gpn_hil.console import headless
from gpn_hil.console.scene import BALL_COLOUR, OUTCOME_COLOURS
from gpn_hil.hil.stack import free_port, local_stack, running, wait_for, wait_until_matched
from gpn_hil.interface import messages
from gpn_hil.interface.arm import joint_state_msg
from gpn_hil.interface.bus import open_session
from gpn_hil.interface.requests import AttemptOutcome, AttemptReport
from gpn_hil.robot.baxter import BaxterModel
from gpn_hil.robot.config import RIGHT_ARM_JOINTS

pytestmark = pytest.mark.stack
# Hang guards: software WebGL on two busy cores draws the page's first frame in 5-30 s here.
PAGE_TIMEOUT_S = 120.0
# Pixels of a colour that count as "drawn": the robot's arms cover thousands, a landing marker
# some hundreds, the ball tens, at the console's initial camera and the test's window.
ROBOT_PIXELS, MARKER_PIXELS, BALL_PIXELS = headless.ROBOT_PIXELS, 40, 15


@pytest.fixture
def browser():
    reason = headless.missing_browser()
    if reason is not None:
        if os.environ.get("GPN_HIL_REQUIRE_BROWSER"):
            pytest.fail(f"GPN_HIL_REQUIRE_BROWSER is set, but {reason}")
        pytest.skip(reason)
    driver = headless.open_browser()
    try:
        yield driver
    finally:
        driver.quit()


def _pixels(driver, colour) -> np.ndarray:
    return headless.colour_mask(headless.view_image(driver), colour)


def _robot_drawn(driver) -> np.ndarray | None:
    """The robot's pixel mask once the robot is on the screen and two frames agree on it."""
    first = _pixels(driver, headless.BAXTER_RED)
    second = _pixels(driver, headless.BAXTER_RED)
    if second.sum() > ROBOT_PIXELS and np.logical_xor(first, second).sum() < 0.02 * second.sum():
        return second
    return None


def _wait_value(compute, timeout: float = PAGE_TIMEOUT_S):
    """Poll `compute()` until it returns something other than None (the hang guard: None)."""
    found: list = []
    wait_for(lambda: found.append(compute()) or found[-1] is not None, timeout, every=0.2)
    return found[-1] if found else None


@pytest.fixture
def console_on_router():
    """A router and the console connected to it (no driver: the test plays the arm)."""
    router, page = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{router}"
    with (
        running("gpn_hil.interface.router", "--listen", endpoint),
        running("gpn_hil.console", "--connect", endpoint, "--port", str(page)),
    ):
        yield endpoint, f"http://127.0.0.1:{page}"


def test_the_view_follows_joint_states_and_the_ball(browser, console_on_router) -> None:
    endpoint, url = console_on_router
    headless.watch_for_robot(browser)
    browser.get(url)
    at_start = _wait_value(lambda: _robot_drawn(browser))
    assert at_start is not None, "the robot never appeared on the page"
    # The page's own look at its frames (what benchmarks/console_speed.py times) saw it too.
    assert 0 < headless.first_robot_frame_s(browser, PAGE_TIMEOUT_S) < PAGE_TIMEOUT_S
    yellow_before = _pixels(browser, BALL_COLOUR).sum()
    swung = np.asarray(BaxterModel().start_pose, float)
    swung[0] -= 0.9  # s0: the whole arm swings to the robot's right
    with open_session(connect=[endpoint]) as session:
        arm = session.declare_publisher(messages.JOINT_STATES_KEY)
        frames = session.declare_publisher(messages.FRAMES_KEY)
        stop = threading.Event()

        def stream() -> None:  # as a driver does: the latest state, again and again
            while not stop.wait(0.05):
                zero = np.zeros(7)
                arm.put(
                    messages.encode(joint_state_msg(time.time(), RIGHT_ARM_JOINTS, swung, zero))
                )
                frames.put(messages.encode(_ball_frame((1.0, -0.8, 0.6))))

        streamer = threading.Thread(target=stream, daemon=True)
        streamer.start()
        try:
            moved = _wait_value(
                lambda: (
                    _robot_drawn(browser)
                    if np.logical_xor(_pixels(browser, headless.BAXTER_RED), at_start).sum()
                    > 0.3 * at_start.sum()
                    else None
                )
            )
            ball = _wait_value(
                lambda: (
                    True
                    if _pixels(browser, BALL_COLOUR).sum() > yellow_before + BALL_PIXELS
                    else None
                )
            )
        finally:
            stop.set()
            streamer.join()
    assert moved is not None, "the drawn arm did not follow the joint states"
    assert ball is not None, "the tracked ball was not drawn"


def _ball_frame(position):
    point = messages.message_type("geometry_msgs/msg/Point")
    marker = messages.message_type("gpn_hil_msgs/msg/LabeledMarker")
    return messages.message_type("gpn_hil_msgs/msg/MocapFrame")(
        header=messages.header(time.time()),
        frame_number=1,
        throw_id=7,
        markers=[
            marker(id=1, label="ball", position=point(*position), residual=0.0, flags=0, rays=3)
        ],
    )


def _state(payload: bytes) -> tuple[str, str]:
    status = messages.decode(payload, "gpn_hil_msgs/msg/DriverStatus")
    return status.state, status.reason


def test_the_page_throws_and_stops_the_arm(browser, tmp_path) -> None:
    page = free_port()
    with local_stack(fast=True) as endpoint, open_session(connect=[endpoint]) as session:
        attempts: list[AttemptReport] = []
        states: list[tuple[str, str]] = []  # the driver's (state, reason), as they come
        session.declare_subscriber(
            messages.ATTEMPTS_KEY,
            lambda s: attempts.append(AttemptReport.decode(s.payload.to_bytes())),
        )
        session.declare_subscriber(
            messages.DRIVER_STATUS_KEY,
            lambda s: states.append(_state(s.payload.to_bytes())),
        )
        with running("gpn_hil.console", "--connect", endpoint, "--port", str(page)):
            browser.get(f"http://127.0.0.1:{page}")
            text = lambda: headless.page_text(browser)  # noqa: E731
            assert wait_for(lambda: "Driver (emulator): idle" in text(), PAGE_TIMEOUT_S), text()
            assert _wait_value(lambda: _robot_drawn(browser)) is not None

            # The outcome colours, counted with the arm at the start pose before the throw and
            # after it (Home brings it back), so only what the throw added counts.
            before = {c: _pixels(browser, c).sum() for c in OUTCOME_COLOURS.values()}
            headless.click_button(browser, "Throw")
            assert wait_for(lambda: "hit on attempt" in text() or "miss after" in text(), 120), (
                text()
            )
            first = attempts[0].attempt
            # The page lists the attempt as the planner reported it on the bus.
            assert f"1 {first.outcome}" in text()
            homing = ("executing", "driving to the start pose")
            seen = len(states)
            headless.click_button(browser, "Home")
            assert wait_for(lambda: "the arm is at the start pose" in text(), 60), text()
            assert homing in states[seen:], states[seen:]  # the driver got it and drove home
            colour = OUTCOME_COLOURS[AttemptOutcome(first.outcome)]
            marker = _wait_value(
                lambda: (
                    True
                    if _pixels(browser, colour).sum() > before[colour] + MARKER_PIXELS
                    else None
                )
            )
            assert marker is not None, f"no {first.outcome} marker on the page"
            Image.fromarray(headless.view_image(browser)).save(tmp_path / "console.png")

            headless.click_button(browser, "E-stop")
            assert wait_for(lambda: "e-stop engaged" in text() and states[-1][0] == "estop", 30), (
                text()
            )
            assert "Driver (emulator): estop" in text()
            headless.click_button(browser, "Release e-stop")
            assert wait_for(lambda: "e-stop released" in text() and states[-1][0] == "idle", 30)


def test_a_console_with_no_page_open_takes_no_joint_states_or_frames(console_on_router) -> None:
    """The busiest streams reach the console only while a page is open: it declares those
    subscribers on a page's connect (the browser test above sees them follow), none before."""
    endpoint, _ = console_on_router
    with open_session(connect=[endpoint]) as session:
        assert wait_until_matched(session, messages.DRIVER_STATUS_KEY, timeout=PAGE_TIMEOUT_S)
        # A publisher learns its matching subscribers from the router's answer to its interest,
        # which comes after the declaration returns: read at once, a status says nothing. The
        # router answers one session's interests in order, so once a publisher declared after
        # these is matched, theirs have come. Requests: one the console does take, the control.
        keys = (messages.JOINT_STATES_KEY, messages.FRAMES_KEY, messages.REQUESTS_KEY)
        streams = {
            key: session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE)
            for key in keys
        }
        assert wait_until_matched(session, messages.RESULTS_KEY, timeout=PAGE_TIMEOUT_S)
        matching = {key: streams[key].matching_status.matching for key in keys}
        assert matching == {
            messages.JOINT_STATES_KEY: False,
            messages.FRAMES_KEY: False,
            messages.REQUESTS_KEY: True,
        }, "the console subscribes to what is True here, and to nothing else of these"
        for stream in streams.values():
            stream.undeclare()


def test_every_thread_of_the_console_runs_at_its_lower_priority() -> None:
    """--nice lowers every thread's priority, also those zenoh and viser start after it (Linux
    keeps a nice value per thread); the default, 10, and 0, the shell's."""
    router = f"tcp/127.0.0.1:{free_port()}"
    own = os.getpriority(os.PRIO_PROCESS, 0)
    with running("gpn_hil.interface.router", "--listen", router):
        for args, lowered in ((("--nice", "4"), 4), ((), 10), (("--nice", "0"), 0)):
            console = ("--connect", router, "--port", str(free_port()), *args)
            with running("gpn_hil.console", *console) as daemon:
                nice = set()
                for task in Path(f"/proc/{daemon.process.pid}/task").iterdir():
                    # A thread may end between the listing and the call (zenoh's idle ones do).
                    with contextlib.suppress(ProcessLookupError):
                        nice.add(os.getpriority(os.PRIO_PROCESS, int(task.name)))
                assert nice == {min(19, own + lowered)}, (args, nice)


def test_the_console_command_refuses_a_bad_port_and_a_missing_stack() -> None:
    import subprocess
    import sys

    def console(*args: str) -> subprocess.CompletedProcess[str]:
        command = [sys.executable, "-m", "gpn_hil.cli", "console", *args]
        return subprocess.run(command, capture_output=True, text=True, timeout=120)

    bad_port = console("--port", "70000")
    assert bad_port.returncode == 2 and "--port must be 1…65535" in bad_port.stderr
    too_nice = console("--nice", "20")
    assert too_nice.returncode == 2 and "--nice must be 0…19, got 20" in too_nice.stderr
    nobody = f"tcp/127.0.0.1:{free_port()}"
    missing = console("--connect", nobody, "--port", str(free_port()))
    assert missing.returncode == 3, missing.stderr
    assert f"no stack at {nobody}: is `gpn-hil up` running?" in missing.stderr
