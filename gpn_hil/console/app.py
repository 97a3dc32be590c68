"""The operator console: a web page (viser) showing the stack live, sending what an operator may.

It is a client of the contract (docs/contract.md) like `gpn-hil throw`, and nothing more: it
subscribes to joint states, driver status, tracker frames, the world's obstacles and the
planner's requests, attempts, results and evidence (whoever made the request), and it publishes
only throw requests and cancels (`Operator`) and e-stop, release and home (`ArmCommands`). So
it works the same against the emulated stack and against a real arm.

Threads: zenoh callbacks only store the latest sample (joint states come at 100 Hz, frames at
up to 360 Hz); one view thread draws the newest of each at `view_rate_hz`, so a slow browser
or a busy machine drops views, never delays the stack. Planner events (attempts, evidence,
results) are drawn from their callbacks, each one a few scene messages.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from dataclasses import dataclass

import numpy as np
import viser

from gpn_hil.console.scene import OUTCOME_COLOURS, ConsoleScene
from gpn_hil.hil.arm_commands import ArmCommands
from gpn_hil.hil.operator import Operator
from gpn_hil.hil.stack import wait_for
from gpn_hil.interface import messages
from gpn_hil.interface.arm import right_arm_positions
from gpn_hil.interface.requests import (
    AttemptReport,
    EvidenceReport,
    RequestError,
    RequestResult,
    ThrowRequest,
)
from gpn_hil.motion.obstacles import ObstacleMap, ObstacleMapError
from gpn_hil.robot.baxter import BaxterModel

logger = logging.getLogger(__name__)
# Logged (at INFO) when a page opens: from then on the console takes the joint states and the
# tracker frames and draws them.
PAGE_OPENED = "following the arm and the ball"
# The ball's label in tracker frames (docs/contract.md, MocapFrame).
BALL_LABEL = "ball"
# How long the console's own request may take, end to end: ten real-time throws take ~60 s.
REQUEST_TIMEOUT_S = 600.0
# How many requests' targets and obstacles the console remembers (for a request drawn later).
KEPT_REQUESTS = 100
# A joint state within this of the pose last drawn (every joint) is not drawn again: an arm at
# rest streams the same pose at 100 Hz, and each pose drawn is work on the stack's cores (and
# the browser's).
STILL_RAD = 1e-4
# How long the console waits for the driver to hold a map just put on world/obstacles before it
# draws the driver's world as it is (the driver refused the map).
WORLD_WAIT_S = 3.0


@dataclass
class ViewCounters:
    """What the view thread has drawn so far (read by tests and benchmarks).

    Attributes:
        arm_poses: joint states drawn.
        arm_still: joint states not drawn, as the arm had not moved since the last one drawn.
        ball_positions: tracked ball positions drawn.
    """

    arm_poses: int = 0
    arm_still: int = 0
    ball_positions: int = 0

    @property
    def arm_followed(self) -> int:
        """Joint states the view kept up with: drawn, or not needing it."""
        return self.arm_poses + self.arm_still


class Console:
    """The console's page, its subscriptions and its buttons.

    Args:
        session: an open zenoh session to the stack.
        host, port: where the page is served (http://host:port).
        view_rate_hz: how often the view thread draws the newest joint state and ball position.
    """

    def __init__(
        self, session, host: str = "127.0.0.1", port: int = 8080, view_rate_hz: float = 50.0
    ) -> None:
        if not 1.0 <= view_rate_hz <= 200.0:
            raise ValueError(f"view_rate_hz must be 1…200, got {view_rate_hz}")
        self.session = session
        self.view_period = 1.0 / view_rate_hz
        self.server = viser.ViserServer(
            host=host, port=port, label="gpn-hil console", verbose=False
        )
        if port != 0 and self.server.get_port() != port:  # viser moved on to a free port
            self.server.stop()
            raise OSError(f"port {port} is taken (another console?)")
        self.url = f"http://{host}:{self.server.get_port()}"
        self.scene = ConsoleScene(self.server, BaxterModel())
        self.operator = Operator(session, ready_timeout_s=10.0)
        self.arm = ArmCommands(session)
        self.counters = ViewCounters()
        self._lock = threading.Lock()
        # The newest joint state and tracker frame, as (sequence number, payload).
        self._joints: tuple[int, bytes] | None = None
        self._frame: tuple[int, bytes] | None = None
        self._driver = "no driver status yet"
        # The request on show, its attempts' rows and its result line, and the console's own
        # request: changed by the planner's callbacks and the buttons, on viser's and zenoh's
        # threads, so only under `_request_lock`.
        self._request_lock = threading.Lock()
        self._request_id: str | None = None
        self._shown_ended = True  # the request on show has its result (or none is on show)
        self._requests: dict[str, ThrowRequest] = {}  # the last `KEPT_REQUESTS` seen, by id
        self._attempt_rows: list[str] = []
        self._result_line = ""
        self._throwing = False  # a request of the console's own is under way
        self._own_request: str | None = None  # its id, once sent
        self._build_gui()
        self._stop = threading.Event()
        # Joint states and tracker frames come only while a page is open (`_page_opened`): the
        # streams are the stack's busiest, and a console nobody watches takes nothing from it.
        self._pages_lock = threading.Lock()
        self._pages = 0
        self._streams: list = []
        self.server.on_client_connect(self._page_opened)
        self.server.on_client_disconnect(self._page_closed)
        self._subscribers = [
            session.declare_subscriber(messages.DRIVER_STATUS_KEY, self._on_driver_status),
            session.declare_subscriber(messages.OBSTACLES_KEY, self._on_world_obstacles),
            session.declare_subscriber(messages.REQUESTS_KEY, self._on_request),
            session.declare_subscriber(messages.ATTEMPTS_KEY, self._on_attempt),
            session.declare_subscriber(messages.EVIDENCE_KEY, self._on_evidence),
            session.declare_subscriber(messages.RESULTS_KEY, self._on_result),
        ]
        self._view = threading.Thread(target=self._draw_loop, name="console-view", daemon=True)
        self._view.start()
        # The world as the driver holds it (a get on world/obstacles): at start, then after each
        # map put, by one worker that waits only for the newest.
        self._world_lock = threading.Lock()
        self._world_changed = threading.Event()
        self._world_wanted: ObstacleMap | None = None  # the newest map put
        self._world = threading.Thread(target=self._world_worker, name="console-world", daemon=True)
        self._world.start()

    # --- the page ---------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        self._status = gui.add_markdown("**Driver:** no status yet")
        with gui.add_folder("Throw"):
            gui.add_markdown("Click the floor to set the target, or type it (robot frame, m).")
            self._target = gui.add_vector2("Target", (1.0, -0.8), step=0.01)
            self._tolerance = gui.add_number("τ (m)", 0.1, min=0.01, max=5.0, step=0.01)
            self._budget = gui.add_number("Attempts", 10, min=1, max=100, step=1)
            self._throw = gui.add_button("Throw", color="green")
            self._cancel = gui.add_button("Cancel request", disabled=True)
        with gui.add_folder("Arm"):
            self._estop = gui.add_button("E-stop", color="red")
            self._release = gui.add_button("Release e-stop")
            self._home = gui.add_button("Home")
        self._message = gui.add_markdown("")
        self._attempts = gui.add_markdown("")
        legend = " · ".join(
            f"<span style='color:rgb{colour}'>●</span> {outcome}"
            for outcome, colour in OUTCOME_COLOURS.items()
        )
        gui.add_markdown(f"Landings: {legend} · ○ nothing observed (at the predicted point)")
        self._throw.on_click(lambda _: self._start_throw())
        self._cancel.on_click(lambda _: self._cancel_throw())
        self._estop.on_click(lambda _: self._say(self.arm.estop().message))
        self._release.on_click(lambda _: self._say(self.arm.release().message))
        self._home.on_click(lambda _: self._say(self.arm.home().message))
        self.server.scene.on_click()(self._on_floor_click)
        self._target.on_update(lambda _: self._show_target())
        self._tolerance.on_update(lambda _: self._show_target())
        self._show_target()

    def _say(self, text: str) -> None:
        self._message.content = text

    def _show_target(self) -> None:
        x, y = self._target.value
        self.scene.show_target((float(x), float(y)), float(self._tolerance.value))

    def _on_floor_click(self, event) -> None:
        """Where the click's ray meets the floor becomes the target (a ray that misses it: none)."""
        origin, direction = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
        if direction[2] >= -1e-6:
            return
        point = origin - direction * origin[2] / direction[2]
        self._target.value = (round(float(point[0]), 3), round(float(point[1]), 3))  # type: ignore[misc]

    def _start_throw(self) -> None:
        with self._request_lock:  # two quick clicks make one request
            if self._throwing:
                return
            self._throwing = True
        x, y = self._target.value
        self._throw.disabled = True
        threading.Thread(
            target=self._throw_worker,
            args=((float(x), float(y)), float(self._tolerance.value), int(self._budget.value)),
            name="console-throw",
            daemon=True,
        ).start()

    def _throw_worker(self, target: tuple[float, float], tolerance: float, budget: int) -> None:
        self._say(f"throwing at ({target[0]:.2f}, {target[1]:.2f}) …")
        try:
            result, _ = self.operator.throw(
                target,
                tolerance=tolerance,
                max_attempts=budget,
                timeout_s=REQUEST_TIMEOUT_S,
                on_sent=self._own_request_sent,
            )
            self._say(f"request {result.request_id}: {result.describe()}")
        except RequestError as exc:  # the planner's own schema, before anything is sent
            self._say(f"refused before sending: {exc}")
        finally:
            with self._request_lock:
                self._own_request = None
                self._throwing = False
            self._cancel.disabled = True
            self._throw.disabled = False

    def _own_request_sent(self, request: ThrowRequest) -> None:
        with self._request_lock:
            self._own_request = request.request_id
        self._cancel.disabled = False  # there is something to cancel now

    def _cancel_throw(self) -> None:
        with self._request_lock:
            request_id = self._own_request
        if request_id is not None:
            self.operator.cancel(request_id)
            self._say(f"cancel sent for request {request_id}")

    # --- subscriptions ----------------------------------------------------------------------

    def _page_opened(self, client) -> None:
        with self._pages_lock:
            self._pages += 1
            if self._pages == 1 and not self._stop.is_set():
                self._streams = [
                    self.session.declare_subscriber(messages.JOINT_STATES_KEY, self._on_joints),
                    self.session.declare_subscriber(messages.FRAMES_KEY, self._on_frame),
                ]
            logger.info("a page opened (%d open): %s", self._pages, PAGE_OPENED)

    def _page_closed(self, client) -> None:
        with self._pages_lock:
            self._pages -= 1
            if self._pages == 0:
                self._close_streams()
            logger.info("a page closed (%d open)", self._pages)

    def _close_streams(self) -> None:
        for subscriber in self._streams:
            subscriber.undeclare()
        self._streams = []

    # Joint states (100 Hz) and tracker frames (the camera rate; faster than real time with a
    # fast emulator) are only kept as they come: the view thread decodes the newest of each at
    # its own rate, so the console's CPU use does not grow with the stack's message rates (it
    # shares the cores with the stack).

    def _on_joints(self, sample) -> None:
        payload = sample.payload.to_bytes()
        with self._lock:
            sequence = 0 if self._joints is None else self._joints[0] + 1
            self._joints = (sequence, payload)

    def _on_frame(self, sample) -> None:
        payload = sample.payload.to_bytes()
        with self._lock:
            sequence = 0 if self._frame is None else self._frame[0] + 1
            self._frame = (sequence, payload)

    @staticmethod
    def _ball_in(payload: bytes) -> tuple[int, np.ndarray] | None:
        """(throw id, ball position (3,)) in a MocapFrame, or None (not a frame, no ball)."""
        try:
            frame = messages.decode(payload, "gpn_hil_msgs/msg/MocapFrame")
        except messages.MessageError:
            return None
        for marker in frame.markers:
            if marker.label == BALL_LABEL:
                position = np.array([marker.position.x, marker.position.y, marker.position.z])
                return (int(frame.throw_id), position) if np.all(np.isfinite(position)) else None
        return None

    def _on_driver_status(self, sample) -> None:
        try:
            status = messages.decode(sample.payload.to_bytes(), "gpn_hil_msgs/msg/DriverStatus")
        except messages.MessageError:
            return
        text = f"**Driver** ({status.backend}): **{status.state}**"
        text += f" — {status.reason}" if status.reason else ""
        text += f" · planners live: {self.operator.planners}"
        if text != self._driver:
            self._driver = text
            self._status.content = text

    def _on_world_obstacles(self, sample) -> None:
        """A map was put on world/obstacles: the world worker draws what the driver then holds
        (it may refuse the map: a box on the robot's base, a throw under way, a real arm)."""
        try:
            wanted = ObstacleMap.decode(sample.payload.to_bytes(), messages.OBSTACLES_KEY)
        except ObstacleMapError:
            wanted = None  # refused by the driver too; its world stays as it is
        with self._world_lock:  # only the newest map is waited for
            self._world_wanted = wanted
        self._world_changed.set()

    def _driver_holds(self, world: ObstacleMap) -> bool:
        return self.operator.world() == world

    def _world_worker(self) -> None:
        """Draw the driver's world at start, then after each map put: once the driver holds the
        newest map, or after `WORLD_WAIT_S` (it refused it: its world as it is is drawn)."""
        wanted: ObstacleMap | None = None
        while True:
            if wanted is not None:
                wait_for(functools.partial(self._driver_holds, wanted), WORLD_WAIT_S, every=0.1)
            world = self.operator.world()
            if world is not None:
                self.scene.show_obstacles("world", world)
            self._world_changed.wait()
            if self._stop.is_set():
                return
            with self._world_lock:
                self._world_changed.clear()
                wanted = self._world_wanted

    def _on_request(self, sample) -> None:
        try:
            request = ThrowRequest.decode(sample.payload.to_bytes())
        except RequestError:
            return  # the planner answers it with an error; nothing will be thrown
        with self._request_lock:
            self._requests[request.request_id] = request
            while len(self._requests) > KEPT_REQUESTS:
                self._requests.pop(next(iter(self._requests)))
        self._show_request(request.request_id)

    def _show_request(self, request_id: str) -> None:
        """Draw `request_id` from now on (no landings, no inferred regions, an empty table, its
        target and known obstacles when its request was seen), unless the request on show has
        not ended: the planner serves requests one after another, so a later one waits its
        turn and is drawn from its first attempt."""
        with self._request_lock:
            if request_id == self._request_id or not self._shown_ended:
                return
            self._request_id, self._attempt_rows, self._result_line = request_id, [], ""
            self._shown_ended = False
            request = self._requests.get(request_id)
            self._render_attempts()
        self.scene.clear_landings()
        self.scene.show_obstacles("inferred", ())
        if request is not None:
            self.scene.show_obstacles("known", request.obstacles or ())
            self._target.value = request.target  # type: ignore[misc]  # viser's setter, not in its stubs
            self._tolerance.value = request.tolerance  # type: ignore[misc]

    def _render_attempts(self) -> None:
        """The attempts table of the request on show (called under `_request_lock`)."""
        header = [f"Request {self._request_id}:", "", "| # | outcome | error |", "| - | - | - |"]
        if not self._attempt_rows:
            header[0] += " planning …"
        result = [f"\n**{self._result_line}**"] if self._result_line else []
        self._attempts.content = "\n".join([*header, *self._attempt_rows, *result])

    def _on_attempt(self, sample) -> None:
        try:
            report = AttemptReport.decode(sample.payload.to_bytes())
        except RequestError:
            return
        # A request whose start the console did not see (it began before the console did, or
        # the router does not show this user planner/requests) is drawn from here on.
        self._show_request(report.request_id)
        attempt = report.attempt
        error = "" if attempt.error_m is None else f"{attempt.error_m:.3f} m"
        with self._request_lock:
            if report.request_id != self._request_id:
                return  # a newer request started meanwhile
            self._attempt_rows.append(f"| {attempt.number} | {attempt.outcome} | {error} |")
            self._attempt_rows.sort(key=lambda row: int(row.split("|")[1]))
            self._render_attempts()
        self.scene.show_attempt(attempt)

    def _on_evidence(self, sample) -> None:
        try:
            report = EvidenceReport.decode(sample.payload.to_bytes())
        except RequestError:
            return
        with self._request_lock:
            shown = report.request_id in (self._request_id, "")  # "": after a clear
        if shown:
            self.scene.show_obstacles("inferred", report.obstacles)

    def _on_result(self, sample) -> None:
        try:
            result = RequestResult.decode(sample.payload.to_bytes())
        except RequestError:
            return
        with self._request_lock:
            if result.request_id == self._request_id:
                self._result_line = result.describe()
                self._shown_ended = True
                self._render_attempts()

    # --- the view thread --------------------------------------------------------------------

    def _draw_loop(self) -> None:
        drawn_joints = drawn_frame = -1
        drawn_pose: np.ndarray | None = None
        ball_throw: int | None = None
        due = time.monotonic()
        while True:
            # A fixed rate, not a fixed pause: drawing takes a few ms of the period itself.
            due = max(due + self.view_period, time.monotonic() - self.view_period)
            if self._stop.wait(max(due - time.monotonic(), 0.0)):
                return
            with self._lock:
                joints, frame = self._joints, self._frame
            if joints is not None and joints[0] != drawn_joints:
                drawn_joints = joints[0]
                positions = right_arm_positions(joints[1])  # None: not a right arm's state
                moved = drawn_pose is None or (
                    positions is not None and np.abs(positions - drawn_pose).max() >= STILL_RAD
                )
                if positions is not None and moved:
                    drawn_pose = positions
                    self.scene.show_arm(drawn_pose)
                    self.counters.arm_poses += 1
                elif positions is not None:
                    self.counters.arm_still += 1
            if frame is not None and frame[0] != drawn_frame:
                drawn_frame = frame[0]
                ball = self._ball_in(frame[1])
                if ball is not None:
                    self.scene.show_ball(ball[1], new_throw=ball[0] != ball_throw)
                    ball_throw = ball[0]
                    self.counters.ball_positions += 1

    def close(self) -> None:
        """Cancel the console's own request if one runs (as Ctrl-C on `gpn-hil throw` does),
        stop drawing, undeclare everything and stop serving the page (the session stays)."""
        self._cancel_throw()
        self._stop.set()
        self._world_changed.set()
        self._view.join(timeout=5)
        self._world.join(timeout=5)
        for subscriber in self._subscribers:
            subscriber.undeclare()
        with self._pages_lock:
            self._close_streams()
        self.operator.close()
        self.arm.close()
        self.server.stop()

    def __enter__(self) -> Console:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
